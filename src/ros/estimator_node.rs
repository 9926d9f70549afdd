//! The estimator node: pairs each image with the action applied after it, keeps the ring of
//! (CNN features, action) pairs (the newest frame encoded on arrival), and publishes on
//! `/cartpole/estimated_state`, for a model of the paper's target the estimate of s_{k+1} as soon
//! as frame k and action k are in, for one of the current target the estimate of s_k as soon as
//! frame k and the 3 pairs before it are in (it does not wait for the action taken on it).
//!
//! With the current target the frame after the last pair stands for the next step; a frame whose
//! action arrived first is estimated when the two pair (late for control, still its state). When an
//! episode ends that frame is the next episode's first (the sim does not publish the terminal
//! frame), so the one state published for the step after an episode's last is not meaningful;
//! the sim discards the command that answers it, as it discards any command for an ended episode.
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
use ros2_client::Publisher;
use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};

use super::context::{RosNode, topics};
use super::msgs::{CartPoleAction, CartPoleState, Header, Image, Time, type_names};
use super::pairing::{Pairer, PairingCounts};
use super::qos::{self, ReliabilityKind};
use super::stats::{Latencies, LatencySummary, Rejections};
use crate::estimator::model::EstimateTarget;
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
    /// From receiving the message that completes a window (the paper's target: the action after
    /// the newest frame; the current target: that frame or the action before it) to publishing.
    pub action_to_state: LatencySummary,
    /// Frames taken before the first estimate went out (4 when the first window was whole).
    pub frames_before_first_estimate: Option<u64>,
}

/// Where the ring stands: which episode and step it last took.
#[derive(Debug, Default)]
struct RingPosition {
    last: Option<(u32, u64)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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

const NODE: &str = "estimator";

pub async fn run(
    cfg: EstimatorNodeConfig,
    estimator: StreamingEstimator,
    filter: Option<crate::filter::Ekf>,
    mut shutdown: watch::Receiver<bool>,
    ready: Option<oneshot::Sender<()>>,
) -> Result<EstimatorNodeReport> {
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
    // The current target: the action of the last pair, and the step last estimated.
    let mut last_action: Option<Action> = None;
    let mut estimated_for: Option<(u32, u64)> = None;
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
        let current = estimator.target() == EstimateTarget::Current;
        for (stamp, features, applied) in pairs {
            let received = Instant::now();
            let continuity = position.advance(applied.episode, applied.step);
            if continuity != Continuity::Next {
                let ring = (&mut estimator, &mut filter);
                restart_ring(continuity, &applied, ring, &mut report, &mut rejections);
            }
            let action = Action::from_index(applied.action).expect("checked on arrival");
            let (e, step) = (applied.episode, applied.step);
            if current {
                // Frame k's own state, unless it went out when the frame arrived: its action
                // came first, so the estimate is late for control but still the frame's state.
                if let (Continuity::Next, Some(before)) = (continuity, last_action)
                    && estimated_for != Some((e, step))
                {
                    estimated_for = Some((e, step));
                    let estimate = estimator.estimate_current(&features);
                    let estimate = checked(estimate, &mut estimator, &mut rejections);
                    let published =
                        publish(&state_pub, &mut filter, before, estimate, stamp, e, step).await;
                    count_published(&mut report, &mut latencies, received, published);
                }
                last_action = Some(action);
                estimator.push_encoded(features, action);
                continue;
            }
            let estimate = estimator.push_encoded(features, action);
            let estimate = checked(estimate, &mut estimator, &mut rejections);
            let published = publish(
                &state_pub,
                &mut filter,
                action,
                estimate,
                stamp,
                e,
                step + 1,
            )
            .await;
            count_published(&mut report, &mut latencies, received, published);
        }
        // The current target: the frame after the last pair, with the 3 pairs before it, gives
        // the estimate of its own state as soon as both are in.
        if current
            && let Some(&(episode, last_step)) = position.last.as_ref()
            && estimated_for != Some((episode, last_step + 1))
            && let Some((stamp, features)) = pairer.next_unpaired_frame()
        {
            let received = Instant::now();
            let (stamp, step) = (*stamp, last_step + 1);
            estimated_for = Some((episode, step));
            let estimate = estimator.estimate_current(features);
            let estimate = checked(estimate, &mut estimator, &mut rejections);
            let action = last_action.expect("a pair was taken");
            let published = publish(
                &state_pub,
                &mut filter,
                action,
                estimate,
                stamp,
                episode,
                step,
            )
            .await;
            count_published(&mut report, &mut latencies, received, published);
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

/// Restarts the ring and the filter: a new episode, or a step missing inside one.
fn restart_ring(
    continuity: Continuity,
    applied: &CartPoleAction,
    (estimator, filter): (&mut StreamingEstimator, &mut Option<crate::filter::Ekf>),
    report: &mut EstimatorNodeReport,
    rejections: &mut Rejections,
) {
    if continuity == Continuity::Gap {
        report.step_gaps += 1;
        rejections.reject(
            NODE,
            "step gap",
            &format_args!(
                "episode {} jumped to step {}; ring restarts",
                applied.episode, applied.step
            ),
        );
    } else {
        report.episodes_seen += 1;
    }
    estimator.reset();
    if let Some(f) = filter {
        f.reset();
    }
}

/// The estimate, unless it is not finite (then the ring restarts: its window is suspect).
fn checked(
    estimate: Option<[f64; 4]>,
    estimator: &mut StreamingEstimator,
    rejections: &mut Rejections,
) -> Option<[f64; 4]> {
    let e = estimate?;
    if e.iter().all(|v| v.is_finite()) {
        return Some(e);
    }
    rejections.reject(NODE, "non-finite estimate", &format_args!("{e:?}"));
    estimator.reset();
    None
}

/// Publishes the state for (`episode`, `step`): with the EKF the filtered state and its
/// covariance (it predicts with `action` through a window that is refilling), without it the
/// estimate alone. None when there is nothing to publish, else whether it went out.
async fn publish(
    state_pub: &Publisher<CartPoleState>,
    filter: &mut Option<crate::filter::Ekf>,
    action: Action,
    estimate: Option<[f64; 4]>,
    stamp: Time,
    episode: u32,
    step: u64,
) -> Option<bool> {
    let (state, covariance) = match filter {
        Some(f) => (f.step(action, estimate), f.covariance()),
        None => (estimate, [0.0; 16]),
    };
    let mut msg = CartPoleState::new(Header::new(stamp), step, episode, state?);
    msg.covariance = covariance;
    match state_pub.async_publish(msg).await {
        Ok(()) => Some(true),
        Err(e) => {
            tracing::warn!(node = NODE, "estimate not sent: {e:?}");
            Some(false)
        }
    }
}

fn count_published(
    report: &mut EstimatorNodeReport,
    latencies: &mut Latencies,
    received: Instant,
    published: Option<bool>,
) {
    let Some(sent) = published else {
        return;
    };
    if report.frames_before_first_estimate.is_none() {
        report.frames_before_first_estimate = Some(report.frames_received);
    }
    report.states_published += u64::from(sent);
    latencies.add(received.elapsed());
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
