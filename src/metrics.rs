//! The paper's metrics: per-state RMSE of an estimate and MAE of the controlled state against
//! the reference [0, 0, 0, 0], both as % of the state ranges.

use serde::{Deserialize, Serialize};

/// The ranges the paper normalises each state by [m, m/s, rad, rad/s]: the errors below are % of
/// them, and the estimator predicts the state divided by them.
pub const STATE_RANGES: [f64; 4] = [4.8, 4.0, 0.418, 6.0];

/// The paper's figures (Tables 1 and 2): estimator RMSE %, and the MAE % of its full-state and
/// estimated-state agents.
pub const PAPER_RMSE_PCT: [f64; 4] = [0.24, 3.80, 3.89, 3.28];
pub const PAPER_MAE_FULL_PCT: [f64; 4] = [0.53, 3.99, 1.60, 3.90];
pub const PAPER_MAE_ESTIMATED_PCT: [f64; 4] = [5.30, 3.04, 1.19, 2.70];

/// Per-state figures keyed as the JSON report names them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct PerState {
    pub x: f64,
    pub x_dot: f64,
    pub theta: f64,
    pub theta_dot: f64,
}

impl PerState {
    pub fn from_array(a: [f64; 4]) -> Self {
        Self {
            x: a[0],
            x_dot: a[1],
            theta: a[2],
            theta_dot: a[3],
        }
    }

    pub fn to_array(self) -> [f64; 4] {
        [self.x, self.x_dot, self.theta, self.theta_dot]
    }
}

/// Accumulates squared estimation errors.
#[derive(Debug, Clone, Default)]
pub struct RmseAccumulator {
    sq: [f64; 4],
    n: usize,
}

impl RmseAccumulator {
    pub fn add(&mut self, truth: &[f64; 4], estimate: &[f64; 4]) {
        for d in 0..4 {
            let e = estimate[d] - truth[d];
            self.sq[d] += e * e;
        }
        self.n += 1;
    }

    pub fn merge(&mut self, other: &Self) {
        (0..4).for_each(|d| self.sq[d] += other.sq[d]);
        self.n += other.n;
    }

    pub fn count(&self) -> usize {
        self.n
    }

    pub fn rmse(&self) -> [f64; 4] {
        self.sq.map(|s| (s / self.n.max(1) as f64).sqrt())
    }

    /// RMSE as % of each state's range.
    pub fn rmse_pct(&self) -> [f64; 4] {
        let r = self.rmse();
        std::array::from_fn(|d| 100.0 * r[d] / STATE_RANGES[d])
    }
}

/// Accumulates absolute deviations from the reference [0, 0, 0, 0].
#[derive(Debug, Clone, Default)]
pub struct MaeAccumulator {
    abs: [f64; 4],
    n: usize,
}

impl MaeAccumulator {
    pub fn add(&mut self, state: &[f64; 4]) {
        (0..4).for_each(|d| self.abs[d] += state[d].abs());
        self.n += 1;
    }

    pub fn merge(&mut self, other: &Self) {
        (0..4).for_each(|d| self.abs[d] += other.abs[d]);
        self.n += other.n;
    }

    pub fn mae_pct(&self) -> [f64; 4] {
        std::array::from_fn(|d| 100.0 * self.abs[d] / self.n.max(1) as f64 / STATE_RANGES[d])
    }
}

/// Mean and sample standard deviation.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

/// Nearest-rank percentile of sorted samples (0 when empty): the one definition every p50 and
/// p99 in the project uses.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 50.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        assert_eq!(percentile(&v, 1.0), 100.0);
        assert_eq!(percentile(&[], 0.5), 0.0);
    }

    #[test]
    fn rmse_and_mae_are_normalised_by_the_ranges() {
        let mut r = RmseAccumulator::default();
        r.add(&[0.0; 4], &[0.48, 0.4, 0.0418, 0.6]);
        r.add(&[0.0; 4], &[-0.48, -0.4, -0.0418, -0.6]);
        for v in r.rmse_pct() {
            assert!((v - 10.0).abs() < 1e-9);
        }
        let mut m = MaeAccumulator::default();
        m.add(&[4.8, 0.0, 0.0, 0.0]);
        m.add(&[0.0, 0.0, 0.0, -6.0]);
        assert_eq!(m.mae_pct(), [50.0, 0.0, 0.0, 50.0]);
        assert_eq!(mean_std(&[1.0, 3.0]), (2.0, 2f64.sqrt()));
    }
}
