//! The estimator node: the wire around the perception core. It decodes each image and runs the
//! CNN on it as it arrives, pairs images with applied actions by stamp (in either arrival
//! order), hands them to [`Perception`] keyed by the action's (episode, step), and publishes
//! what perception says is due on `/cartpole/estimated_state`. Timing, ring restarts, the
//! filter and refusals of estimates are all perception's; the node decides none of them.
//!
//! With the current target the frame after the newest pair stands for the next step, so its
//! estimate goes out before the action taken on it exists. When an episode ends that frame is
//! the next episode's first (the sim does not publish the terminal frame), so the one state
//! published for the step after an episode's last is not meaningful; the sim discards the
//! command that answers it, as it discards any command for an ended episode.
//!
//! It takes any supported encoding and size (`--crop` picks the region a real camera sees the
//! cart in) and rejects bad images and actions with a counted, rate-limited warning.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use futures::StreamExt;
use ros2_client::Publisher;
use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};

use super::context::{RosNode, topics, until_matched};
use super::msgs::{CartPoleAction, CartPoleState, Header, Image, Time, type_names};
use super::pairing::{Pairer, PairingCounts};
use super::qos::{self, ReliabilityKind};
use super::stats::{Latencies, LatencySummary, Rejections};
use crate::filter::FilterKind;
use crate::perception::{
    Estimate, EstimateTarget, Features, Perception, PerceptionCounts, StepKey,
};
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
    /// Filter over the estimate: `ekf` (the default loop) also fills the published covariance;
    /// `none` publishes the learned estimate as it is (the paper's configuration).
    #[arg(long, value_enum, default_value = "ekf")]
    pub filter: FilterKind,
    /// The paper's configuration: publish the raw learned estimate (`--filter none`).
    #[arg(long, conflicts_with = "filter")]
    #[serde(default)]
    pub paper: bool,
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

/// The flags' defaults (a test checks they agree).
impl Default for EstimatorNodeConfig {
    fn default() -> Self {
        Self {
            model: None,
            crop: None,
            image_reliability: ReliabilityKind::BestEffort,
            filter: FilterKind::Ekf,
            paper: false,
            filter_noise: None,
            image_topic: topics::IMAGE.into(),
            applied_action_topic: topics::APPLIED_ACTION.into(),
            estimated_state_topic: topics::ESTIMATED_STATE.into(),
        }
    }
}

