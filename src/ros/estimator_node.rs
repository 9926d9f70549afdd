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
//! It takes raw images of any supported encoding and size, or compressed ones (JPEG, PNG) with
//! `--image-transport compressed` (`--crop` picks the region a real camera sees the
//! cart in) and rejects bad images and actions with a counted, rate-limited warning.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use futures::StreamExt;
use ros2_client::Publisher;
use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};

use super::context::{ImageTransport, RosNode, compressed_topic, topics, until_matched};
use super::estimate_stream::{Due, EstimateStream};
use super::msgs::{
    CartPoleAction, CartPoleState, CompressedImage, Header, Image, Time, type_names,
};
use super::pairing::PairingCounts;
use super::qos::{self, ReliabilityKind};
use super::stats::{Latencies, LatencySummary, Rejections};
use crate::filter::FilterKind;
use crate::perception::{Perception, PerceptionCounts};
use crate::vision::{Crop, FRAME_BYTES, ImageError, Preprocessor, decode, decode_compressed};

#[derive(clap::Args, Debug, Clone, Serialize, Deserialize)]
pub struct EstimatorNodeConfig {
    /// Estimator model directory; default: the shipped one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Region of interest `X,Y,W,H` in pixels, cut before resizing to 64x64.
    #[arg(long)]
    pub crop: Option<Crop>,
    /// A calibrated camera file (`cartpole calibrate`): frames are cut through its window
    /// (where the track lies and how many pixels make a metre) instead of `--crop`.
    #[arg(long, conflicts_with = "crop")]
    #[serde(default)]
    pub camera: Option<PathBuf>,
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
    /// How images arrive (image_transport's names): `raw` (`sensor_msgs/Image` on
    /// `--image-topic`) or `compressed` (`sensor_msgs/CompressedImage`, jpeg or png, on
    /// `<image-topic>/compressed`).
    #[arg(long, value_enum, default_value = "raw")]
    #[serde(default)]
    pub image_transport: ImageTransport,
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
            camera: None,
            image_reliability: ReliabilityKind::BestEffort,
            filter: FilterKind::Ekf,
            paper: false,
            filter_noise: None,
            image_transport: ImageTransport::Raw,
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
    // A bad camera file fails here, before any DDS traffic.
    let window = crate::perception::calibration::window_of(cfg.camera.as_deref())?;
    let mut ros = RosNode::open(NODE)?;
    let image_qos = qos::image_subscription(cfg.image_reliability);
    let (raw_sub, compressed_sub) = match cfg.image_transport {
        ImageTransport::Raw => (
            Some(ros.subscription::<Image>(&cfg.image_topic, type_names::IMAGE, image_qos)?),
            None,
        ),
        ImageTransport::Compressed => (
            None,
            Some(ros.subscription::<CompressedImage>(
                &compressed_topic(&cfg.image_topic),
                type_names::COMPRESSED_IMAGE,
                image_qos,
            )?),
        ),
    };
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
    // One stream of images whichever transport: raw ones as they are, compressed ones as their
    // bytes, decoded below.
    let raw_images = raw_sub.as_ref().map(|s| {
        s.async_stream()
            .map(|m| {
                m.map(|(img, _)| Incoming::Raw(img))
                    .map_err(|e| format!("{e:?}"))
            })
            .boxed()
    });
    let compressed_images = compressed_sub.as_ref().map(|s| {
        s.async_stream()
            .map(|m| {
                m.map(|(img, _)| Incoming::Compressed(img))
                    .map_err(|e| format!("{e:?}"))
            })
            .boxed()
    });
    let mut images = raw_images.or(compressed_images).expect("one transport");
    let mut actions = Box::pin(action_sub.async_stream());
    let mut ready = ready;

