//! The replay node: publishes a bag's camera and actuator topics (images raw or compressed,
//! camera info, applied actions) with their recorded stamps and timing, as the camera and the
//! actuator driver did, so the estimator and the controller run on a recording unchanged.
//!
//! `--rate R` plays at R times the recorded speed. `--rate 0` plays as fast as the estimator
//! keeps up: before each frame it waits for the estimate of the frame before (stamped with it),
//! up to `--lockstep-timeout-ms`, except where no estimate is due (the first frames of an
//! episode, before the window is full). With `--loop` every pass shifts all stamps past the
//! previous pass, so the estimator sees time going forward.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use super::middleware::{AnyNode, Publisher};
use anyhow::{Result, anyhow, bail};
use futures::StreamExt;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};

use super::bag::{BagMessage, read_messages};
use super::context::{RosNode, WRITER_LINGER, topics, until_matched};
use super::msgs::{
    CameraInfo, CartPoleAction, CartPoleState, CompressedImage, Header, Image, Time, type_names,
};
use super::qos;
use super::types::RosType;

#[derive(clap::Args, Debug, Clone, Serialize, Deserialize)]
pub struct ReplayConfig {
    /// The bag: an `.mcap` file or a rosbag2 directory.
    #[arg(long)]
    pub bag: PathBuf,
    /// Speed against the recording (1: as recorded; 0: as fast as the estimator keeps up).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Play the bag again and again (until Ctrl-C).
    #[arg(long = "loop")]
    #[serde(default)]
    pub repeat: bool,
    /// Publish topic FROM as TO (`--remap /cam/image_raw:=/cartpole/image_raw`); repeatable.
    #[arg(long, value_parser = parse_remap)]
    #[serde(default)]
    pub remap: Vec<(String, String)>,
    /// Comma-separated topics of the bag to publish (default: its images, raw and compressed,
    /// camera info and applied actions: what a camera and an actuator publish).
    #[arg(long)]
    #[serde(default)]
    pub topics: Option<String>,
    /// With `--rate 0`: the estimates to wait for.
    #[arg(long, default_value = topics::ESTIMATED_STATE)]
    pub estimated_state_topic: String,
    /// With `--rate 0`: the longest wait for an estimate before the next frame goes anyway.
    #[arg(long, default_value_t = 500)]
    pub lockstep_timeout_ms: u64,
    /// Seconds to wait at start for a subscriber of each image and action topic (0: don't wait).
    #[arg(long, default_value_t = 10.0)]
    pub wait_for_peers: f64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            bag: PathBuf::new(),
            rate: 1.0,
            repeat: false,
            remap: Vec::new(),
            topics: None,
            estimated_state_topic: topics::ESTIMATED_STATE.into(),
            lockstep_timeout_ms: 500,
            wait_for_peers: 10.0,
        }
    }
}