impl EstimatorNodeConfig {
    /// The filter this node runs (`none` under `--paper`).
    pub fn filter_kind(&self) -> FilterKind {
        crate::perception::filter_for(self.paper, self.filter)
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct EstimatorNodeReport {
    pub frames_received: u64,
    pub actions_received: u64,
    pub states_published: u64,
    pub pairing: PairingCounts,
    /// What perception saw of the stream: episodes (ring restarts on a new one), step gaps
    /// (ring restarts inside one), refused estimates.
    pub perception: PerceptionCounts,
    pub rejected: BTreeMap<String, u64>,
    /// From receiving the message that completes a window (the paper's target: the action after
    /// the newest frame; the current target: that frame or the action before it) to publishing.
    pub action_to_state: LatencySummary,
    /// Frames taken before the first estimate went out (4 when the first window was whole).
    pub frames_before_first_estimate: Option<u64>,
}

const NODE: &str = "estimator";

pub async fn run(
    cfg: EstimatorNodeConfig,
    perception: Perception,
    mut shutdown: watch::Receiver<bool>,
    ready: Option<oneshot::Sender<()>>,
) -> Result<EstimatorNodeReport> {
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
    let mut pairer: Pairer<Features> = Pairer::default();
    let mut publisher = EstimatePublisher {
        state_pub: &state_pub,
        perception,
        report: EstimatorNodeReport::default(),
        rejections: Rejections::default(),
        latencies: Latencies::default(),
        newest_pair: None,
    };
    let current = publisher.perception.target() == EstimateTarget::Current;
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
                publisher.report.frames_received += 1;
                let img = match msg {
                    Ok((img, _)) => img,
                    Err(e) => {
                        publisher.rejections.reject(NODE, "undecodable image message", &format_args!("{e:?}"));
                        continue;
                    }
                };
                if img.is_bigendian > 1 {
                    publisher.rejections.reject(NODE, "bad is_bigendian flag", &format_args!("is_bigendian = {}", img.is_bigendian));
                    continue;
                }
                match decode(&img.view()).and_then(|rgb| pre.to_frame64_into(&rgb, &mut frame)) {
                    Ok(()) => {
                        let features = publisher.perception.encode(&frame);
                        pairer.push_frame(img.header.stamp, features)
                    }
                    Err(e) => {
                        publisher.rejections.reject(NODE, e.reason(), &e);
                        continue;
                    }
                }
            }
            Some(msg) = actions.next() => {
                publisher.report.actions_received += 1;
                match msg {
                    Ok((a, _)) if a.action <= 1 => pairer.push_action(a),
                    Ok((a, _)) => {
                        publisher.rejections.reject(NODE, "action out of range", &format_args!("applied action {} at step {}", a.action, a.step));
                        continue;
                    }
                    Err(e) => {
                        publisher.rejections.reject(NODE, "undecodable action message", &format_args!("{e:?}"));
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
            publisher.pair(stamp, features, &applied).await;
        }
        // The current target: the frame after the newest pair stands for the next step; with
        // the 3 pairs before it, it gives that step's state as soon as it is here.
        if current
            && let Some(next) = publisher
                .newest_pair
                .map(|k| StepKey::new(k.episode, k.step + 1))
            && let Some((stamp, features)) = pairer.next_unpaired_frame()
        {
            let (stamp, features) = (*stamp, features.clone());
            publisher.frame(next, stamp, features).await;
        }
    }
    let mut report = publisher.finish();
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

/// Perception behind the publisher, and the node's books on what it did.
struct EstimatePublisher<'a> {
    state_pub: &'a Publisher<CartPoleState>,
    perception: Perception,
    report: EstimatorNodeReport,
    rejections: Rejections,
    latencies: Latencies,
    /// The step of the newest frame-and-action pair given to perception.
    newest_pair: Option<StepKey>,
}

impl EstimatePublisher<'_> {
    /// A frame and the action applied after it: both go to perception under the action's step.
    async fn pair(&mut self, stamp: Time, features: Features, applied: &CartPoleAction) {
        let received = Instant::now();
        let key = StepKey::new(applied.episode, applied.step);
        let action = Action::from_index(applied.action).expect("checked on arrival");
        let at_frame = self.perception.frame_features(key, features);
        self.publish(at_frame, stamp, received).await;
        let at_action = self.perception.action(key, action);
        self.publish(at_action, stamp, received).await;
        self.newest_pair = Some(key);
    }

    /// A frame on its own (its step inferred from the newest pair).
    async fn frame(&mut self, key: StepKey, stamp: Time, features: Features) {
        let received = Instant::now();
        let estimate = self.perception.frame_features(key, features);
        self.publish(estimate, stamp, received).await;
    }

    /// Publishes what perception made due, stamped with the newest frame it used; logs what it
    /// refused.
    async fn publish(&mut self, estimate: Option<Estimate>, stamp: Time, received: Instant) {
        for refusal in self.perception.take_refusals() {
            self.rejections.reject(NODE, refusal.reason(), &refusal);
        }
        let Some(e) = estimate else {
            return;
        };
        let mut msg = CartPoleState::new(Header::new(stamp), e.key.step, e.key.episode, e.state);
        msg.covariance = e.covariance.unwrap_or([0.0; 16]);
        if self.report.frames_before_first_estimate.is_none() {
            self.report.frames_before_first_estimate = Some(self.report.frames_received);
        }
        match self.state_pub.async_publish(msg).await {
            Ok(()) => self.report.states_published += 1,
            Err(e) => tracing::warn!(node = NODE, "estimate not sent: {e:?}"),
        }
        self.latencies.add(received.elapsed());
    }

    /// The report, with the rejection counts, perception's counts and latencies filled in.
    fn finish(self) -> EstimatorNodeReport {
        let mut report = self.report;
        report.rejected = self.rejections.counts();
        report.perception = self.perception.counts();
        report.action_to_state = self.latencies.summary();
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimator_config_defaults_are_the_flags_defaults() {
        crate::flag_values::assert_default_is_the_flags::<EstimatorNodeConfig>(&[]);
    }
}
