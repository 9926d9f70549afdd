//! What the nodes count and time: latency percentiles, and a rate limit for the log line each
//! rejected message gets (a flood of bad frames must not flood the log).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;

/// Latency samples, in a histogram of fixed size (3 significant digits from 1 µs to 1 hour,
/// tens of kB), so a node that runs for weeks keeps its percentiles in bounded memory.
#[derive(Debug, Clone)]
pub struct Latencies {
    us: Histogram<u64>,
}

impl Default for Latencies {
    fn default() -> Self {
        Self {
            us: Histogram::new_with_bounds(1, 3_600_000_000, 3).expect("valid bounds"),
        }
    }
}

#[derive(Debug, Default, Clone, Copy, serde::Serialize)]
pub struct LatencySummary {
    pub samples: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

impl Latencies {
    pub fn add(&mut self, d: Duration) {
        self.us
            .saturating_record(d.as_micros().clamp(1, u64::MAX as u128) as u64);
    }

    pub fn len(&self) -> usize {
        self.us.len() as usize
    }

    pub fn is_empty(&self) -> bool {
        self.us.is_empty()
    }

    /// The summary so far, and a fresh start (the same histogram, zeroed: no allocation).
    pub fn take_summary(&mut self) -> LatencySummary {
        let summary = self.summary();
        self.us.reset();
        summary
    }

    pub fn summary(&self) -> LatencySummary {
        if self.us.is_empty() {
            return LatencySummary::default();
        }
        let ms = |us: u64| us as f64 * 1e-3;
        LatencySummary {
            samples: self.len(),
            p50_ms: ms(self.us.value_at_quantile(0.50)),
            p99_ms: ms(self.us.value_at_quantile(0.99)),
            max_ms: ms(self.us.max()),
        }
    }
}

/// Rejections by reason, with one warning per reason per `every` (the count goes with it).
pub struct Rejections {
    every: Duration,
    by_reason: HashMap<&'static str, (u64, Option<Instant>, u64)>,
}

impl Default for Rejections {
    fn default() -> Self {
        Self::new(Duration::from_secs(5))
    }
}

impl Rejections {
    pub fn new(every: Duration) -> Self {
        Self {
            every,
            by_reason: HashMap::new(),
        }
    }

    /// Counts one rejection and logs it unless this reason was logged less than `every` ago.
    pub fn reject(&mut self, node: &str, reason: &'static str, detail: &dyn std::fmt::Display) {
        self.reject_n(node, reason, 1, detail);
    }

    /// Counts `n` rejections for one reason at once, logged as [`Rejections::reject`] does.
    pub fn reject_n(
        &mut self,
        node: &str,
        reason: &'static str,
        n: u64,
        detail: &dyn std::fmt::Display,
    ) {
        if n == 0 {
            return;
        }
        let now = Instant::now();
        let (total, last, since) = self.by_reason.entry(reason).or_insert((0, None, 0));
        *total += n;
        *since += n;
        if last.is_none_or(|t| now.duration_since(t) >= self.every) {
            tracing::warn!(
                node,
                reason,
                count = *total,
                suppressed = *since - n,
                "rejected: {detail}"
            );
            *last = Some(now);
            *since = 0;
        }
    }

    /// Totals by reason, sorted by name.
    pub fn counts(&self) -> std::collections::BTreeMap<String, u64> {
        self.by_reason
            .iter()
            .map(|(k, (n, _, _))| (k.to_string(), *n))
            .collect()
    }

    pub fn total(&self) -> u64 {
        self.by_reason.values().map(|(n, _, _)| n).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_percentiles_hold_three_digits_in_fixed_memory() {
        let mut l = Latencies::default();
        for i in 1..=1000u64 {
            l.add(Duration::from_micros(i * 10)); // 0.01 .. 10 ms
        }
        let s = l.summary();
        assert_eq!(s.samples, 1000);
        assert!((s.p50_ms - 5.0).abs() < 0.01, "{s:?}");
        assert!((s.p99_ms - 9.9).abs() < 0.01, "{s:?}");
        assert!((s.max_ms - 10.0).abs() < 0.01, "{s:?}");
        let slots = l.us.distinct_values();
        for _ in 0..100_000 {
            l.add(Duration::from_millis(3));
        }
        assert_eq!(l.us.distinct_values(), slots); // no growth per sample
        assert_eq!(l.take_summary().samples, 101_000);
        assert_eq!(l.summary().samples, 0);
        assert_eq!(Latencies::default().summary().samples, 0);
    }

    #[test]
    fn rejections_count_every_one() {
        let mut r = Rejections::new(Duration::from_secs(60));
        for _ in 0..5 {
            r.reject("test", "nan", &"x is NaN");
        }
        r.reject("test", "encoding", &"yuv422");
        assert_eq!(r.counts()["nan"], 5);
        assert_eq!(r.total(), 6);
    }
}