/// `FROM:=TO`, as ROS writes remaps.
pub fn parse_remap(s: &str) -> Result<(String, String), String> {
    match s.split_once(":=") {
        Some((from, to)) if from.starts_with('/') && to.starts_with('/') => {
            Ok((from.to_string(), to.to_string()))
        }
        _ => Err(format!(
            "remap must be /FROM:=/TO (absolute topics), got {s:?}"
        )),
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplayReport {
    /// Messages published per (output) topic.
    pub published: BTreeMap<String, u64>,
    pub passes: u64,
    pub frames: u64,
    pub seconds: f64,
    pub frames_per_s: f64,
    /// With `--rate 0`: frames whose estimate did not come within the timeout.
    pub estimates_timed_out: u64,
    /// Bag messages that could not be decoded (skipped).
    pub undecodable: u64,
}

/// A publisher of one of the known types, fed with serialized messages.
enum AnyPublisher {
    Image(Publisher<Image>),
    CompressedImage(Publisher<CompressedImage>),
    CameraInfo(Publisher<CameraInfo>),
    State(Publisher<CartPoleState>),
    Action(Publisher<CartPoleAction>),
}

/// Messages that start with a `std_msgs/Header`.
trait Stamped: DeserializeOwned {
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! stamped {
    ($($t:ty),*) => {$(impl Stamped for $t { fn header_mut(&mut self) -> &mut Header { &mut self.header } })*};
}
stamped!(
    Image,
    CompressedImage,
    CameraInfo,
    CartPoleState,
    CartPoleAction
);

fn shifted<M: Stamped>(m: &BagMessage, shift_ns: i64) -> Result<M> {
    let mut msg: M = m.decode()?;
    if shift_ns != 0 {
        let h = msg.header_mut();
        h.stamp = Time::from_nanos(h.stamp.as_nanos() + shift_ns);
    }
    Ok(msg)
}

impl AnyPublisher {
    fn open(ros: &mut RosNode, topic: &str, ty: RosType) -> Result<Self> {
        let (img, other) = (qos::image_publisher(), qos::state_and_action());
        Ok(match ty {
            RosType::Image => Self::Image(ros.publisher(topic, type_names::IMAGE, img)?),
            RosType::CompressedImage => {
                Self::CompressedImage(ros.publisher(topic, type_names::COMPRESSED_IMAGE, img)?)
            }
            RosType::CameraInfo => {
                Self::CameraInfo(ros.publisher(topic, type_names::CAMERA_INFO, other)?)
            }
            RosType::CartPoleState => {
                Self::State(ros.publisher(topic, type_names::STATE, other)?)
            }
            RosType::CartPoleAction => {
                Self::Action(ros.publisher(topic, type_names::ACTION, other)?)
            }
        })
    }

    async fn publish(&self, m: &BagMessage, shift_ns: i64) -> Result<()> {
        let sent = match self {
            Self::Image(p) => p
                .async_publish(shifted(m, shift_ns)?)
                .await
                .map_err(|e| format!("{e:?}")),
            Self::CompressedImage(p) => p
                .async_publish(shifted(m, shift_ns)?)
                .await
                .map_err(|e| format!("{e:?}")),
            Self::CameraInfo(p) => p
                .async_publish(shifted(m, shift_ns)?)
                .await
                .map_err(|e| format!("{e:?}")),
            Self::State(p) => p
                .async_publish(shifted(m, shift_ns)?)
                .await
                .map_err(|e| format!("{e:?}")),
            Self::Action(p) => p
                .async_publish(shifted(m, shift_ns)?)
                .await
                .map_err(|e| format!("{e:?}")),
        };
        sent.map_err(|e| anyhow!("cannot publish on {}: {e}", m.topic))
    }

    fn subscription_count(&self, node: &AnyNode) -> usize {
        match self {
            Self::Image(p) => p.get_subscription_count(node),
            Self::CompressedImage(p) => p.get_subscription_count(node),
            Self::CameraInfo(p) => p.get_subscription_count(node),
            Self::State(p) => p.get_subscription_count(node),
            Self::Action(p) => p.get_subscription_count(node),
        }
    }
}

/// The bag's topics to publish, with their types, in order of first appearance.
type BagTopics = Vec<(String, RosType)>;

/// The bag's messages to publish, and which topics they go out on.
fn select(cfg: &ReplayConfig, all: Vec<BagMessage>) -> Result<(Vec<BagMessage>, BagTopics)> {
    let wanted: Option<Vec<String>> = cfg.topics.as_ref().map(|t| {
        t.split(',')
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect()
    });
    let picked: Vec<BagMessage> = all
        .into_iter()
        .filter(|m| match (&wanted, m.ty()) {
            (_, None) => false,
            (Some(w), Some(_)) => w.contains(&m.topic),
            (None, Some(ty)) => {
                ty.is_image()
                    || ty == RosType::CameraInfo
                    || (ty == RosType::CartPoleAction && m.topic.ends_with("applied_action"))
            }
        })
        .collect();
    if picked.is_empty() {
        bail!(
            "{}: nothing to replay (no image, camera info or applied-action topic{})",
            cfg.bag.display(),
            wanted.map_or(String::new(), |w| format!(" among {w:?}"))
        );
    }
    let mut topics: BagTopics = Vec::new();
    for m in &picked {
        if !topics.iter().any(|(t, _)| *t == m.topic) {
            topics.push((m.topic.clone(), m.ty().expect("filtered")));
        }
    }
    Ok((picked, topics))
}

const NODE: &str = "replay";

pub async fn run(
    cfg: ReplayConfig,
    mut shutdown: watch::Receiver<bool>,
    ready: Option<oneshot::Sender<()>>,
) -> Result<ReplayReport> {
    if !(cfg.rate >= 0.0 && cfg.rate.is_finite()) {
        bail!(
            "--rate must be 0 (as fast as the estimator keeps up) or positive, got {}",
            cfg.rate
        );
    }
    let (messages, bag_topics) = select(&cfg, read_messages(&cfg.bag, &[])?)?;
    let remapped = |t: &str| {
        cfg.remap
            .iter()
            .find(|(from, _)| from == t)
            .map_or_else(|| t.to_string(), |(_, to)| to.clone())
    };
    // The step of each frame, from the applied actions stamped with it (for `--rate 0`).
    let step_of_stamp: HashMap<Time, u64> = messages
        .iter()
        .filter(|m| m.ty() == Some(RosType::CartPoleAction))
        .filter_map(|m| m.decode::<CartPoleAction>().ok())
        .map(|a| (a.header.stamp, a.step))
        .collect();
    // The capture stamp of each frame (None for other messages), read once.
    let frame_stamps: Vec<Option<Time>> = messages
        .iter()
        .map(|m| {
            m.ty()
                .is_some_and(RosType::is_image)
                .then(|| m.stamp())
                .flatten()
        })
        .collect();
    let stamps: Vec<i64> = frame_stamps
        .iter()
        .flatten()
        .map(|t| t.as_nanos())
        .collect();
    let span_ns = match (stamps.iter().min(), stamps.iter().max()) {
        (Some(a), Some(b)) => b - a + 1_000_000_000,
        _ => 1_000_000_000,
    };

    let mut ros = RosNode::open(NODE)?;
    let mut publishers: HashMap<String, (String, AnyPublisher)> = HashMap::new();
    for (topic, ty) in &bag_topics {
        let out = remapped(topic);
        let publisher = AnyPublisher::open(&mut ros, &out, *ty)?;
        publishers.insert(topic.clone(), (out, publisher));
    }
    let estimates = ros.subscription::<CartPoleState>(
        &cfg.estimated_state_topic,
        type_names::STATE,
        qos::state_and_action(),
    )?;
    let mut estimate_stream = Box::pin(estimates.async_stream());

    if cfg.wait_for_peers > 0.0 {
        // Every topic the estimator needs (images, actions) has its reader before the first
        // message; camera info may have none.
        let matched = until_matched(|| {
            publishers
                .values()
                .filter(|(_, p)| !matches!(p, AnyPublisher::CameraInfo(_)))
                .all(|(_, p)| p.subscription_count(&ros.node) > 0)
                && (cfg.rate > 0.0 || estimates.get_publisher_count(&ros.node) > 0)
        });
        tokio::select! {
            r = tokio::time::timeout(Duration::from_secs_f64(cfg.wait_for_peers), matched) => if r.is_err() {
                tracing::warn!(node = NODE, "not every image and action topic has a subscriber after {} s; replaying anyway", cfg.wait_for_peers);
            },
            _ = shutdown.changed() => return Ok(ReplayReport::default()),
        }
    }
    if let Some(r) = ready {
        let _ = r.send(());
    }
    tracing::info!(
        node = NODE,
        messages = messages.len(),
        rate = cfg.rate,
        "replaying {}",
        cfg.bag.display()
    );

    let mut report = ReplayReport::default();
    let t0 = Instant::now();
    let first_log = messages[0].log_time;
    let timeout = Duration::from_millis(cfg.lockstep_timeout_ms);
    let mut newest_estimate: Option<Time> = None;
    // The frame whose estimate the next frame waits for, in this pass's stamps.
    let mut awaited: Option<Time> = None;
    'passes: loop {
        let shift_ns = report.passes as i64 * span_ns;
        let pass_start = tokio::time::Instant::now();
        for (m, frame_stamp) in messages.iter().zip(&frame_stamps) {
            if *shutdown.borrow() {
                break 'passes;
            }
            let ty = m.ty().expect("selected");
            if cfg.rate > 0.0 {
                let at = pass_start
                    + Duration::from_secs_f64((m.log_time - first_log) as f64 * 1e-9 / cfg.rate);
                tokio::select! {
                    _ = tokio::time::sleep_until(at) => {}
                    _ = shutdown.changed() => break 'passes,
                }
            } else if ty.is_image()
                && let Some(stamp) = awaited.take()
            {
                let deadline = tokio::time::Instant::now() + timeout;
                while newest_estimate.is_none_or(|t| t < stamp) {
                    tokio::select! {
                        Some(Ok((e, _))) = estimate_stream.next() => {
                            newest_estimate = Some(newest_estimate.map_or(e.header.stamp, |t| t.max(e.header.stamp)));
                        }
                        _ = tokio::time::sleep_until(deadline) => { report.estimates_timed_out += 1; break; }
                        _ = shutdown.changed() => break 'passes,
                    }
                }
            }
            let (out, publisher) = &publishers[&m.topic];
            if let Err(e) = publisher.publish(m, shift_ns).await {
                report.undecodable += 1;
                tracing::warn!(node = NODE, "skipped: {e:#}");
                continue;
            }
            *report.published.entry(out.clone()).or_default() += 1;
            if let Some(stamp) = *frame_stamp {
                report.frames += 1;
                if cfg.rate == 0.0 {
                    let due = step_of_stamp.get(&stamp).is_none_or(|&step| {
                        step.saturating_add(1) >= crate::perception::WINDOW as u64
                    });
                    let shifted_stamp = Time::from_nanos(stamp.as_nanos() + shift_ns);
                    awaited = due.then_some(shifted_stamp);
                }
            }
        }
        report.passes += 1;
        if !cfg.repeat {
            break;
        }
    }
    // The rate is the replay's own, without the linger for the last samples to leave.
    report.seconds = t0.elapsed().as_secs_f64();
    tokio::time::sleep(WRITER_LINGER).await;
    report.frames_per_s = report.frames as f64 / report.seconds.max(1e-9);
    drop(estimate_stream);
    drop(estimates);
    drop(publishers);
    ros.close().await;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn remaps_are_ros_style() {
        assert_eq!(
            parse_remap("/a/b:=/c").unwrap(),
            ("/a/b".to_string(), "/c".to_string())
        );
        assert!(parse_remap("/a=/c").is_err());
        assert!(parse_remap("a:=/c").is_err());
    }

    #[test]
    fn the_replay_config_defaults_are_the_flags_defaults() {
        let parsed = crate::flag_values::parsed_defaults::<ReplayConfig>(&["--bag", "x.mcap"]);
        let want = ReplayConfig {
            bag: "x.mcap".into(),
            ..Default::default()
        };
        assert_eq!(
            serde_json::to_value(parsed).unwrap(),
            serde_json::to_value(want).unwrap()
        );
    }
}
