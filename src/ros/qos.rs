//! QoS per topic, chosen deliberately (the README's topic table gives the same reasons).
//!
//! - Images: reliable, keep last 8 (`IMAGE_WRITER_DEPTH`). A reliable writer matches both
//!   reliable and best-effort readers (rclpy's `qos_profile_sensor_data`, `ros2 topic echo`).
//!   The estimator reads best effort by default, `cartpole launch` included (any camera driver
//!   matches, and the sim then keeps only its last 8 frames: below), or reliable
//!   (`--image-reliability reliable`, which repairs a lost fragment of a large frame).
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

/// How many frames the image writer keeps while only best-effort readers are matched.
///
/// RustDDS 0.15.1 trims such a writer to its depth on every write, frames not yet sent
/// included, and skips a trimmed frame when its event loop comes to it: a burst of writes
/// beyond the depth loses frames. Lockstep's warm-up is such a burst (4 frames, no command
/// awaited), and a replayed bag can be one. With a depth of 2, a lockstep `cartpole launch`
/// reading best effort (4 episodes at 600x400) went 1, 0 and 4 steps without a command in three
/// runs, the three processes 2 or 4 in six of seven 14 s runs, each a 1 s stall at an
/// episode's start; with 8, none in 8 launches and 3 runs of the three processes
/// (docs/benchmarks.md, "Images best effort"). 8 frames at 600x400 are 5.8 MB.
///
/// With a reliable reader matched, the depth bounds nothing: RustDDS keeps every
/// acknowledged frame until its writer's cache cleaning, every 6 s (130 MB of 600x400 frames at
/// 30 Hz, 1.5 GB in lockstep).
pub const IMAGE_WRITER_DEPTH: usize = 8;

pub fn image_publisher() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(reliable())
        .durability(Durability::Volatile)
        .history(History::KeepLast {
            depth: IMAGE_WRITER_DEPTH,
        })
}

/// How many images the estimator's participant caches (RustDDS's default is 64: 46 MB of
/// 600x400 frames). The reader keeps the newest 4 it has not taken; a few more cover a frame
/// still being handed over while new ones arrive.
pub const IMAGE_CACHE_SAMPLES: i32 = 8;

/// How many samples RustDDS caches per topic and participant when the QoS sets no resource
/// limit.
pub const DEFAULT_CACHE_SAMPLES: i32 = 64;

pub fn image_subscription(kind: ReliabilityKind) -> QosProfile {
    let q = QosProfile::subscription_default().history(History::KeepLast { depth: 4 });
    match kind {
        ReliabilityKind::BestEffort => q.reliability_best_effort(),
        ReliabilityKind::Reliable => q.reliability(reliable()),
    }
}

/// The camera's per-frame topics (camera info, true state, applied action) where every sample
/// must arrive: the camera's writers and a recorder's readers. Reliable with a deep history: a
/// reliable keep-last writer may overwrite a sample a slow reader has not acknowledged yet, and
/// a keep-last reader drops its oldest untaken sample; at lockstep rates (hundreds of steps/s)
/// a recorder compressing a chunk can fall 10 samples behind. The samples are small, so 100
/// costs nothing.
pub fn per_frame_deep_history() -> QosProfile {
    state_and_action().history(History::KeepLast { depth: 100 })
}

/// A node's subscription to its small per-step input (commands, applied actions, states).
/// Reliable with a deep history: a keep-last reader drops its oldest untaken sample when a
/// burst fills it, whoever sent the burst, so with the writers' depth of 10 a peer flooding
/// the topic can push the followed publisher's sample out before the node takes it (with depth
/// 10, one of three lockstep runs under the rclpy rogue's 17-commands-per-step flood missed a
/// command; with 1000, none in the 15 runs checked since). The node takes and refuses a flood within
/// microseconds per sample. For the camera sim's commands, the controller's states and the
/// launch's monitor.
///
/// Not for the estimator's applied actions: its participant also reads the images, and there
/// the reader's depth showed in memory under an image flood (RSS after 40 s of a second
/// camera at 300 Hz, `ros_bad_input`'s flood test: depth 10 ~57 MB, 100 ~64 MB, 1000
/// ~72 MB, still creeping). That reader keeps the writers' depth of 10, and a thread of its
/// own takes each sample as it arrives into a queue per publisher (`inbox`), so a flood cannot
/// push its camera's applied action out either.
pub fn small_input() -> QosProfile {
    state_and_action().history(History::KeepLast { depth: 1000 })
}

/// States and actions, both directions.
pub fn state_and_action() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(reliable())
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// `/clock` as rclcpp's ClockQoS reads it: best effort, keep last 1 (any clock publisher
/// matches, and only the newest time matters).
pub fn clock_subscription() -> QosProfile {
    state_and_action()
        .reliability_best_effort()
        .history(History::KeepLast { depth: 1 })
}

/// Our `/clock` writer: reliable (it serves best-effort readers too), keep last 1.
pub fn clock_publisher() -> QosProfile {
    state_and_action().history(History::KeepLast { depth: 1 })
}

/// Service requests and replies, as rclcpp's services default: reliable, volatile, keep last 10.
pub fn services() -> QosProfile {
    state_and_action()
}

/// `/parameter_events`, as rcl's profile: reliable, volatile, keep last 1000.
pub fn parameter_events() -> QosProfile {
    state_and_action().history(History::KeepLast { depth: 1000 })
}
