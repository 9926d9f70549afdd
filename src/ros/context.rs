//! Opening a ROS 2 node: the DDS domain from `ROS_DOMAIN_ID` (ros2-client's `Context::new()`
//! ignores it), its name and namespace from `--ros-args` (default `/cartpole`), topic names
//! resolved and remapped as rcl does, and the node's spinner on the tokio runtime.

use anyhow::{Result, anyhow, bail};
use ros2_client::dds::rustdds::policy::ResourceLimits;
use ros2_client::dds::rustdds::{QosPolicies, QosPolicyBuilder, RTPSEntity, Topic, TopicKind};
use ros2_client::dds::{Context, ContextOptions};
use ros2_client::{Gid, MessageTypeName, Name, NodeName, NodeOptions, QosProfile};
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::follow::Rig;
use super::middleware::{AnyNode, Middleware, Publisher, Server, Subscription};
use super::names::NodeIdentity;

/// Default topic names: relative, so they resolve under the node's namespace (`/cartpole`
/// unless `--ros-args -r __ns:=/rig2`), as a ROS driver's topics do.
pub mod topics {
    pub const IMAGE: &str = "image_raw";
    /// image_transport's name for the compressed stream of `IMAGE`.
    pub const COMPRESSED_IMAGE: &str = "image_raw/compressed";
    pub const CAMERA_INFO: &str = "camera_info";
    pub const APPLIED_ACTION: &str = "applied_action";
    pub const ESTIMATED_STATE: &str = "estimated_state";
    pub const ACTION: &str = "action";
    pub const TRUE_STATE: &str = "true_state";
}

/// How long `release_paced` waits after each endpoint it drops.
const RELEASE_PAUSE: std::time::Duration = std::time::Duration::from_millis(10);

