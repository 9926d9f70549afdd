//! `/diagnostics` (`diagnostic_msgs/DiagnosticArray`) once a second, one status per node, in
//! diagnostic_updater's manner, so rqt_robot_monitor and Foxglove's diagnostics panel show the
//! loop's health. Each node counts what passed in the last period; [`Health`] turns the counts
//! into a level with the documented thresholds (docs/ros.md):
//! - ERROR: nothing received on the node's main input for 1 s (or ever);
//! - WARN: the input rate under 90 % of the expected one, or, for the camera, more than 10 % of
//!   the period's steps without a command in time;
//! - OK otherwise.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::msgs::{Header, Time};

pub const TOPIC: &str = "/diagnostics";
pub const TYPE_NAME: (&str, &str) = ("diagnostic_msgs", "DiagnosticArray");
pub const PERIOD: Duration = Duration::from_secs(1);

pub const OK: u8 = 0;
pub const WARN: u8 = 1;
pub const ERROR: u8 = 2;

/// Silence on the main input after which a node is in ERROR.
pub const SILENCE_ERROR: Duration = Duration::from_secs(1);
/// Fraction of the expected rate under which a node warns.
pub const RATE_WARN_FRACTION: f64 = 0.9;

/// The rate a node's main input should arrive at (the camera's frames; for the controller, the
/// estimates), one flag for every node that checks it.
#[derive(clap::Args, Debug, Clone, Copy, Serialize, Deserialize)]
pub struct InputRate {
    /// The main input's expected rate, for /diagnostics: under 90 % of it is a WARN (0: no
    /// expectation, e.g. a lockstep or replayed stream).
    #[arg(long, default_value_t = 30.0)]
    #[serde(default = "default_expected_rate")]
    pub expected_rate_hz: f64,
}

fn default_expected_rate() -> f64 {
    30.0
}

impl Default for InputRate {
    fn default() -> Self {
        Self {
            expected_rate_hz: default_expected_rate(),
        }
    }
}

impl InputRate {
    /// What a loop ticking at `rate` gives (nothing to expect in lockstep).
    pub fn of_loop(lockstep: bool, rate: f64) -> Self {
        Self {
            expected_rate_hz: if lockstep { 0.0 } else { rate },
        }
    }
}

/// `diagnostic_msgs/KeyValue`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

/// `diagnostic_msgs/DiagnosticStatus`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

/// `diagnostic_msgs/DiagnosticArray`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

impl DiagnosticArray {
    pub fn one(status: DiagnosticStatus) -> Self {
        Self {
            header: Header::new(Time::now()),
            status: vec![status],
        }
    }
}

/// Counts of one stream over the current period, and when it last had a message.
#[derive(Debug)]
pub struct RateWindow {
    count: u64,
    since: Instant,
    last: Option<Instant>,
}

impl Default for RateWindow {
    fn default() -> Self {
        Self {
            count: 0,
            since: Instant::now(),
            last: None,
        }
    }
}

impl RateWindow {
    pub fn add(&mut self, at: Instant) {
        self.count += 1;
        self.last = Some(at);
    }

    /// The rate over the period that ends now, and a new period.
    pub fn take_hz(&mut self, now: Instant) -> f64 {
        let secs = now.saturating_duration_since(self.since).as_secs_f64();
        let hz = if secs > 0.0 {
            self.count as f64 / secs
        } else {
            0.0
        };
        self.count = 0;
        self.since = now;
        hz
    }

    /// How long since the last message (None: never one).
    pub fn silent_for(&self, now: Instant) -> Option<Duration> {
        self.last.map(|t| now.saturating_duration_since(t))
    }
}

/// A status being put together: level and message from the checks, values for the table.
pub struct Health {
    name: String,
    level: u8,
    message: String,
    values: Vec<KeyValue>,
}

impl Health {
    /// `node` is the node's fully qualified name (`/cartpole/estimator`).
    pub fn new(node: &str) -> Self {
        Self {
            name: node.to_string(),
            level: OK,
            message: "OK".into(),
            values: Vec::new(),
        }
    }

