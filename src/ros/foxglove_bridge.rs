//! The live view: a Foxglove WebSocket server (the `foxglove` crate, protocol
//! `foxglove.sdk.v1`) that streams the pipeline's topics as they arrive, each as a `cdr`
//! channel with its `ros2msg` schema (what Foxglove's own ROS 2 bridge sends), so the app
//! decodes images, states with their covariance and actions natively. Beside them,
//! `/cartpole/latency` (JSON): the age of each command against the frame it answers.
//! `docs/foxglove_layout.json` lays out image, state plots and action.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::{Result, anyhow};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, oneshot, watch};

use super::context::{RosNode, topics};
use super::msgs::CartPoleAction;
use super::recorder::default_topics;
use super::tap::{Tapped, Taps};
use super::types::{RosType, parse_topic_list};

/// The JSON channel of command latencies (under the node's namespace).
pub const LATENCY_TOPIC: &str = "latency";

#[derive(clap::Args, Debug, Clone, Serialize, Deserialize)]
pub struct FoxgloveBridgeConfig {
    /// Address the WebSocket server listens on (open `ws://ADDR` in Foxglove).
    #[arg(long, default_value = "127.0.0.1:8765")]
    pub addr: SocketAddr,
    /// Comma-separated topics, each `NAME` or `NAME:pkg/msg/Type` (default: every `/cartpole`
    /// topic of the pipeline).
    #[arg(long)]
    #[serde(default)]
    pub topics: Option<String>,
}

impl Default for FoxgloveBridgeConfig {
    fn default() -> Self {
        Self {
            addr: "127.0.0.1:8765".parse().expect("literal address"),
            topics: None,
        }
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct FoxgloveBridgeReport {
    pub port: u16,
    /// Messages handed to the server per topic (it sends them to subscribed clients).
    pub forwarded: std::collections::BTreeMap<String, u64>,
    pub undecodable: u64,
}

const NODE: &str = "foxglove_bridge";

fn latency_schema() -> Schema {
    let schema = serde_json::json!({
        "type": "object",
        "properties": {
            "episode": {"type": "integer"},
            "step": {"type": "integer"},
            "image_to_action_ms": {"type": "number",
                "description": "receive time of the command minus the capture stamp of the frame it answers"}
        }
    });
    Schema::new(
        "cartpole.Latency",
        "jsonschema",
        serde_json::to_vec(&schema).expect("literal JSON"),
    )
}

pub async fn run(
    cfg: FoxgloveBridgeConfig,
    mut shutdown: watch::Receiver<bool>,
    ready: Option<oneshot::Sender<u16>>,
) -> Result<FoxgloveBridgeReport> {
    let identity = super::ros_args::installed().identity(NODE)?;
    let specs = super::tap::resolved(
        match &cfg.topics {
            Some(list) => parse_topic_list(list)?,
            None => default_topics(),
        },
        &identity,
    )?;
    let (commands, latency_topic) = (
        identity.resolve(topics::ACTION)?,
        identity.resolve(LATENCY_TOPIC)?,
    );
    let ctx = Context::new();
    let mut channels: HashMap<String, Arc<RawChannel>> = HashMap::new();
    for s in &specs {
        let channel = ChannelBuilder::new(&s.topic)
            .context(&ctx)
            .message_encoding("cdr")
            .schema(Schema::new(
                s.ty.schema_name(),
                "ros2msg",
                s.ty.definition().into_bytes(),
            ))
            .build_raw()
            .map_err(|e| anyhow!("cannot open the Foxglove channel {}: {e}", s.topic))?;
        channels.insert(s.topic.clone(), channel);
    }
    let latency = ChannelBuilder::new(&latency_topic)
        .context(&ctx)
        .message_encoding("json")
        .schema(latency_schema())
        .build_raw()
        .map_err(|e| anyhow!("cannot open the latency channel: {e}"))?;
    let server = WebSocketServer::new()
        .name("cartpole")
        .context(&ctx)
        .bind(cfg.addr.ip().to_string(), cfg.addr.port())
        .start()
        .await
        .map_err(|e| anyhow!("cannot serve Foxglove on {}: {e}", cfg.addr))?;
    let port = server.port();
    tracing::info!(
        node = NODE,
        "Foxglove live view on ws://{}:{port}",
        cfg.addr.ip()
    );

    let mut ros = RosNode::open(NODE)?;
    let (tx, mut rx) = mpsc::channel::<Tapped>(64);
    let (stop_taps_tx, stop_taps) = watch::channel(false);
    let taps = Taps::open(&mut ros, &specs, tx, stop_taps)?;
    if let Some(r) = ready {
        let _ = r.send(port);
    }
    let mut report = FoxgloveBridgeReport {
        port,
        ..Default::default()
    };
    loop {
        let m = tokio::select! {
            Some(m) = rx.recv() => m,
            _ = shutdown.changed() => break,
        };
        let meta = PartialMetadata {
            log_time: Some(m.receive_time),
        };
        channels[&m.topic].log_with_meta(&m.cdr, meta);
        *report.forwarded.entry(m.topic.clone()).or_default() += 1;
        if m.ty == RosType::CartPoleAction
            && m.topic == commands
            && let Ok(cmd) = super::cdr::decode::<CartPoleAction>(&m.cdr)
        {
            let ms = (m.receive_time as i64 - cmd.header.stamp.as_nanos()) as f64 * 1e-6;
            let json = serde_json::json!({"episode": cmd.episode, "step": cmd.step, "image_to_action_ms": ms});
            latency.log_with_meta(json.to_string().as_bytes(), meta);
        }
    }
    let _ = stop_taps_tx.send(true);
    report.undecodable = taps.join().await;
    ros.close().await;
    let _ = server.stop();
    Ok(report)
}