    let mut pre = Preprocessor::new(cfg.crop).with_window(window);
    let mut frame = [0u8; FRAME_BYTES];
    let mut publisher = EstimatePublisher {
        state_pub: &state_pub,
        stream: EstimateStream::new(perception),
        report: EstimatorNodeReport::default(),
        rejections: Rejections::default(),
        latencies: Latencies::default(),
    };
    let image_publishers = || {
        raw_sub
            .as_ref()
            .map_or(0, |s| s.get_publisher_count(&ros.node))
            + compressed_sub
                .as_ref()
                .map_or(0, |s| s.get_publisher_count(&ros.node))
    };
    let mut matched = Box::pin(until_matched(|| {
        image_publishers() > 0
            && action_sub.get_publisher_count(&ros.node) > 0
            && state_pub.get_subscription_count(&ros.node) > 0
    }));
    tracing::info!(
        node = NODE,
        transport = ?cfg.image_transport,
        "estimating {} + {} -> {}",
        cfg.image_topic,
        cfg.applied_action_topic,
        cfg.estimated_state_topic
    );

    loop {
        tokio::select! {
            Some(msg) = images.next() => {
                let received = Instant::now();
                publisher.report.frames_received += 1;
                let img = match msg {
                    Ok(img) => img,
                    Err(e) => {
                        publisher.rejections.reject(NODE, "undecodable image message", &e);
                        continue;
                    }
                };
                if let Incoming::Raw(raw) = &img && raw.is_bigendian > 1 {
                    publisher.rejections.reject(NODE, "bad is_bigendian flag", &format_args!("is_bigendian = {}", raw.is_bigendian));
                    continue;
                }
                let stamp = img.stamp();
                match img.to_rgb().and_then(|rgb| pre.to_frame64_into(&rgb, &mut frame)) {
                    Ok(()) => {
                        let features = publisher.stream.perception.encode(&frame);
                        let due = publisher.stream.frame(stamp, features);
                        publisher.publish(due, received).await;
                    }
                    Err(e) => publisher.rejections.reject(NODE, e.reason(), &e),
                }
            }
            Some(msg) = actions.next() => {
                let received = Instant::now();
                publisher.report.actions_received += 1;
                match msg {
                    Ok((a, _)) => {
                        let (step, action) = (a.step, a.action);
                        match publisher.stream.action(a) {
                            Some(due) => publisher.publish(due, received).await,
                            None => publisher.rejections.reject(NODE, "action out of range", &format_args!("applied action {action} at step {step}")),
                        }
                    }
                    Err(e) => publisher.rejections.reject(NODE, "undecodable action message", &format_args!("{e:?}")),
                }
            }
            _ = &mut matched, if ready.is_some() => {
                let _ = ready.take().expect("checked").send(());
            }
            _ = shutdown.changed() => break,
        }
    }
    let report = publisher.finish();
    drop(matched);
    drop(images);
    drop(actions);
    drop(raw_sub);
    drop(compressed_sub);
    drop(action_sub);
    drop(state_pub);
    ros.close().await;
    Ok(report)
}

/// An image as it came off the wire.
enum Incoming {
    Raw(Image),
    Compressed(CompressedImage),
}

impl Incoming {
    fn stamp(&self) -> Time {
        match self {
            Incoming::Raw(i) => i.header.stamp,
            Incoming::Compressed(c) => c.header.stamp,
        }
    }

    fn to_rgb(&self) -> Result<crate::vision::RgbImage, ImageError> {
        match self {
            Incoming::Raw(img) => decode(&img.view()),
            Incoming::Compressed(c) => decode_compressed(&c.format, &c.data),
        }
    }
}

/// Perception behind the publisher, and the node's books on what it did.
struct EstimatePublisher<'a> {
    state_pub: &'a Publisher<CartPoleState>,
    stream: EstimateStream,
    report: EstimatorNodeReport,
    rejections: Rejections,
    latencies: Latencies,
}

impl EstimatePublisher<'_> {
    /// Publishes what perception made due, stamped with the newest frame it used; logs what it
    /// refused.
    async fn publish(&mut self, due: Vec<Due>, received: Instant) {
        for refusal in self.stream.perception.take_refusals() {
            self.rejections.reject(NODE, refusal.reason(), &refusal);
        }
        for Due { estimate: e, stamp } in due {
            let mut msg =
                CartPoleState::new(Header::new(stamp), e.key.step, e.key.episode, e.state);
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
    }

    /// The report, with the rejection counts, perception's counts and latencies filled in.
    fn finish(self) -> EstimatorNodeReport {
        let mut report = self.report;
        report.rejected = self.rejections.counts();
        report.pairing = self.stream.pairing_counts();
        report.perception = self.stream.perception.counts();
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
