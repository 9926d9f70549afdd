//! Listening to topics for the recorder and the Foxglove bridge: a subscription per topic, each
//! message re-serialized to the CDR bytes it arrived as (plain CDR is deterministic, so these
//! are the publisher's bytes) and handed on with its publish and receive times.

use std::time::Duration;

use super::middleware::Subscription;
use futures::StreamExt;
use serde::Serialize;
use serde::de::DeserializeOwned;
use tokio::sync::{mpsc, watch};

use super::context::RosNode;
use super::middleware::AnyNode;
use super::msgs::{CameraInfo, CartPoleAction, CartPoleState, CompressedImage, Image};
use super::qos;
use super::types::{RosType, TopicSpec};

/// After the stop signal a tap reads on until its topic has been quiet this long...
const DRAIN_QUIET: Duration = Duration::from_millis(300);
/// ...but no longer than this in all.
const DRAIN_AT_MOST: Duration = Duration::from_secs(3);

/// One message as it arrived.
#[derive(Debug)]
pub struct Tapped {
    pub topic: String,
    pub ty: RosType,
    /// Encapsulation header and plain CDR body.
    pub cdr: Vec<u8>,
    /// The publisher's source timestamp (ns since the epoch), else the receive time.
    pub publish_time: u64,
    pub receive_time: u64,
}

pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The subscription QoS for a tapped topic: best effort for images (so any camera driver
/// matches; a reliable writer serves a best-effort reader), reliable with a deep history for
/// the rest.
fn tap_qos(ty: RosType) -> ros2_client::QosProfile {
    if ty.is_image() {
        qos::image_subscription(qos::ReliabilityKind::BestEffort)
    } else {
        qos::per_frame_deep_history()
    }
}

/// `specs` with each topic as `identity` resolves it (`--ros-args` namespace and remaps), so
/// what the tap records and shows is the name on the wire.
pub fn resolved(
    specs: Vec<TopicSpec>,
    identity: &super::names::NodeIdentity,
) -> anyhow::Result<Vec<TopicSpec>> {
    specs
        .into_iter()
        .map(|s| {
            Ok(TopicSpec {
                topic: identity.resolve(&s.topic)?,
                ty: s.ty,
            })
        })
        .collect()
}

/// How many publishers one tapped topic has matched.
type PublisherCount = Box<dyn Fn(&AnyNode) -> usize + Send + Sync>;

/// A subscription per topic, each a task that forwards what arrives until told to stop (and
/// ends with the number of messages it could not decode).
pub struct Taps {
    tasks: Vec<tokio::task::JoinHandle<u64>>,
    publisher_counts: Vec<PublisherCount>,
}

impl Taps {
    /// Subscribes every topic on `ros` and forwards what arrives to `tx` until `shutdown`.
    pub fn open(
        ros: &mut RosNode,
        topics: &[TopicSpec],
        tx: mpsc::Sender<Tapped>,
        shutdown: watch::Receiver<bool>,
    ) -> anyhow::Result<Self> {
        let mut taps = Taps {
            tasks: Vec::new(),
            publisher_counts: Vec::new(),
        };
        for spec in topics {
            match spec.ty {
                RosType::Image => taps.add::<Image>(ros, spec, &tx, &shutdown)?,
                RosType::CompressedImage => {
                    taps.add::<CompressedImage>(ros, spec, &tx, &shutdown)?
                }
                RosType::CameraInfo => taps.add::<CameraInfo>(ros, spec, &tx, &shutdown)?,
                RosType::CartPoleState => taps.add::<CartPoleState>(ros, spec, &tx, &shutdown)?,
                RosType::CartPoleAction => taps.add::<CartPoleAction>(ros, spec, &tx, &shutdown)?,
            }
        }
        Ok(taps)
    }

    fn add<M: Serialize + DeserializeOwned + Send + Sync + 'static>(
        &mut self,
        ros: &mut RosNode,
        spec: &TopicSpec,
        tx: &mpsc::Sender<Tapped>,
        shutdown: &watch::Receiver<bool>,
    ) -> anyhow::Result<()> {
        let sub: Subscription<M> =
            ros.subscription(&spec.topic, spec.ty.type_name(), tap_qos(spec.ty))?;
        let sub = std::sync::Arc::new(sub);
        let counter = sub.clone();
        self.publisher_counts
            .push(Box::new(move |node| counter.get_publisher_count(node)));
        let (topic, ty, tx, mut shutdown) =
            (spec.topic.clone(), spec.ty, tx.clone(), shutdown.clone());
        self.tasks.push(tokio::spawn(async move {
            let mut undecodable = 0;
            let mut stream = Box::pin(sub.async_stream());
            let mut draining_until = None;
            loop {
                let msg = match draining_until {
                    None => tokio::select! {
                        Some(m) = stream.next() => m,
                        _ = shutdown.changed() => {
                            draining_until = Some(tokio::time::Instant::now() + DRAIN_AT_MOST);
                            continue;
                        }
                    },
                    // Told to stop: what the publishers sent last may still be in flight (a
                    // loaded machine delays it by more than the launcher's grace period), so
                    // read on until the topic has been quiet for a while.
                    Some(until) => {
                        let left = until.saturating_duration_since(tokio::time::Instant::now());
                        let quiet = DRAIN_QUIET.min(left);
                        match tokio::time::timeout(quiet, stream.next()).await {
                            Ok(Some(m)) => m,
                            _ => break,
                        }
                    }
                };
                let receive_time = now_ns();
                let Ok((msg, info)) = msg else {
                    undecodable += 1;
                    tracing::warn!(topic, "undecodable message on a tapped topic");
                    continue;
                };
                let Ok(cdr) = super::cdr::encode(&msg) else {
                    undecodable += 1;
                    continue;
                };
                let publish_time = info
                    .source_timestamp()
                    .map(|t| t.to_nanos().max(0) as u64)
                    .unwrap_or(receive_time);
                let tapped = Tapped {
                    topic: topic.clone(),
                    ty,
                    cdr,
                    publish_time,
                    receive_time,
                };
                if tx.send(tapped).await.is_err() {
                    break;
                }
            }
            undecodable
        }));
        Ok(())
    }

    /// How many topics have at least one matched publisher now.
    pub fn topics_with_publishers(&self, node: &AnyNode) -> usize {
        self.publisher_counts.iter().filter(|c| c(node) > 0).count()
    }

    /// Waits for the tasks; returns the messages they could not decode.
    pub async fn join(self) -> u64 {
        let mut undecodable = 0;
        for t in self.tasks {
            undecodable += t.await.unwrap_or(0);
        }
        undecodable
    }
}
