//! QoS per topic, chosen deliberately (the README's topic table gives the same reasons).
//!
//! - Images: reliable, keep last 2. A reliable writer matches both reliable and best-effort
//!   readers (rclpy's `qos_profile_sensor_data`, `ros2 topic echo`), and on loopback it repairs
//!   a lost fragment of a 720 kB frame instead of losing the frame; keep-last 2 means a slow
//!   reader drops old frames rather than stalling the camera. The estimator reads best effort
//!   by default (so any camera driver matches) or reliable (`--image-reliability reliable`, what
//!   `cartpole launch` uses, so no frame is lost on loopback).
//! - States and actions: reliable, keep last 10, volatile: small, and every one matters (a lost
//!   applied action breaks the estimator's ring, a lost command is a held action).
//! - Everything volatile: ros2-client's writers are volatile, and a late joiner must not act on
//!   a stale state anyway.

use ros2_client::QosProfile;
use ros2_client::qos::{Durability, History, Reliability, WhenFull};

/// How a subscription asks for delivery.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum ReliabilityKind {
    /// Lost samples stay lost; matches every publisher.
    BestEffort,
    /// Lost samples are repaired; matches only reliable publishers.
    Reliable,
}

fn reliable() -> Reliability {
    Reliability::Reliable {
        when_full: WhenFull::Wait(std::time::Duration::from_millis(20)),
    }
}

pub fn image_publisher() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(reliable())
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 2 })
}

pub fn image_subscription(kind: ReliabilityKind) -> QosProfile {
    let q = QosProfile::subscription_default().history(History::KeepLast { depth: 4 });
    match kind {
        ReliabilityKind::BestEffort => q.reliability_best_effort(),
        ReliabilityKind::Reliable => q.reliability(reliable()),
    }
}

/// States and actions, both directions.
pub fn state_and_action() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(reliable())
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}
