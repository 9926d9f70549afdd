//! What the nodes count and time: latency percentiles, and a rate limit for the log line each
//! rejected message gets (a flood of bad frames must not flood the log).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use crate::metrics::percentile;

/// Latency samples in milliseconds.
#[derive(Debug, Default, Clone)]
pub struct Latencies {
    ms: Vec<f64>,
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
        self.ms.push(d.as_secs_f64() * 1e3);
    }

    pub fn len(&self) -> usize {
        self.ms.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ms.is_empty()
    }

    pub fn summary(&self) -> LatencySummary {
        let mut v = self.ms.clone();
        v.sort_by(f64::total_cmp);
        LatencySummary {
            samples: v.len(),
            p50_ms: percentile(&v, 0.50),
            p99_ms: percentile(&v, 0.99),
            max_ms: v.last().copied().unwrap_or(0.0),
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
        let now = Instant::now();
        let (total, last, since) = self.by_reason.entry(reason).or_insert((0, None, 0));
        *total += 1;
        *since += 1;
        if last.is_none_or(|t| now.duration_since(t) >= self.every) {
            tracing::warn!(
                node,
                reason,
                count = *total,
                suppressed = *since - 1,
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
