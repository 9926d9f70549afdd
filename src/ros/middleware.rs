//! Which ROS 2 middleware the nodes speak, and the publishers, subscriptions and service servers
//! of either: DDS (RustDDS; the default, what every ROS 2 distribution ships) or Zenoh
//! (rmw_zenoh's wire protocol through ros2-client's `zenoh` backend; cargo feature `zenoh`).
//!
//! Chosen per process as ROS does, by `RMW_IMPLEMENTATION` (`rmw_zenoh_cpp` picks Zenoh), or by
//! `--middleware`. The Zenoh session is configured as rmw_zenoh's: a peer that connects to the
//! router at `tcp/localhost:7447`, `ZENOH_SESSION_CONFIG_URI` naming a JSON5 file in its place,
//! `ZENOH_CONFIG_OVERRIDE` (`key=value;...`) applied on top (e.g.
//! `mode="client";connect/endpoints=["tcp/10.0.0.1:7447"]` for a router on another host).

use std::sync::OnceLock;

use anyhow::{Result, anyhow, bail};
use futures::stream::{BoxStream, Fuse, StreamExt};
use ros2_client::{Gid, MessageInfo, RmwRequestId};
use serde::Serialize;
use serde::de::DeserializeOwned;

use ros2_client::dds;
#[cfg(feature = "zenoh")]
use ros2_client::zenoh;

/// The ROS 2 middleware of this process.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Middleware {
    /// DDS-RTPS (RustDDS): discovery by multicast, what rmw_fastrtps and rmw_cyclonedds speak.
    #[default]
    Dds,
    /// Zenoh (rmw_zenoh's protocol): through a Zenoh router, no multicast needed.
    Zenoh,
}

impl Middleware {
    /// The middleware `RMW_IMPLEMENTATION` names: unset or a DDS one is DDS, `rmw_zenoh_cpp`
    /// is Zenoh; anything else is refused by name rather than quietly ignored.
    pub fn from_rmw_implementation(value: Option<&str>) -> Result<Self> {
        match value.map(str::trim) {
            None | Some("") => Ok(Self::Dds),
            Some(v) if v.starts_with("rmw_zenoh") => Ok(Self::Zenoh),
            Some(
                "rmw_fastrtps_cpp"
                | "rmw_fastrtps_dynamic_cpp"
                | "rmw_cyclonedds_cpp"
                | "rmw_connextdds"
                | "rmw_gurumdds_cpp",
            ) => Ok(Self::Dds),
            Some(v) => bail!(
                "RMW_IMPLEMENTATION={v:?} is not a middleware these nodes speak: use a DDS one \
                 (rmw_fastrtps_cpp, rmw_cyclonedds_cpp, ...) or rmw_zenoh_cpp"
            ),
        }
    }

    /// Fails where this build lacks the middleware.
    pub fn check_built(self) -> Result<Self> {
        if self == Self::Zenoh && !cfg!(feature = "zenoh") {
            bail!(
                "this cartpole was built without the Zenoh middleware: build it with \
                 `cargo build --release --features zenoh`"
            );
        }
        Ok(self)
    }
}

static INSTALLED: OnceLock<Middleware> = OnceLock::new();

/// Sets the process's middleware (from `--middleware`; once, before any node opens).
pub fn install(m: Middleware) -> Result<()> {
    let m = m.check_built()?;
    INSTALLED
        .set(m)
        .map_err(|_| anyhow!("the middleware is already chosen"))
}

/// The process's middleware: `install`'s, else `RMW_IMPLEMENTATION`'s.
pub fn installed() -> Result<Middleware> {
    if let Some(m) = INSTALLED.get() {
        return Ok(*m);
    }
    let env = std::env::var("RMW_IMPLEMENTATION").ok();
    Middleware::from_rmw_implementation(env.as_deref())?.check_built()
}

