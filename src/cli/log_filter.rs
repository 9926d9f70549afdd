//! Two messages of the DDS stack that are not errors, kept out of the logs.
//!
//! ros2-client 0.12 keeps a reader's (writer's) matches in a map whose entry it makes at the
//! first match, and `get_publisher_count` (`get_subscription_count`) logs "… not known to node"
//! at error level for an entity not matched yet before answering 0. Our nodes read those counts
//! every 50 ms while they wait for their peers (`ros::context::until_matched`), so a camera
//! started before its estimator printed about 20 errors a second for the expected state "no peer
//! yet". The answer, 0, is right; only the message goes.
//!
//! Every ros2-client node's spinner reads `/clock` for its own sim time under the type name
//! `builtin_interfaces/Time` (`node.rs`); `/clock`'s type is `rosgraph_msgs/Clock` (the same
//! CDR: one Time), which ours publishes in lockstep and rclpy reads. RustDDS logs each such
//! pair of participants as an "Inconsistent topic update" error; the two never match, and
//! ros2-client's reader is not what our nodes use (`ros::clock`). Only that pair is dropped.
//! Every other ros2-client and RustDDS error stays.

use tracing::field::{Field, Visit};
use tracing::{Event, Subscriber};
use tracing_subscriber::layer::{Context, Layer};

/// Vetoes the two messages above, for every layer.
pub struct KnownDdsNoise;

impl<S: Subscriber> Layer<S> for KnownDdsNoise {
    fn event_enabled(&self, event: &Event<'_>, _ctx: Context<'_, S>) -> bool {
        // Events bridged from the `log` crate (ros2-client's) carry the target "log" in their
        // metadata and the real one in the `log.target` field. Any other event, ours included,
        // passes without its fields being read.
        let meta_target = event.metadata().target();
        if meta_target != "log" && !meta_target.starts_with("ros2_client") {
            return true;
        }
        let mut fields = MessageAndTarget::default();
        event.record(&mut fields);
        let target = fields
            .log_target
            .as_deref()
            .unwrap_or(event.metadata().target());
        !is_unmatched_count_noise(target, &fields.message)
            && !is_clock_type_noise(target, &fields.message)
    }
}

fn is_clock_type_noise(target: &str, message: &str) -> bool {
    target.starts_with("rustdds::discovery")
        && message.starts_with("Inconsistent topic update")
        && message.contains("rosgraph_msgs::msg::dds_::Clock_")
        && message.contains("builtin_interfaces::msg::dds_::Time_")
}

fn is_unmatched_count_noise(target: &str, message: &str) -> bool {
    target.starts_with("ros2_client")
        && (message.starts_with("get_publisher_count:")
            || message.starts_with("get_subscription_count:"))
        && message.contains("not known to node")
}

#[derive(Default)]
struct MessageAndTarget {
    message: String,
    log_target: Option<String>,
}

impl Visit for MessageAndTarget {
    fn record_str(&mut self, field: &Field, value: &str) {
        match field.name() {
            "message" => self.message = value.to_string(),
            "log.target" => self.log_target = Some(value.to_string()),
            _ => {}
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        match field.name() {
            "message" => self.message = format!("{value:?}"),
            "log.target" => self.log_target = Some(format!("{value:?}")),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};
    use tracing_subscriber::layer::SubscriberExt;

    /// Collects what the fmt layer writes.
    #[derive(Clone, Default)]
    struct Captured(Arc<Mutex<Vec<u8>>>);

    impl std::io::Write for Captured {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn only_the_unmatched_count_message_is_dropped() {
        let out = Captured::default();
        let writer = out.clone();
        let subscriber = tracing_subscriber::registry()
            .with(
                tracing_subscriber::fmt::layer()
                    .with_ansi(false)
                    .with_writer(move || writer.clone()),
            )
            .with(KnownDdsNoise);
        tracing::subscriber::with_default(subscriber, || {
            tracing::error!(target: "ros2_client::node", "get_publisher_count: Subscriber GUID {{01}} not known to node.");
            tracing::error!(target: "ros2_client::node", "get_subscription_count: Publisher GUID {{02}} not known to node.");
            tracing::error!(target: "ros2_client::node", "wait_for_reader requires a running Spinner");
            tracing::error!(target: "cartpole::ros", "get_publisher_count: Subscriber GUID {{03}} not known to node.");
        });
        let text = String::from_utf8(out.0.lock().unwrap().clone()).unwrap();
        assert!(!text.contains("{01}") && !text.contains("{02}"), "{text}");
        assert!(text.contains("requires a running Spinner"), "{text}");
        assert!(text.contains("{03}"), "our own errors stay: {text}");
    }

    #[test]
    fn only_clock_s_two_type_names_are_dropped() {
        let clock = "Inconsistent topic update from GUID {01}: type was: \"rosgraph_msgs::msg::dds_::Clock_\" new type: \"builtin_interfaces::msg::dds_::Time_\"";
        assert!(is_clock_type_noise(
            "rustdds::discovery::discovery_db",
            clock
        ));
        assert!(!is_clock_type_noise("cartpole::ros", clock));
        let other = "Inconsistent topic update from GUID {01}: type was: \"cartpole_msgs::msg::dds_::CartPoleState_\" new type: \"builtin_interfaces::msg::dds_::Time_\"";
        assert!(!is_clock_type_noise(
            "rustdds::discovery::discovery_db",
            other
        ));
    }

    #[test]
    fn the_match_is_narrow() {
        let noise = "get_publisher_count: Subscriber GUID {x} not known to node.";
        assert!(is_unmatched_count_noise("ros2_client::node", noise));
        assert!(!is_unmatched_count_noise("rustdds::x", noise));
        assert!(!is_unmatched_count_noise(
            "ros2_client::node",
            "get_publisher_count: lock poisoned"
        ));
    }
}
