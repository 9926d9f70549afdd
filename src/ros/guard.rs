//! What every node checks on a message before doing any work on it: who sent it (one followed
//! publisher per input, see `follow.rs`) and when (no stamps from the future). Shared by the
//! nodes that take input from the wire, as one set of flags.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::follow::{Departures, Follower, Rig};
use super::msgs::Time;

pub const FUTURE_STAMP: &str = "stamp in the future";

#[derive(clap::Args, Debug, Clone, Serialize, Deserialize)]
pub struct WireGuard {
    /// A followed publisher silent this long counts as gone, and the next one heard on that
    /// topic is followed; until then every other publisher is refused (0: take every
    /// publisher, as before following existed). One that leaves the DDS graph (stopped
    /// cleanly) is let go at once.
    #[arg(long, default_value_t = 1000.0)]
    #[serde(default = "default_silence_ms")]
    pub publisher_silence_ms: f64,
    /// Refuse messages stamped more than this ahead of this host's clock (another host's
    /// clock may be off by up to this much).
    #[arg(long, default_value_t = 1000.0)]
    #[serde(default = "default_future_ms")]
    pub max_future_stamp_ms: f64,
    /// Refuse the followed publisher's messages beyond this many a second on each input, so a
    /// flood cannot starve the node (0: no limit). Lockstep runs reach ~600 steps/s.
    #[arg(long, default_value_t = 2000.0)]
    #[serde(default = "default_rate_hz")]
    pub max_input_rate_hz: f64,
    /// Inside a launch: its own participants, the only publishers its nodes take.
    #[arg(skip)]
    #[serde(skip)]
    pub rig: Option<Rig>,
}

fn default_silence_ms() -> f64 {
    1000.0
}

fn default_future_ms() -> f64 {
    1000.0
}

fn default_rate_hz() -> f64 {
    2000.0
}

impl Default for WireGuard {
    fn default() -> Self {
        Self {
            publisher_silence_ms: default_silence_ms(),
            max_future_stamp_ms: default_future_ms(),
            max_input_rate_hz: default_rate_hz(),
            rig: None,
        }
    }
}

impl WireGuard {
    /// Checked with the other flags, before any DDS traffic.
    pub fn validate(&self) -> anyhow::Result<()> {
        for (name, v) in [
            ("--publisher-silence-ms", self.publisher_silence_ms),
            ("--max-future-stamp-ms", self.max_future_stamp_ms),
            ("--max-input-rate-hz", self.max_input_rate_hz),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                anyhow::bail!("{name} must be a finite number >= 0, got {v}");
            }
        }
        Ok(())
    }

    /// The follower of one input topic; `departures` are the node's (`RosNode::departures`).
    pub fn follower(&self, topic: &str, departures: &Departures) -> Follower {
        Follower::new(
            topic,
            Duration::from_secs_f64(self.publisher_silence_ms * 1e-3),
            self.rig.clone(),
            departures.clone(),
        )
        .with_rate_limit(self.max_input_rate_hz)
    }

    /// Whether `stamp` lies further ahead of `now` than the tolerance.
    pub fn from_the_future(&self, stamp: Time, now: Time) -> bool {
        now.seconds_until(stamp) > self.max_future_stamp_ms * 1e-3
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_beyond_the_tolerance_are_from_the_future() {
        let g = WireGuard::default();
        let now = Time {
            sec: 100,
            nanosec: 0,
        };
        let at = |sec, nanosec| Time { sec, nanosec };
        assert!(!g.from_the_future(at(100, 999_000_000), now));
        assert!(!g.from_the_future(at(1, 0), now));
        assert!(g.from_the_future(at(101, 1), now));
        assert!(g.from_the_future(at(i32::MAX, 999_999_999), now));
        // A nanosecond field beyond a second is still read as nanoseconds, not wrapped.
        assert!(g.from_the_future(at(100, u32::MAX), now));
    }
}
