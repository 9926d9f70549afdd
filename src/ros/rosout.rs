//! Our warnings and errors on `/rosout` too (`rcl_interfaces/msg/Log`), so `ros2 topic echo
//! /rosout`, rqt_console and Foxglove's log panel show them beside every other node's. A
//! `tracing` layer hands each WARN or ERROR event to the rosout writer of the node it names
//! (its `node` field; the only open node when it names none), under rcl's logger name
//! (`cartpole.estimator`). Every node opened with [`super::context::RosNode`] registers here.

use std::fmt::Write as _;
use std::sync::Mutex;

use ros2_client::builtin_interfaces::Time;
use ros2_client::log::LogLevel;
use ros2_client::rosout::{NodeLoggingHandle, RosoutRaw};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context, Layer};
use tracing_subscriber::registry::LookupSpan;

use super::names::NodeIdentity;

/// The open nodes' rosout writers: the name our code gives the node (the `node` field of its
/// events), its rcl logger name, and the writer.
static NODES: Mutex<Vec<(String, String, NodeLoggingHandle)>> = Mutex::new(Vec::new());

pub fn register(node: &str, identity: &NodeIdentity, handle: NodeLoggingHandle) {
    let mut nodes = NODES.lock().unwrap_or_else(|e| e.into_inner());
    nodes.retain(|(n, ..)| n != node);
    let logger = logger_name(&identity.namespace, &identity.name);
    nodes.push((node.to_string(), logger, handle));
}

pub fn unregister(node: &str) {
    NODES
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .retain(|(n, ..)| n != node);
}

/// rcl's logger name of a node: its namespace and name joined by dots.
pub fn logger_name(namespace: &str, node: &str) -> String {
    let ns = namespace.trim_matches('/').replace('/', ".");
    if ns.is_empty() {
        node.to_string()
    } else {
        format!("{ns}.{node}")
    }
}

/// Forwards WARN and ERROR events to `/rosout`.
pub struct RosoutLayer;

impl<S: Subscriber + for<'a> LookupSpan<'a>> Layer<S> for RosoutLayer {
    fn on_event(&self, event: &Event<'_>, ctx: Context<'_, S>) {
        let meta = event.metadata();
        let level = match *meta.level() {
            Level::ERROR => LogLevel::Error,
            Level::WARN => LogLevel::Warn,
            _ => return,
        };
        // The DDS stack's own messages stay out: publishing one could log another (ros2-client
        // echoes every rosout message as a tracing event inside its `rosout_raw` span).
        let target = meta.target();
        if target == "log" || target.starts_with("rustdds") || target.starts_with("ros2_client") {
            return;
        }
        if ctx
            .event_scope(event)
            .is_some_and(|mut scope| scope.any(|span| span.name() == "rosout_raw"))
        {
            return;
        }
        let mut fields = Fields::default();
        event.record(&mut fields);
        let Ok(nodes) = NODES.try_lock() else {
            return; // a log line from inside a rosout write: never block on ourselves
        };
        let handle = match &fields.node {
            Some(name) => nodes.iter().find(|(n, ..)| n == name),
            None if nodes.len() == 1 => nodes.first(),
            None => None,
        };
        let Some((_, logger, handle)) = handle else {
            return;
        };
        handle.rosout_raw(
            Time::now(),
            level,
            logger,
            &fields.text(),
            meta.file().unwrap_or(""),
            meta.module_path().unwrap_or(""),
            meta.line().unwrap_or(0),
        );
    }
}

/// The message, then the other fields as `key=value`; the `node` field picks the writer.
#[derive(Default)]
struct Fields {
    message: String,
    extra: String,
    node: Option<String>,
}

impl Fields {
    /// What goes into the Log's `msg`.
    fn text(&self) -> String {
        format!("{}{}", self.message, self.extra)
    }
}

impl Visit for Fields {
    fn record_str(&mut self, field: &Field, value: &str) {
        match field.name() {
            "message" => self.message = value.to_string(),
            "node" => self.node = Some(value.to_string()),
            name => {
                let _ = write!(self.extra, " {name}={value}");
            }
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        match field.name() {
            "message" => self.message = format!("{value:?}"),
            "node" => self.node = Some(format!("{value:?}").trim_matches('"').to_string()),
            name => {
                let _ = write!(self.extra, " {name}={value:?}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logger_names_are_rcl_s() {
        assert_eq!(logger_name("/cartpole", "estimator"), "cartpole.estimator");
        assert_eq!(
            logger_name("/rig2/cartpole", "camera_sim"),
            "rig2.cartpole.camera_sim"
        );
        assert_eq!(logger_name("/", "controller"), "controller");
    }
}