/// rmw_zenoh's session configuration (the module's comment).
#[cfg(feature = "zenoh")]
pub fn zenoh_config() -> Result<::zenoh::Config> {
    let mut config = match std::env::var("ZENOH_SESSION_CONFIG_URI") {
        Ok(uri) if !uri.trim().is_empty() => ::zenoh::Config::from_file(uri.trim())
            .map_err(|e| anyhow!("cannot load ZENOH_SESSION_CONFIG_URI={uri:?}: {e}"))?,
        _ => {
            let mut c = ::zenoh::Config::default();
            for (key, value) in [
                ("mode", r#""peer""#),
                ("connect/endpoints", r#"["tcp/localhost:7447"]"#),
                ("listen/endpoints", r#"["tcp/localhost:0"]"#),
                ("scouting/multicast/enabled", "false"),
            ] {
                c.insert_json5(key, value)
                    .map_err(|e| anyhow!("zenoh config {key}: {e}"))?;
            }
            c
        }
    };
    if let Ok(overrides) = std::env::var("ZENOH_CONFIG_OVERRIDE") {
        for entry in overrides
            .split(';')
            .map(str::trim)
            .filter(|s| !s.is_empty())
        {
            let (key, value) = entry
                .split_once('=')
                .ok_or_else(|| anyhow!("ZENOH_CONFIG_OVERRIDE entry {entry:?} is not key=value"))?;
            config
                .insert_json5(key.trim(), value.trim())
                .map_err(|e| anyhow!("ZENOH_CONFIG_OVERRIDE {key}: {e}"))?;
        }
    }
    Ok(config)
}

/// A node of either middleware, to count matches against.
// Made once per node or endpoint and never moved on a message's path: the size gap costs nothing.
#[allow(clippy::large_enum_variant)]
pub enum AnyNode {
    Dds(dds::Node),
    #[cfg(feature = "zenoh")]
    Zenoh(zenoh::Node),
}

/// Either middleware's publisher.
pub enum Publisher<M: Serialize> {
    Dds(dds::Publisher<M>),
    #[cfg(feature = "zenoh")]
    Zenoh(zenoh::Publisher<CdrBody>, std::marker::PhantomData<fn(M)>),
}

/// A message's CDR body, encoded by us, for ros2-client's Zenoh publisher to send verbatim.
///
/// ros2-client 0.12.1's Zenoh backend serializes with cdr-encoding 0.10, whose
/// `serialize_bytes` writes a byte array without its length: each `sensor_msgs/Image` it sent
/// was unreadable, to rmw_zenoh and to itself ("unexpected end of input", seen here). So the
/// message is encoded with cdr-encoding 0.11 (as bags are) and handed over as bytes, which 0.10
/// writes as they are, after the encapsulation header. Its reading side is right (a length, then
/// the bytes). tests/ros_hosts.rs has a Python subscriber decode what goes out this way.
#[cfg(feature = "zenoh")]
pub struct CdrBody(Vec<u8>);

#[cfg(feature = "zenoh")]
impl Serialize for CdrBody {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_bytes(&self.0)
    }
}

#[cfg(feature = "zenoh")]
fn cdr_body<M: Serialize>(m: &M) -> std::result::Result<CdrBody, String> {
    cdr_encoding::to_vec::<_, byteorder::LittleEndian>(m)
        .map(CdrBody)
        .map_err(|e| format!("cannot serialize: {e:?}"))
}

/// Both backends' write error, as text: what callers log.
pub type SendResult = std::result::Result<(), String>;

impl<M: Serialize> Publisher<M> {
    pub fn publish(&self, m: M) -> SendResult {
        match self {
            Self::Dds(p) => p.publish(m).map_err(|e| format!("{:?}", e.forget_data())),
            #[cfg(feature = "zenoh")]
            Self::Zenoh(p, _) => p
                .publish(cdr_body(&m)?)
                .map_err(|e| format!("{:?}", e.forget_data())),
        }
    }

    pub async fn async_publish(&self, m: M) -> SendResult {
        match self {
            Self::Dds(p) => {
                (p.async_publish(m).await).map_err(|e| format!("{:?}", e.forget_data()))
            }
            #[cfg(feature = "zenoh")]
            Self::Zenoh(p, _) => {
                (p.async_publish(cdr_body(&m)?).await).map_err(|e| format!("{:?}", e.forget_data()))
            }
        }
    }

    /// The ROS GID other nodes see on what this publisher sends (`MessageInfo`).
    pub fn gid(&self) -> Gid {
        match self {
            Self::Dds(p) => p.gid(),
            #[cfg(feature = "zenoh")]
            Self::Zenoh(p, _) => p.gid(),
        }
    }

    /// How many subscriptions this publisher has matched.
    pub fn get_subscription_count(&self, node: &AnyNode) -> usize {
        match (self, node) {
            (Self::Dds(p), AnyNode::Dds(n)) => p.get_subscription_count(n),
            #[cfg(feature = "zenoh")]
            (Self::Zenoh(p, _), AnyNode::Zenoh(n)) => p.get_subscription_count(n),
            #[cfg(feature = "zenoh")]
            _ => 0,
        }
    }
}

/// Either middleware's subscription.
#[allow(clippy::large_enum_variant)] // as `AnyNode`
pub enum Subscription<M> {
    Dds(dds::Subscription<M>),
    #[cfg(feature = "zenoh")]
    Zenoh(zenoh::Subscription<M>),
}

/// What a subscription yields: a message with its info, or why it could not be read.
pub type Received<M> = std::result::Result<(M, MessageInfo), String>;

impl<M: DeserializeOwned + Send + Sync + 'static> Subscription<M> {
    /// The messages as they arrive, for ever.
    pub fn async_stream(&self) -> Fuse<BoxStream<'_, Received<M>>> {
        let stream: BoxStream<'_, Received<M>> = match self {
            Self::Dds(s) => s
                .async_stream()
                .map(|r| r.map_err(|e| format!("{e:?}")))
                .boxed(),
            #[cfg(feature = "zenoh")]
            Self::Zenoh(s) => s
                .async_stream()
                .map(|r| r.map_err(|e| format!("{e:?}")))
                .boxed(),
        };
        stream.fuse()
    }

    /// How many publishers this subscription has matched.
    pub fn get_publisher_count(&self, node: &AnyNode) -> usize {
        match (self, node) {
            (Self::Dds(s), AnyNode::Dds(n)) => s.get_publisher_count(n),
            #[cfg(feature = "zenoh")]
            (Self::Zenoh(s), AnyNode::Zenoh(n)) => s.get_publisher_count(n),
            #[cfg(feature = "zenoh")]
            _ => 0,
        }
    }
}