    pub fn value(mut self, key: &str, value: impl std::fmt::Display) -> Self {
        self.values.push(KeyValue {
            key: key.into(),
            value: value.to_string(),
        });
        self
    }

    /// Raises the level (never lowers it) and says why.
    pub fn raise(&mut self, level: u8, message: String) {
        if level > self.level {
            self.level = level;
            self.message = message;
        }
    }

    /// The main input's checks: ERROR after [`SILENCE_ERROR`] without a message, WARN under
    /// [`RATE_WARN_FRACTION`] of `expected_hz` (0: no expectation, as in lockstep).
    pub fn input(
        mut self,
        what: &str,
        hz: f64,
        silent: Option<Duration>,
        expected_hz: f64,
    ) -> Self {
        match silent {
            None => self.raise(ERROR, format!("no {what} yet")),
            Some(s) if s >= SILENCE_ERROR => {
                self.raise(ERROR, format!("no {what} for {:.1} s", s.as_secs_f64()))
            }
            _ if expected_hz > 0.0 && hz < RATE_WARN_FRACTION * expected_hz => self.raise(
                WARN,
                format!("{what} at {hz:.1} Hz, expected {expected_hz:.1}"),
            ),
            _ => {}
        }
        let health = self.value(&format!("{what} (Hz)"), format!("{hz:.1}"));
        if expected_hz > 0.0 {
            health.value("expected rate (Hz)", format!("{expected_hz:.1}"))
        } else {
            health
        }
    }

    pub fn rejections(mut self, counts: &std::collections::BTreeMap<String, u64>) -> Self {
        for (reason, n) in counts {
            self = self.value(&format!("rejected: {reason}"), n);
        }
        self
    }

    pub fn latency(self, l: &super::stats::LatencySummary) -> Self {
        self.value("latency p50 (ms)", format!("{:.2}", l.p50_ms))
            .value("latency p99 (ms)", format!("{:.2}", l.p99_ms))
    }

    pub fn status(self) -> DiagnosticStatus {
        DiagnosticStatus {
            level: self.level,
            name: self.name,
            message: self.message,
            hardware_id: "cartpole".into(),
            values: self.values,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_follow_the_documented_thresholds() {
        let s = |hz, silent: Option<u64>, expected| {
            Health::new("/cartpole/estimator")
                .input("frames", hz, silent.map(Duration::from_millis), expected)
                .status()
        };
        assert_eq!(s(30.0, Some(20), 30.0).level, OK);
        assert_eq!(s(27.5, Some(20), 30.0).level, OK);
        let slow = s(26.0, Some(20), 30.0);
        assert_eq!(slow.level, WARN);
        assert!(slow.message.contains("26.0 Hz"), "{}", slow.message);
        assert_eq!(s(0.0, Some(1000), 30.0).level, ERROR);
        assert_eq!(s(0.0, None, 30.0).level, ERROR);
        assert_eq!(
            s(5.0, Some(10), 0.0).level,
            OK,
            "no expectation in lockstep"
        );
        assert_eq!(s(30.0, Some(20), 30.0).name, "/cartpole/estimator");
    }

    #[test]
    fn a_rate_window_measures_its_period_and_starts_a_new_one() {
        let t0 = Instant::now();
        let mut w = RateWindow {
            count: 0,
            since: t0,
            last: None,
        };
        for i in 0..30 {
            w.add(t0 + Duration::from_millis(i * 33));
        }
        let hz = w.take_hz(t0 + Duration::from_secs(1));
        assert!((hz - 30.0).abs() < 1e-9);
        assert_eq!(w.take_hz(t0 + Duration::from_secs(2)), 0.0);
        assert_eq!(
            w.silent_for(t0 + Duration::from_secs(2)),
            Some(Duration::from_millis(2000 - 29 * 33))
        );
    }
}
