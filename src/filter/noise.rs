//! The filter's noise model: measurement noise fitted per state from the estimator's residuals on
//! held-out episodes, process noise scaled until the filter is consistent (mean NEES near 4),
//! stored as `filter.json` beside the estimator.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::ekf::Ekf;
use crate::eval::metrics::RmseAccumulator;
use crate::eval::rollout::Trajectory;
use crate::sim::Action;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FilterNoise {
    /// Standard deviation of the estimator's error per state [m, m/s, rad, rad/s].
    pub measurement_std: [f64; 4],
    /// Standard deviation of the per-step process noise per state.
    pub process_std: [f64; 4],
    /// How it was fitted and what it measured.
    #[serde(default)]
    pub fit: serde_json::Value,
}

impl Default for FilterNoise {
    fn default() -> Self {
        Self {
            measurement_std: [0.01; 4],
            process_std: [1e-4; 4],
            fit: serde_json::Value::Null,
        }
    }
}

/// `filter.json` in the shipped estimator's directory.
pub fn shipped_path() -> PathBuf {
    crate::estimator::bundle::shipped_dir().join("filter.json")
}

pub fn load(path: &Path) -> Result<FilterNoise> {
    let text = std::fs::read_to_string(path).with_context(|| {
        format!(
            "cannot read the filter's noise model {} (make one with `cartpole fit-filter`)",
            path.display()
        )
    })?;
    let n: FilterNoise = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a filter noise model", path.display()))?;
    let ok = |v: &[f64; 4]| v.iter().all(|s| s.is_finite() && *s > 0.0);
    if !ok(&n.measurement_std) || !ok(&n.process_std) {
        anyhow::bail!(
            "{}: noise standard deviations must be finite and positive",
            path.display()
        );
    }
    Ok(n)
}

pub fn save(n: &FilterNoise, path: &Path) -> Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(n)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The filter replayed over a recorded trajectory (the estimator's outputs do not depend on the
/// filter, so this is exact for open-loop episodes): filtered states and NEES per step.
pub fn replay(t: &Trajectory, noise: &FilterNoise) -> (Vec<Option<[f64; 4]>>, Vec<f64>) {
    let mut ekf = Ekf::new(noise);
    let mut out = Vec::with_capacity(t.states.len());
    let mut nees = Vec::new();
    for k in 0..t.states.len() {
        if k > 0 {
            ekf.predict(Action::from_index(t.actions[k - 1]).expect("recorded action"));
        }
        if let Some(z) = t.estimates[k] {
            ekf.update(z);
        }
        if let Some(e) = ekf.nees(t.states[k]) {
            nees.push(e);
        }
        out.push(ekf.state());
    }
    (out, nees)
}

/// Per-state RMS of the estimator's error where it observed: the measurement noise.
pub fn measurement_std(ts: &[Trajectory]) -> [f64; 4] {
    let mut all = RmseAccumulator::default();
    ts.iter().for_each(|t| all.merge(&t.estimate_error()));
    all.rmse()
}

/// The filter with `noise` replayed over `ts`: the error of the filtered states and the mean
/// NEES.
pub fn replay_figures(ts: &[Trajectory], noise: &FilterNoise) -> (RmseAccumulator, f64) {
    let mut acc = RmseAccumulator::default();
    let mut nees = Vec::new();
    for t in ts {
        let (xs, e) = replay(t, noise);
        for (s, x) in t.states.iter().zip(&xs) {
            if let Some(x) = x {
                acc.add(s, x);
            }
        }
        nees.extend(e);
    }
    (acc, nees.iter().sum::<f64>() / nees.len().max(1) as f64)
}

/// Process noise as a fraction `scale` of the measurement noise per state; picks the scale
/// whose mean NEES is closest to 4 (in log terms) on `ts`.
#[allow(clippy::type_complexity)]
pub fn fit_process_noise(
    ts: &[Trajectory],
    measurement: [f64; 4],
) -> (FilterNoise, Vec<(f64, f64, [f64; 4])>) {
    let mut tried = Vec::new();
    let mut best: Option<(f64, FilterNoise)> = None;
    // 1e-4 .. 1 in eighths of a decade.
    for exp in -32..=0 {
        let scale = 10f64.powf(exp as f64 / 8.0);
        let noise = FilterNoise {
            measurement_std: measurement,
            process_std: measurement.map(|m| m * scale),
            fit: serde_json::Value::Null,
        };
        let (acc, nees) = replay_figures(ts, &noise);
        tried.push((scale, nees, acc.rmse_pct()));
        let miss = (nees / 4.0).ln().abs();
        if best.as_ref().is_none_or(|(m, _)| miss < *m) {
            best = Some((miss, noise));
        }
    }
    (best.expect("tried some").1, tried)
}