/// Either middleware's service server.
#[allow(clippy::large_enum_variant)] // as `AnyNode`
pub enum Server<Req, Resp>
where
    Req: ros2_client::Message + 'static,
    Resp: ros2_client::Message + 'static,
{
    Dds(dds::Server<Req, Resp>),
    #[cfg(feature = "zenoh")]
    Zenoh(zenoh::Server<Req, Resp>),
}

impl<Req, Resp> Server<Req, Resp>
where
    Req: ros2_client::Message + 'static,
    Resp: ros2_client::Message + 'static,
{
    pub async fn async_receive_request(&self) -> std::result::Result<(RmwRequestId, Req), String> {
        match self {
            Self::Dds(s) => s
                .async_receive_request()
                .await
                .map_err(|e| format!("{e:?}")),
            #[cfg(feature = "zenoh")]
            Self::Zenoh(s) => s
                .async_receive_request()
                .await
                .map_err(|e| format!("{e:?}")),
        }
    }

    pub async fn async_send_response(&self, id: RmwRequestId, resp: Resp) -> SendResult {
        match self {
            Self::Dds(s) => s
                .async_send_response(id, resp)
                .await
                .map_err(|e| format!("{e:?}")),
            #[cfg(feature = "zenoh")]
            Self::Zenoh(s) => s.send_response(id, resp).map_err(|e| format!("{e:?}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rmw_implementation_picks_the_middleware_as_ros_does() {
        let pick = |v: Option<&str>| Middleware::from_rmw_implementation(v).unwrap();
        assert_eq!(pick(None), Middleware::Dds);
        assert_eq!(pick(Some("")), Middleware::Dds);
        assert_eq!(pick(Some("rmw_fastrtps_cpp")), Middleware::Dds);
        assert_eq!(pick(Some("rmw_cyclonedds_cpp")), Middleware::Dds);
        assert_eq!(pick(Some("rmw_zenoh_cpp")), Middleware::Zenoh);
        let e = Middleware::from_rmw_implementation(Some("rmw_iceoryx")).unwrap_err();
        assert!(e.to_string().contains("rmw_iceoryx"), "{e}");
    }
}