/// Drops DDS endpoints (publishers, subscriptions, servers) one at a time, with a pause after
/// each. RustDDS 0.15.1 hands every removal to the participant's event loop through a 4-slot
/// channel with a 20 ms timeout and logs an ERROR ("Cannot remove Writer GUID ...
/// TrySendError::Full") when it stays full; a node dropping its dozen endpoints at once (its
/// parameter services' seven, then its publishers) overflowed it at the end of lockstep runs,
/// while that loop was busy. Streams borrowing a subscription go first, by the caller.
pub async fn release_paced(endpoints: Vec<Box<dyn Send + '_>>) {
    for endpoint in endpoints {
        drop(endpoint);
        tokio::time::sleep(RELEASE_PAUSE).await;
    }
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

/// An absolute `/a/b/topic` to ros2-client's `Name`.
fn topic_name(full: &str) -> Result<Name> {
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

impl ImageTransport {
    /// The topic this transport carries `image_topic`'s frames on.
    pub fn topic_of(self, image_topic: &str) -> String {
        match self {
            ImageTransport::Raw => image_topic.to_string(),
            ImageTransport::Compressed => compressed_topic(image_topic),
        }
    }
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

/// Resolves at Ctrl-C (SIGINT) or SIGTERM (what `docker stop`, systemd and process managers
/// send), naming which; every long-running command stops the same way on either.
pub async fn stop_requested() -> &'static str {
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = tokio::signal::ctrl_c() => "Ctrl-C",
        _ = term => "SIGTERM",
    }
}

/// How long a node that ends by itself (the camera sim after its last episode, a replay) keeps
/// its writers after the last sample. A reliable writer repairs what a reader missed only while
/// it exists, and ros2-client does not expose RustDDS's `wait_for_acknowledgments`; without this
/// a loaded machine lost a recording's last applied action about one run in five.
pub const WRITER_LINGER: std::time::Duration = std::time::Duration::from_millis(500);

/// One node with its own DDS participant spinning on the current tokio runtime, or its own
/// Zenoh session (`super::middleware`).
pub struct RosNode {
    /// What publishers and subscriptions count their matches against.
    pub node: AnyNode,
    /// Name, namespace and remaps from `--ros-args`.
    pub identity: NodeIdentity,
    // Kept so the participant or session outlives the node.
    backend: Backend,
    name: String,
    /// The participant runs DDS Security (with an enclave's keys).
    secured: bool,
}

/// A topic of the node's middleware.
enum AnyTopic {
    Dds(Topic),
    #[cfg(feature = "zenoh")]
    Zenoh(ros2_client::zenoh::Topic),
}

enum Backend {
    Dds {
        spinner: tokio::task::JoinHandle<()>,
        context: Context,
    },
    #[cfg(feature = "zenoh")]
    Zenoh(ros2_client::zenoh::Context),
}

impl RosNode {
    /// Opens the node our code calls `name` on the process's middleware; `--ros-args` may
    /// rename it and move it.
    pub fn open(name: &str) -> Result<Self> {
        match super::middleware::installed()? {
            Middleware::Dds => Self::open_dds(name),
            #[cfg(feature = "zenoh")]
            Middleware::Zenoh => Self::open_zenoh(name),
            #[cfg(not(feature = "zenoh"))]
            Middleware::Zenoh => unreachable!("installed() checks the build"),
        }
    }

    fn open_dds(name: &str) -> Result<Self> {
        let ros_args = super::ros_args::installed();
        let identity = ros_args.identity(name)?;
        let domain = domain_id_from_env()?;
        let fqn = identity.fully_qualified_name();
        let own_enclave = format!(
            "{}/{}",
            identity.namespace.trim_end_matches('/'),
            super::security::role_of(name)
        );
        let keys =
            super::security::installed()?.enclave_dir(ros_args.enclave.as_deref(), &own_enclave)?;
        let mut options = ContextOptions::new().domain_id(domain);
        if let Some(dir) = &keys {
            // The keys are unencrypted PKCS#8, as SROS2 writes them: no password.
            options = options.enable_security(dir, String::new());
        }
        let context = Context::with_options(options).map_err(|e| match &keys {
            Some(dir) => anyhow!(
                "cannot open DDS domain {domain} with the keys in {}: {e:?}",
                dir.display()
            ),
            None => anyhow!("cannot open DDS domain {domain}: {e:?}"),
        })?;
        let mut node = context
            .new_node(
                NodeName::new(&identity.namespace, &identity.name)
                    .map_err(|e| anyhow!("bad node name {fqn:?}: {e:?}"))?,
                // Our own parameter services (`super::params`) describe each parameter;
                // ros2-client's would answer on the same names.
                NodeOptions::new()
                    .enable_rosout(ros_args.rosout_logs)
                    .start_parameter_services(false),
            )
            .map_err(|e| anyhow!("cannot create node {fqn}: {e:?}"))?;
        let spinner = node
            .spinner()
            .map_err(|e| anyhow!("cannot start the spinner of {name}: {e:?}"))?;
        let node_name = name.to_string();
        let spinner = tokio::spawn(async move {
            if let Err(e) = spinner.spin().await {
                tracing::warn!(node = node_name, "spinner stopped: {e:?}");
            }
        });
        super::rosout::register(name, &identity, node.logging_handle());
        let enclave = keys.as_ref().map(|d| d.display().to_string());
        let participant = context.domain_participant().guid();
        tracing::info!(
            node = name,
            name = fqn,
            domain,
            ?enclave,
            ?participant,
            "node up"
        );
        Ok(Self {
            node: AnyNode::Dds(node),
            identity,
            backend: Backend::Dds { spinner, context },
            name: name.to_string(),
            secured: keys.is_some(),
        })
    }

    /// A node on its own Zenoh session (rmw_zenoh's configuration: `super::middleware`). DDS
    /// Security does not apply to Zenoh: security switched on is refused rather than ignored.
    #[cfg(feature = "zenoh")]
    fn open_zenoh(name: &str) -> Result<Self> {
        let ros_args = super::ros_args::installed();
        let identity = ros_args.identity(name)?;
        let domain = domain_id_from_env()?;
        let fqn = identity.fully_qualified_name();
        if super::security::installed()?.enabled {
            bail!(
                "{fqn}: ROS_SECURITY_ENABLE=true (DDS Security) needs the DDS middleware; \
                 Zenoh secures its links with TLS in its own configuration"
            );
        }
        let config = super::middleware::zenoh_config()?;
        let context = ros2_client::zenoh::Context::with_options(
            ros2_client::zenoh::ContextOptions::new()
                .domain_id(domain)
                .zenoh_config(config),
        )
        .map_err(|e| anyhow!("cannot open a Zenoh session for {fqn}: {e:?}"))?;
        let node = context
            .new_node(
                NodeName::new(&identity.namespace, &identity.name)
                    .map_err(|e| anyhow!("bad node name {fqn:?}: {e:?}"))?,
                // Our parameter services, as on DDS; rosout goes through tracing only.
                NodeOptions::new()
                    .enable_rosout(false)
                    .start_parameter_services(false),
            )
            .map_err(|e| anyhow!("cannot create node {fqn}: {e:?}"))?;
        let session = context.session().zid();
        tracing::info!(node = name, name = fqn, domain, %session, "node up (Zenoh)");
        Ok(Self {
            node: AnyNode::Zenoh(node),
            identity,
            backend: Backend::Zenoh(context),
            name: name.to_string(),
            secured: false,
        })
    }

    /// Shuts down in order: the node (which stops its spinner), the spinner's readers, then the
    /// participant or session. Drop this node's publishers and subscriptions first.
    pub async fn close(self) {
        let RosNode {
            node,
            identity: _,
            backend,
            name,
            secured: _,
        } = self;
        super::rosout::unregister(&name);
        drop(node);
        match backend {
            Backend::Dds { spinner, context } => {
                let _ = tokio::time::timeout(std::time::Duration::from_secs(2), spinner).await;
                drop(context);
            }
            #[cfg(feature = "zenoh")]
            Backend::Zenoh(context) => drop(context),
        }
    }

    /// The middleware this node speaks.
    pub fn middleware(&self) -> Middleware {
        match self.backend {
            Backend::Dds { .. } => Middleware::Dds,
            #[cfg(feature = "zenoh")]
            Backend::Zenoh(_) => Middleware::Zenoh,
        }
    }

    /// Whether the node's participant runs DDS Security.
    pub fn secured(&self) -> bool {
        self.secured
    }

    /// What this node's participant knows of publishers that left the graph (on Zenoh, none
    /// is known to leave: a follower keeps the publisher it took).
    pub fn departures(&self) -> super::follow::Departures {
        match &self.backend {
            Backend::Dds { context, .. } => {
                super::follow::Departures::of(&context.domain_participant())
            }
            #[cfg(feature = "zenoh")]
            Backend::Zenoh(_) => super::follow::Departures::default(),
        }
    }

    /// Whether this node's participant has discovered, on each topic of `writers_on`, a writer
    /// of another node of `rig`, and on each of `readers_on` a reader of one. A launch's nodes
    /// start only then: the counts of matched endpoints cannot tell a second launch's nodes on
    /// the domain from this launch's, and a sim that started on the strength of the other
    /// launch's estimator sent its warm-up frames before its own estimator had matched it.
    /// Always true without a rig, or on Zenoh (there the counts decide).
    pub fn rig_discovered(
        &self,
        rig: Option<&Rig>,
        writers_on: &[&str],
        readers_on: &[&str],
    ) -> bool {
        let (Some(rig), Backend::Dds { context, .. }) = (rig, &self.backend) else {
            return true;
        };
        let dds_names = |topics: &[&str]| -> Result<Vec<String>> {
            topics.iter().map(|t| self.dds_topic_name(t)).collect()
        };
        let (Ok(writers_on), Ok(readers_on)) = (dds_names(writers_on), dds_names(readers_on))
        else {
            return false;
        };
        let participant = context.domain_participant();
        let writers = participant.discovered_writers();
        let readers = participant.discovered_readers();
        writers_on.iter().all(|topic| {
            writers.iter().any(|w| {
                w.publication_topic_data.topic_name == *topic
                    && rig.admits(Gid::from(w.writer_proxy.remote_writer_guid))
            })
        }) && readers_on.iter().all(|topic| {
            readers.iter().any(|r| {
                r.subscription_topic_data.topic_name() == topic
                    && rig.admits(Gid::from(r.reader_proxy.remote_reader_guid))
            })
        })
    }

    /// The GID of this node's DDS participant, for a node with no publisher to join a
    /// [`Rig`] with (on Zenoh, where GIDs name publishers, none).
    pub fn participant_gid(&self) -> Option<Gid> {
        match &self.backend {
            Backend::Dds { context, .. } => Some(Gid::from(context.domain_participant().guid())),
            #[cfg(feature = "zenoh")]
            Backend::Zenoh(_) => None,
        }
    }

    /// The DDS topic `topic` is on for this node (`rt/...`).
    fn dds_topic_name(&self, topic: &str) -> Result<String> {
        let node_name = NodeName::new(&self.identity.namespace, &self.identity.name)
            .map_err(|e| anyhow!("bad node name: {e:?}"))?;
        Ok(topic_name(&self.resolve(topic)?)?.to_dds_name("rt", &node_name, ""))
    }

    /// The name our code opened the node under (the `node` field of its log events).
    pub fn code_name(&self) -> &str {
        &self.name
    }

    /// `/ns/name`, as ROS tools show the node.
    pub fn fully_qualified_name(&self) -> String {
        self.identity.fully_qualified_name()
    }

    /// The absolute name `topic` (relative, absolute or `~/private`) has for this node.
    pub fn resolve(&self, topic: &str) -> Result<String> {
        self.identity.resolve(topic)
    }

    /// The topic `topic` as this node names it, on its middleware. With `max_samples`, the DDS
    /// topic is made on the participant with that resource limit (`subscription_capped`).
    fn topic(
        &self,
        topic: &str,
        type_name: (&str, &str),
        qos: &QosProfile,
        max_samples: Option<i32>,
    ) -> Result<AnyTopic> {
        let resolved = self.resolve(topic)?;
        if resolved != topic {
            tracing::debug!(node = self.name, "{topic} resolves to {resolved}");
        }
        let name = topic_name(&resolved)?;
        let type_name = MessageTypeName::new(type_name.0, type_name.1);
        let made = match (&self.node, &self.backend, max_samples) {
            (AnyNode::Dds(node), _, None) => node
                .create_topic(&name, type_name, qos)
                .map(AnyTopic::Dds)
                .map_err(|e| format!("{e:?}")),
            (AnyNode::Dds(_), Backend::Dds { context, .. }, Some(max_samples)) => {
                let capped = QosPolicies::from(qos).modify_by(
                    &QosPolicyBuilder::new()
                        .resource_limits(ResourceLimits {
                            max_samples,
                            max_instances: 1,
                            max_samples_per_instance: max_samples,
                        })
                        .build(),
                );
                context
                    .domain_participant()
                    .create_topic(
                        self.dds_topic_name(&resolved)?,
                        type_name.dds_msg_type(),
                        &capped,
                        TopicKind::NoKey,
                    )
                    .map(AnyTopic::Dds)
                    .map_err(|e| format!("{e:?}"))
            }
            // Zenoh keeps no per-topic sample cache: nothing to cap.
            #[cfg(feature = "zenoh")]
            (AnyNode::Zenoh(node), ..) => {
                Ok(AnyTopic::Zenoh(node.create_topic(&name, type_name, qos)))
            }
            #[cfg(feature = "zenoh")]
            _ => unreachable!("a node and its backend are of one middleware"),
        };
        made.map_err(|e| anyhow!("cannot create topic {resolved}: {e}"))
    }

    pub fn publisher<M: Serialize>(
        &mut self,
        topic: &str,
        type_name: (&str, &str),
        qos: QosProfile,
    ) -> Result<Publisher<M>> {
        let cannot = |e| anyhow!("cannot publish {topic}: {e}");
        let t = self.topic(topic, type_name, &qos, None)?;
        let p = match (&mut self.node, t) {
            (AnyNode::Dds(node), AnyTopic::Dds(t)) => Publisher::Dds(
                node.create_publisher(&t, Some(qos))
                    .map_err(|e| cannot(format!("{e:?}")))?,
            ),
            #[cfg(feature = "zenoh")]
            (AnyNode::Zenoh(node), AnyTopic::Zenoh(t)) => Publisher::Zenoh(
                node.create_publisher(&t, Some(qos))
                    .map_err(|e| cannot(format!("{e:?}")))?,
                std::marker::PhantomData,
            ),
            #[cfg(feature = "zenoh")]
            _ => unreachable!("a node's topics are of its middleware"),
        };
        tracing::debug!(node = self.name, gid = ?p.gid(), "publishing {topic}");
        Ok(p)
    }

    /// A subscription whose samples DDS caches at most `max_samples` of. RustDDS keeps up to
    /// 64 samples per topic in a participant's cache unless the topic and every reader of it
    /// set resource limits, which ros2-client's `QosProfile` cannot: 64 camera frames of 720 kB
    /// are 46 MB. So the topic is made on the participant with the limit and the reader takes
    /// the topic's QoS. For the one reader of a participant's large samples (the images).
    /// Zenoh keeps no such cache: there it is an ordinary subscription.
    pub fn subscription_capped<M: DeserializeOwned + Send + Sync + 'static>(
        &mut self,
        topic: &str,
        type_name: (&str, &str),
        qos: QosProfile,
        max_samples: i32,
    ) -> Result<Subscription<M>> {
        self.subscribe(topic, type_name, qos, Some(max_samples))
    }

    pub fn subscription<M: DeserializeOwned + 'static>(
        &mut self,
        topic: &str,
        type_name: (&str, &str),
        qos: QosProfile,
    ) -> Result<Subscription<M>> {
        self.subscribe(topic, type_name, qos, None)
    }

    fn subscribe<M: DeserializeOwned + 'static>(
        &mut self,
        topic: &str,
        type_name: (&str, &str),
        qos: QosProfile,
        max_samples: Option<i32>,
    ) -> Result<Subscription<M>> {
        let cannot = |e| anyhow!("cannot subscribe {topic}: {e}");
        let t = self.topic(topic, type_name, &qos, max_samples)?;
        let s = match (&mut self.node, t) {
            // A capped reader takes the topic's QoS, limit included (ros2-client's would drop
            // it).
            (AnyNode::Dds(node), AnyTopic::Dds(t)) => Subscription::Dds(
                node.create_subscription(&t, max_samples.is_none().then_some(qos))
                    .map_err(|e| cannot(format!("{e:?}")))?,
            ),
            #[cfg(feature = "zenoh")]
            (AnyNode::Zenoh(node), AnyTopic::Zenoh(t)) => Subscription::Zenoh(
                node.create_subscription(&t, Some(qos))
                    .map_err(|e| cannot(format!("{e:?}")))?,
            ),
            #[cfg(feature = "zenoh")]
            _ => unreachable!("a node's topics are of its middleware"),
        };
        tracing::debug!(node = self.name, ?max_samples, "subscribed to {topic}");
        Ok(s)
    }

    /// A service server at `service` (absolute) of type `pkg/srv/Type`.
    pub fn server<Req, Resp>(
        &mut self,
        service: &str,
        type_name: (&str, &str),
        qos: QosProfile,
    ) -> Result<Server<Req, Resp>>
    where
        Req: ros2_client::Message + Clone + 'static,
        Resp: ros2_client::Message + 'static,
    {
        let name = topic_name(service)?;
        let type_name = ros2_client::ServiceTypeName::new(type_name.0, type_name.1);
        let cannot = |e| anyhow!("cannot serve {service}: {e}");
        Ok(match &mut self.node {
            AnyNode::Dds(node) => Server::Dds(
                node.create_server(
                    ros2_client::dds::ServiceMapping::Enhanced,
                    &name,
                    &type_name,
                    qos.clone(),
                    qos,
                )
                .map_err(|e| cannot(format!("{e:?}")))?,
            ),
            #[cfg(feature = "zenoh")]
            AnyNode::Zenoh(node) => Server::Zenoh(
                node.create_server(&name, &type_name)
                    .map_err(|e| cannot(format!("{e:?}")))?,
            ),
        })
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
