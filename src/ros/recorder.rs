//! The recorder node (what `ros2 bag record` is): subscribes to topics and writes every message
//! as it arrives into an MCAP bag in rosbag2's layout (see `bag.rs`). Writing and zstd
//! compression run on their own thread, so a slow disk never stalls the subscriptions.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, oneshot, watch};

use super::bag::{BagWriter, TopicCount, our_offered_qos};
use super::context::{RosNode, topics};
use super::tap::{Tapped, Taps};
use super::types::{RosType, TopicSpec, parse_topic_list};

/// Every topic of the pipeline, relative: under the recorder's namespace (`/cartpole`).
pub fn default_topics() -> Vec<TopicSpec> {
    [
        (topics::IMAGE, RosType::Image),
        (topics::COMPRESSED_IMAGE, RosType::CompressedImage),
        (topics::CAMERA_INFO, RosType::CameraInfo),
        (topics::TRUE_STATE, RosType::CartPoleState),
        (topics::APPLIED_ACTION, RosType::CartPoleAction),
        (topics::ESTIMATED_STATE, RosType::CartPoleState),
        (topics::ACTION, RosType::CartPoleAction),
    ]
    .into_iter()
    .map(|(topic, ty)| TopicSpec {
        topic: topic.into(),
        ty,
    })
    .collect()
}

#[derive(clap::Args, Debug, Clone, Serialize, Deserialize)]
pub struct RecorderConfig {
    /// The bag to write (MCAP, rosbag2's `ros2` profile): `RUN.mcap` is one file; any other
    /// name a rosbag2 directory (`RUN/RUN_0.mcap` + `metadata.yaml`, as `ros2 bag record`).
    #[arg(long)]
    pub out: PathBuf,
    /// Comma-separated topics, each `NAME` or `NAME:pkg/msg/Type` (default: every `/cartpole`
    /// topic of the pipeline).
    #[arg(long)]
    #[serde(default)]
    pub topics: Option<String>,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long)]
    #[serde(default)]
    pub duration: Option<f64>,
}

impl RecorderConfig {
    pub fn topic_specs(&self) -> Result<Vec<TopicSpec>> {
        match &self.topics {
            Some(list) => parse_topic_list(list),
            None => Ok(default_topics()),
        }
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct RecorderReport {
    pub path: PathBuf,
    pub messages: u64,
    pub file_bytes: u64,
    pub seconds: f64,
    /// Messages and serialized bytes per topic (topics that got none are listed with 0).
    pub topics: BTreeMap<String, TopicCount>,
    pub undecodable: u64,
}

const NODE: &str = "recorder";

/// Records until `shutdown` (or `--duration`). With `ready`, says when at least `min_matched`
/// topics have a publisher (the launcher waits for it before the first frame).
pub async fn run(
    cfg: RecorderConfig,
    mut shutdown: watch::Receiver<bool>,
    ready: Option<(oneshot::Sender<()>, usize)>,
) -> Result<RecorderReport> {
    let identity = super::ros_args::installed().identity(NODE)?;
    let specs = super::tap::resolved(cfg.topic_specs()?, &identity)?;
    let mut bag = BagWriter::create(&cfg.out)?;
    for s in &specs {
        bag.add_topic(&s.topic, s.ty, &our_offered_qos(s.ty))?;
    }
    // The writer thread owns the bag; the subscriptions hand it what they receive.
    let (to_writer, mut writer_rx) = mpsc::channel::<Tapped>(1024);
    let writer = std::thread::spawn(move || -> Result<BagWriter> {
        while let Some(m) = writer_rx.blocking_recv() {
            bag.write(&m.topic, m.receive_time, m.publish_time, &m.cdr)?;
        }
        Ok(bag)
    });
    let mut ros = RosNode::open(NODE)?;
    let (stop_taps_tx, stop_taps) = watch::channel(false);
    let taps = Taps::open(&mut ros, &specs, to_writer.clone(), stop_taps)?;
    tracing::info!(
        node = NODE,
        topics = specs.len(),
        "recording into {}",
        cfg.out.display()
    );

    let t0 = Instant::now();
    let deadline = cfg
        .duration
        .map(|d| tokio::time::Instant::now() + Duration::from_secs_f64(d));
    let mut ready = ready;
    let mut poll = tokio::time::interval(Duration::from_millis(50));
    loop {
        tokio::select! {
            // The writer failed; its error is reported below.
            _ = to_writer.closed() => break,
            _ = poll.tick(), if ready.is_some() => {
                if let Some((_, want)) = &ready
                    && taps.topics_with_publishers(&ros.node) >= *want
                {
                    let _ = ready.take().expect("checked").0.send(());
                }
            }
            _ = async { tokio::time::sleep_until(deadline.expect("guarded")).await }, if deadline.is_some() => break,
            _ = shutdown.changed() => break,
        }
    }
    // Stop the subscriptions; once their senders are gone the writer drains and ends.
    let _ = stop_taps_tx.send(true);
    let undecodable = taps.join().await;
    drop(to_writer);
    let bag = writer
        .join()
        .map_err(|_| anyhow!("the bag writer thread panicked"))?
        .with_context(|| format!("writing {}", cfg.out.display()))?;
    ros.close().await;
    let topics = bag.topics.clone();
    let file_bytes = bag.finish()?;
    let report = RecorderReport {
        path: cfg.out.clone(),
        messages: topics.values().map(|c| c.messages).sum(),
        file_bytes,
        seconds: t0.elapsed().as_secs_f64(),
        topics,
        undecodable,
    };
    tracing::info!(
        node = NODE,
        messages = report.messages,
        mb = report.file_bytes as f64 / 1e6,
        "bag written: {}",
        cfg.out.display()
    );
    Ok(report)
}
