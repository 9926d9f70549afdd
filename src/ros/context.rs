//! Opening a ROS 2 node: the DDS domain from `ROS_DOMAIN_ID` (ros2-client's `Context::new()`
//! ignores it), the `/cartpole` namespace, topic names with remapping, and the node's spinner
//! on the tokio runtime.

use anyhow::{Result, anyhow, bail};
use ros2_client::dds::rustdds::Topic;
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher,
    QosProfile, Subscription,
};
use serde::Serialize;
use serde::de::DeserializeOwned;

/// Namespace of every node and default topic.
pub const NAMESPACE: &str = "/cartpole";

/// Default topic names (relative ones resolve under the node's namespace).
pub mod topics {
    pub const IMAGE: &str = "/cartpole/image_raw";
    /// image_transport's name for the compressed stream of `IMAGE`.
    pub const COMPRESSED_IMAGE: &str = "/cartpole/image_raw/compressed";
    pub const CAMERA_INFO: &str = "/cartpole/camera_info";
    pub const APPLIED_ACTION: &str = "/cartpole/applied_action";
    pub const ESTIMATED_STATE: &str = "/cartpole/estimated_state";
    pub const ACTION: &str = "/cartpole/action";
    pub const TRUE_STATE: &str = "/cartpole/true_state";
}

/// The DDS domain: `ROS_DOMAIN_ID` if set (0..=232, as ROS 2 allows), else 0.
pub fn domain_id_from_env() -> Result<u16> {
    match std::env::var("ROS_DOMAIN_ID") {
        Ok(v) if !v.trim().is_empty() => parse_domain_id(&v),
        _ => Ok(0),
    }
}

fn parse_domain_id(v: &str) -> Result<u16> {
    let id: u16 = v
        .trim()
        .parse()
        .map_err(|_| anyhow!("ROS_DOMAIN_ID must be an integer in 0..=232, got {v:?}"))?;
    if id > 232 {
        bail!("ROS_DOMAIN_ID must be in 0..=232, got {id}");
    }
    Ok(id)
}

/// `/a/b/topic` or `topic` to ros2-client's `Name`.
pub fn topic_name(full: &str) -> Result<Name> {
    let (ns, base) = match full.rfind('/') {
        Some(0) => ("/", &full[1..]),
        Some(i) => (&full[..i], &full[i + 1..]),
        None => ("", full),
    };
    Name::new(ns, base).map_err(|e| anyhow!("bad topic name {full:?}: {e:?}"))
}

/// image_transport's transports the nodes speak.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum ImageTransport {
    /// `sensor_msgs/Image` on the image topic.
    #[default]
    Raw,
    /// `sensor_msgs/CompressedImage` (jpeg or png) on `<image topic>/compressed`.
    Compressed,
}

/// image_transport's topic of the compressed stream of an image topic.
pub fn compressed_topic(image_topic: &str) -> String {
    format!("{}/compressed", image_topic.trim_end_matches('/'))
}

/// Resolves once `matched()` holds (give it the match counts of a node's publishers and
/// subscriptions), re-reading it every 50 ms.
///
/// Not ros2-client's `wait_for_publisher` / `wait_for_subscription`: those wake only on a graph
/// event, which the spinner sends through a channel of 8 with `try_send`, dropping it when the
/// channel is full. With several nodes coming up at once on a busy machine, the one event a
/// waiter needed can be dropped, and it then waits for an unrelated one (our best explanation of
/// a launch that once stalled ~30 s in the lockstep tests). The match counts read here are
/// updated by the spinner whatever happens to the events.
pub async fn until_matched(matched: impl Fn() -> bool) {
    while !matched() {
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}

/// One node with its own DDS participant, spinning on the current tokio runtime.
pub struct RosNode {
    pub node: Node,
    spinner: tokio::task::JoinHandle<()>,
    // Kept so the participant outlives the node and its spinner.
    context: Context,
}

impl RosNode {
    pub fn open(name: &str) -> Result<Self> {
        let domain = domain_id_from_env()?;
        let context = Context::with_options(ContextOptions::new().domain_id(domain))
            .map_err(|e| anyhow!("cannot open DDS domain {domain}: {e:?}"))?;
        let mut node = context
            .new_node(
                NodeName::new(NAMESPACE, name)
                    .map_err(|e| anyhow!("bad node name {name:?}: {e:?}"))?,
                NodeOptions::new().enable_rosout(true),
            )
            .map_err(|e| anyhow!("cannot create node {name}: {e:?}"))?;
        let spinner = node
            .spinner()
            .map_err(|e| anyhow!("cannot start the spinner of {name}: {e:?}"))?;
        let node_name = name.to_string();
        let spinner = tokio::spawn(async move {
            if let Err(e) = spinner.spin().await {
                tracing::warn!(node = node_name, "spinner stopped: {e:?}");
            }
        });
        tracing::info!(node = name, namespace = NAMESPACE, domain, "node up");
        Ok(Self {
            node,
            spinner,
            context,
        })
    }

    /// Shuts down in order: the node (which stops its spinner), the spinner's readers, then the
    /// participant. Drop this node's publishers and subscriptions first.
    pub async fn close(self) {
        let RosNode {
            node,
            spinner,
            context,
        } = self;
        drop(node);
        let _ = tokio::time::timeout(std::time::Duration::from_secs(2), spinner).await;
        drop(context);
    }

    fn topic(&self, topic: &str, type_name: (&str, &str), qos: &QosProfile) -> Result<Topic> {
        self.node
            .create_topic(
                &topic_name(topic)?,
                MessageTypeName::new(type_name.0, type_name.1),
                qos,
            )
            .map_err(|e| anyhow!("cannot create topic {topic}: {e:?}"))
    }

    pub fn publisher<M: Serialize>(
        &mut self,
        topic: &str,
        type_name: (&str, &str),
        qos: QosProfile,
    ) -> Result<Publisher<M>> {
        let t = self.topic(topic, type_name, &qos)?;
        self.node
            .create_publisher(&t, Some(qos))
            .map_err(|e| anyhow!("cannot publish {topic}: {e:?}"))
    }

    pub fn subscription<M: DeserializeOwned + 'static>(
        &mut self,
        topic: &str,
        type_name: (&str, &str),
        qos: QosProfile,
    ) -> Result<Subscription<M>> {
        let t = self.topic(topic, type_name, &qos)?;
        self.node
            .create_subscription(&t, Some(qos))
            .map_err(|e| anyhow!("cannot subscribe {topic}: {e:?}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn domain_ids_follow_ros_rules() {
        assert_eq!(parse_domain_id(" 42 ").unwrap(), 42);
        assert!(parse_domain_id("233").is_err());
        assert!(parse_domain_id("-1").is_err());
        assert!(parse_domain_id("x").is_err());
    }

    #[test]
    fn topic_names_split_at_the_last_slash() {
        assert_eq!(
            topic_name("/cartpole/image_raw").unwrap().to_string(),
            "/cartpole/image_raw"
        );
        assert_eq!(topic_name("/image").unwrap().to_string(), "/image");
        assert!(topic_name("/cartpole/").is_err());
    }
}
