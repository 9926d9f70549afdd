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

use super::context::{RosNode, topics, until_matched};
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
    let mut outlet = Outlet {
        state_pub: &state_pub,
        filter,
        report: EstimatorNodeReport::default(),
        rejections: Rejections::default(),
        latencies: Latencies::default(),
    };
    let current = estimator.target() == EstimateTarget::Current;
    // The current target: the action of the last pair, and the step last estimated.
    let mut last_action: Option<Action> = None;
    let mut estimated_for: Option<(u32, u64)> = None;
    let mut matched = Box::pin(until_matched(|| {
        image_sub.get_publisher_count(&ros.node) > 0
            && action_sub.get_publisher_count(&ros.node) > 0
            && state_pub.get_subscription_count(&ros.node) > 0
    }));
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
                outlet.report.frames_received += 1;
                let img = match msg {
                    Ok((img, _)) => img,
                    Err(e) => {
                        outlet.rejections.reject(NODE, "undecodable image message", &format_args!("{e:?}"));
                        continue;
                    }
                };
                if img.is_bigendian > 1 {
                    outlet.rejections.reject(NODE, "bad is_bigendian flag", &format_args!("is_bigendian = {}", img.is_bigendian));
                    continue;
                }
                match decode(&img.view()).and_then(|rgb| pre.to_frame64_into(&rgb, &mut frame)) {
                    Ok(()) => {
                        let features = estimator.encode(&frame);
                        pairer.push_frame(img.header.stamp, features)
                    }
                    Err(e) => {
                        outlet.rejections.reject(NODE, e.reason(), &e);
                        continue;
                    }
                }
            }
            Some(msg) = actions.next() => {
                outlet.report.actions_received += 1;
                match msg {
                    Ok((a, _)) if a.action <= 1 => pairer.push_action(a),
                    Ok((a, _)) => {
                        outlet.rejections.reject(NODE, "action out of range", &format_args!("applied action {} at step {}", a.action, a.step));
                        continue;
                    }
                    Err(e) => {
                        outlet.rejections.reject(NODE, "undecodable action message", &format_args!("{e:?}"));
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
            let continuity = position.advance(applied.episode, applied.step);
            if continuity != Continuity::Next {
                outlet.restart_ring(continuity, &applied, &mut estimator);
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
                    let out = Outgoing::new(before, stamp, e, step, received);
                    outlet.emit(&mut estimator, estimate, out).await;
                }
                last_action = Some(action);
                estimator.push_encoded(features, action);
                continue;
            }
            let estimate = estimator.push_encoded(features, action);
            let out = Outgoing::new(action, stamp, e, step + 1, received);
            outlet.emit(&mut estimator, estimate, out).await;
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
            let action = last_action.expect("a pair was taken");
            let out = Outgoing::new(action, stamp, episode, step, received);
            outlet.emit(&mut estimator, estimate, out).await;
        }
    }
    let mut report = outlet.finish();
    report.pairing = pairer.counts;
    drop(matched);
    drop(images);
    drop(actions);
    drop(image_sub);
    drop(action_sub);
    drop(state_pub);
    ros.close().await;
    Ok(report)
}

/// Where estimates go out, and the node's books on what it did.
struct Outlet<'a> {
    state_pub: &'a Publisher<CartPoleState>,
    filter: Option<crate::filter::Ekf>,
    report: EstimatorNodeReport,
    rejections: Rejections,
    latencies: Latencies,
}

/// What an estimate is published as: the state of (`episode`, `step`), stamped with the newest
/// frame it used; `action` led to that state (the filter predicts with it).
struct Outgoing {
    action: Action,
    stamp: Time,
    episode: u32,
    step: u64,
    /// When the message that completed the window arrived.
    received: Instant,
}

impl Outgoing {
    fn new(action: Action, stamp: Time, episode: u32, step: u64, received: Instant) -> Self {
        Self {
            action,
            stamp,
            episode,
            step,
            received,
        }
    }
}

impl Outlet<'_> {
    /// Restarts the ring and the filter: a new episode, or a step missing inside one.
    fn restart_ring(
        &mut self,
        continuity: Continuity,
        applied: &CartPoleAction,
        estimator: &mut StreamingEstimator,
    ) {
        if continuity == Continuity::Gap {
            self.report.step_gaps += 1;
            self.rejections.reject(
                NODE,
                "step gap",
                &format_args!(
                    "episode {} jumped to step {}; ring restarts",
                    applied.episode, applied.step
                ),
            );
        } else {
            self.report.episodes_seen += 1;
        }
        estimator.reset();
        if let Some(f) = &mut self.filter {
            f.reset();
        }
    }

    /// Publishes an estimate: with the EKF the filtered state and its covariance (it predicts
    /// through a window that is refilling), without it the estimate alone. A non-finite
    /// estimate is rejected and restarts the ring (its window is suspect).
    async fn emit(
        &mut self,
        estimator: &mut StreamingEstimator,
        estimate: Option<[f64; 4]>,
        out: Outgoing,
    ) {
        let estimate = estimate.filter(|e| {
            let finite = e.iter().all(|v| v.is_finite());
            if !finite {
                let why = format_args!("{e:?}");
                self.rejections.reject(NODE, "non-finite estimate", &why);
                estimator.reset();
            }
            finite
        });
        let (state, covariance) = match &mut self.filter {
            Some(f) => (f.step(out.action, estimate), f.covariance()),
            None => (estimate, [0.0; 16]),
        };
        let Some(state) = state else {
            return;
        };
        let mut msg = CartPoleState::new(Header::new(out.stamp), out.step, out.episode, state);
        msg.covariance = covariance;
        if self.report.frames_before_first_estimate.is_none() {
            self.report.frames_before_first_estimate = Some(self.report.frames_received);
        }
        match self.state_pub.async_publish(msg).await {
            Ok(()) => self.report.states_published += 1,
            Err(e) => tracing::warn!(node = NODE, "estimate not sent: {e:?}"),
        }
        self.latencies.add(out.received.elapsed());
    }

    /// The report, with the rejection counts and latencies filled in.
    fn finish(self) -> EstimatorNodeReport {
        let mut report = self.report;
        report.rejected = self.rejections.counts();
        report.action_to_state = self.latencies.summary();
        report
    }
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
