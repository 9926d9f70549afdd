//! The estimator node: pairs each image with the action applied after it, keeps the ring of 4
//! (CNN features cached, the newest frame encoded on arrival), and publishes the estimate of the
//! next step's state on `/cartpole/estimated_state` as soon as frame k and action k are in.
//!
//! It takes any supported encoding and size (`--crop` picks the region a real camera sees the
//! cart in), rejects bad images and actions with a counted, rate-limited warning, and restarts
//! its ring when an episode starts or a step is missing, so it never publishes from a broken
//! window.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use burn::prelude::Tensor;
use futures::StreamExt;
use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};

use super::context::{RosNode, topics};
use super::msgs::{CartPoleAction, CartPoleState, Header, Image, type_names};
use super::pairing::{Pairer, PairingCounts};
use super::qos::{self, ReliabilityKind};
use super::stats::{Latencies, LatencySummary, Rejections};
use crate::estimator::stream::StreamingEstimator;
use crate::sim::Action;
use crate::vision::{Crop, FRAME_BYTES, Preprocessor, decode};

#[derive(clap::Args, Debug, Clone, Serialize, Deserialize)]
pub struct EstimatorNodeConfig {
    /// Estimator model directory; default: the shipped one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Region of interest `X,Y,W,H` in pixels, cut before resizing to 64x64.
    #[arg(long)]
    pub crop: Option<Crop>,
    /// Image subscription reliability: best effort matches every camera driver; reliable
    /// repairs lost fragments (our sim publishes reliably).
    #[arg(long, value_enum, default_value = "best-effort")]
    pub image_reliability: ReliabilityKind,
    /// Filter over the estimate; `ekf` also fills the published covariance.
    #[arg(long, value_enum, default_value = "none")]
    pub filter: crate::filter::FilterKind,
    /// The EKF's noise model; default: `filter.json` beside the estimator model.
    #[arg(long)]
    pub filter_noise: Option<PathBuf>,
    #[arg(long, default_value = topics::IMAGE)]
    pub image_topic: String,
    #[arg(long, default_value = topics::APPLIED_ACTION)]
    pub applied_action_topic: String,
    #[arg(long, default_value = topics::ESTIMATED_STATE)]
    pub estimated_state_topic: String,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct EstimatorNodeReport {
    pub frames_received: u64,
    pub actions_received: u64,
    pub states_published: u64,
    pub pairing: PairingCounts,
    /// Ring restarts: new episodes.
    pub episodes_seen: u64,
    /// Ring restarts: a step missing inside an episode (its frame or action was lost or bad).
    pub step_gaps: u64,
    pub rejected: BTreeMap<String, u64>,
    /// From receiving the action that completes a window to publishing the estimate.
    pub action_to_state: LatencySummary,
    /// Frames taken before the first estimate went out (4 when the first window was whole).
    pub frames_before_first_estimate: Option<u64>,
}

/// Where the ring stands: which episode and step it last took.
#[derive(Debug, Default)]
struct RingPosition {
    last: Option<(u32, u64)>,
}

#[derive(Debug, PartialEq, Eq)]
enum Continuity {
    Next,
    NewEpisode,
    Gap,
}

impl RingPosition {
    fn advance(&mut self, episode: u32, step: u64) -> Continuity {
        let c = match self.last {
            Some((e, s)) if e == episode && step == s + 1 => Continuity::Next,
            Some((e, _)) if e == episode && step != 0 => Continuity::Gap,
            _ => Continuity::NewEpisode,
        };
        self.last = Some((episode, step));
        c
    }
}

pub async fn run(
    cfg: EstimatorNodeConfig,
    estimator: StreamingEstimator,
    filter: Option<crate::filter::Ekf>,
    mut shutdown: watch::Receiver<bool>,
    ready: Option<oneshot::Sender<()>>,
) -> Result<EstimatorNodeReport> {
    const NODE: &str = "estimator";
    let mut estimator = estimator;
    let mut filter = filter;
    let mut ros = RosNode::open(NODE)?;
    let image_sub = ros.subscription::<Image>(
        &cfg.image_topic,
        type_names::IMAGE,
        qos::image_subscription(cfg.image_reliability),
    )?;
    let action_sub = ros.subscription::<CartPoleAction>(
        &cfg.applied_action_topic,
        type_names::ACTION,
        qos::state_and_action(),
    )?;
    let state_pub = ros.publisher::<CartPoleState>(
        &cfg.estimated_state_topic,
        type_names::STATE,
        qos::state_and_action(),
    )?;
    let mut images = Box::pin(image_sub.async_stream());
    let mut actions = Box::pin(action_sub.async_stream());
    let mut ready = ready;

    let mut pre = Preprocessor::new(cfg.crop);
    let mut frame = [0u8; FRAME_BYTES];
    let mut pairer: Pairer<Tensor<2>> = Pairer::default();
    let mut position = RingPosition::default();
    let mut report = EstimatorNodeReport::default();
    let mut rejections = Rejections::default();
    let mut latencies = Latencies::default();
    let mut matched = Box::pin(async {
        futures::join!(
            image_sub.wait_for_publisher(&ros.node),
            action_sub.wait_for_publisher(&ros.node),
            state_pub.wait_for_subscription(&ros.node)
        );
    });
    tracing::info!(
        node = NODE,
        "estimating {} + {} -> {}",
        cfg.image_topic,
        cfg.applied_action_topic,
        cfg.estimated_state_topic
    );

    loop {
        let pairs = tokio::select! {
            Some(msg) = images.next() => {
                report.frames_received += 1;
                let img = match msg {
                    Ok((img, _)) => img,
                    Err(e) => {
                        rejections.reject(NODE, "undecodable image message", &format_args!("{e:?}"));
                        continue;
                    }
                };
                if img.is_bigendian > 1 {
                    rejections.reject(NODE, "bad is_bigendian flag", &format_args!("is_bigendian = {}", img.is_bigendian));
                    continue;
                }
                match decode(&img.view()).and_then(|rgb| pre.to_frame64_into(&rgb, &mut frame)) {
                    Ok(()) => {
                        let features = estimator.encode(&frame);
                        pairer.push_frame(img.header.stamp, features)
                    }
                    Err(e) => {
                        rejections.reject(NODE, e.reason(), &e);
                        continue;
                    }
                }
            }
            Some(msg) = actions.next() => {
                report.actions_received += 1;
                match msg {
                    Ok((a, _)) if a.action <= 1 => pairer.push_action(a),
                    Ok((a, _)) => {
                        rejections.reject(NODE, "action out of range", &format_args!("applied action {} at step {}", a.action, a.step));
                        continue;
                    }
                    Err(e) => {
                        rejections.reject(NODE, "undecodable action message", &format_args!("{e:?}"));
                        continue;
                    }
                }
            }
            _ = &mut matched, if ready.is_some() => {
                let _ = ready.take().expect("checked").send(());
                continue;
            }
            _ = shutdown.changed() => break,
        };
        for (stamp, features, applied) in pairs {
            let received = Instant::now();
            match position.advance(applied.episode, applied.step) {
                Continuity::Next => {}
                Continuity::NewEpisode => {
                    report.episodes_seen += 1;
                    estimator.reset();
                    if let Some(f) = &mut filter {
                        f.reset();
                    }
                }
                Continuity::Gap => {
                    report.step_gaps += 1;
                    rejections.reject(
                        NODE,
                        "step gap",
                        &format_args!(
                            "episode {} jumped to step {}; ring restarts",
                            applied.episode, applied.step
                        ),
                    );
                    estimator.reset();
                    if let Some(f) = &mut filter {
                        f.reset();
                    }
                }
            }
            let action = Action::from_index(applied.action).expect("checked on arrival");
            let mut estimate = estimator.push_encoded(features, action);
            if let Some(e) = estimate
                && !e.iter().all(|v| v.is_finite())
            {
                rejections.reject(NODE, "non-finite estimate", &format_args!("{e:?}"));
                estimator.reset();
                estimate = None;
            }
            // With the EKF, publish the filtered state and its covariance (it predicts through
            // a window that is refilling); without, the estimate alone.
            let (state, covariance) = match &mut filter {
                Some(f) => (f.step(action, estimate), f.covariance()),
                None => (estimate, [0.0; 16]),
            };
            let Some(state) = state else {
                continue;
            };
            let mut msg =
                CartPoleState::new(Header::new(stamp), applied.step + 1, applied.episode, state);
            msg.covariance = covariance;
            if report.frames_before_first_estimate.is_none() {
                report.frames_before_first_estimate = Some(report.frames_received);
            }
            match state_pub.async_publish(msg).await {
                Ok(()) => report.states_published += 1,
                Err(e) => tracing::warn!(node = NODE, "estimate not sent: {e:?}"),
            }
            latencies.add(received.elapsed());
        }
    }
    drop(matched);
    drop(images);
    drop(actions);
    drop(image_sub);
    drop(action_sub);
    drop(state_pub);
    ros.close().await;
    report.pairing = pairer.counts;
    report.rejected = rejections.counts();
    report.action_to_state = latencies.summary();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ring_restarts_on_new_episodes_and_gaps() {
        let mut p = RingPosition::default();
        assert_eq!(p.advance(0, 0), Continuity::NewEpisode);
        assert_eq!(p.advance(0, 1), Continuity::Next);
        assert_eq!(p.advance(0, 3), Continuity::Gap);
        assert_eq!(p.advance(0, 4), Continuity::Next);
        assert_eq!(p.advance(1, 0), Continuity::NewEpisode);
        // A restarted sim numbers from episode 0, step 0 again.
        assert_eq!(p.advance(0, 0), Continuity::NewEpisode);
    }
}
