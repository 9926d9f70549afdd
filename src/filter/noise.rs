//! The filter's noise model, stored as `filter.json` beside the estimator. Fitted in two steps on
//! held-out episodes: the ratio of process to measurement noise that gives the smallest error of
//! the filtered state in closed loop, then one factor on both so the filter is consistent (mean
//! NEES 4). Scaling Q and R together leaves the Kalman gain, and so the estimates, unchanged and
//! scales the covariance: the estimates are the most accurate ones tried and the published
//! covariance still says how far off they are.
//!
//! R is a full covariance: the per-state standard deviations and their correlation matrix. The
//! estimator's errors on the four states are strongly correlated (one CNN reads them all from
//! the same pixels: theta with theta_dot 0.8-0.9, x_dot with theta_dot -0.5 to -0.6); `fit-filter
//! --correlated` fits that correlation, `--correlation-weight W` a fraction W of it (the
//! off-diagonals scaled by W), and the default leaves it out (the identity). The shipped model
//! takes W = 0.8: the closed-loop tracking of the agent that acts on the filter, not the
//! filter's own error, picked it (the agent's model card).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use nalgebra::Matrix4;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FilterNoise {
    /// Standard deviation of the estimator's error per state [m, m/s, rad, rad/s].
    pub measurement_std: [f64; 4],
    /// Correlation matrix of the estimator's error across the states (symmetric, unit
    /// diagonal, positive definite); the identity where a model file has none.
    #[serde(default = "identity")]
    pub measurement_correlation: [[f64; 4]; 4],
    /// Standard deviation of the per-step process noise per state.
    pub process_std: [f64; 4],
    /// How it was fitted and what it measured.
    #[serde(default)]
    pub fit: serde_json::Value,
}

pub(super) fn identity() -> [[f64; 4]; 4] {
    std::array::from_fn(|i| std::array::from_fn(|j| if i == j { 1.0 } else { 0.0 }))
}

impl FilterNoise {
    /// R = D C D with D the measurement standard deviations and C their correlation.
    pub fn measurement_covariance(&self) -> Matrix4<f64> {
        let (d, c) = (self.measurement_std, self.measurement_correlation);
        Matrix4::from_fn(|i, j| d[i] * c[i][j] * d[j])
    }

    /// Why the correlation matrix cannot be a correlation matrix, if it cannot.
    pub(super) fn correlation_problem(&self) -> Option<String> {
        let c = Matrix4::from_fn(|i, j| self.measurement_correlation[i][j]);
        if let Some(i) = (0..4).find(|&i| c[(i, i)] != 1.0) {
            return Some(format!("diagonal entry {i} is {}, not 1", c[(i, i)]));
        }
        if !c.iter().all(|v| v.is_finite()) || (c - c.transpose()).amax() > 1e-9 {
            return Some("it is not symmetric or not finite".to_string());
        }
        c.cholesky()
            .is_none()
            .then(|| "it is not positive definite".to_string())
    }
}

impl Default for FilterNoise {
    fn default() -> Self {
        Self {
            measurement_std: [0.01; 4],
            measurement_correlation: identity(),
            process_std: [1e-4; 4],
            fit: serde_json::Value::Null,
        }
    }
}

/// `filter.json` in the shipped estimator's directory.
pub fn shipped_path() -> PathBuf {
    crate::model_io::Shipped::Estimator
        .dir()
        .join(crate::model_io::FILTER_NOISE_FILE)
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
    if let Some(problem) = n.correlation_problem() {
        anyhow::bail!(
            "{}: measurement_correlation is not a correlation matrix: {problem}",
            path.display()
        );
    }
    Ok(n)
}

pub fn save(n: &FilterNoise, path: &Path) -> Result<()> {
    crate::atomic_file::write(path, serde_json::to_string_pretty(n)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_correlation_that_is_not_positive_definite_is_refused_and_old_files_load() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("filter.json");
        let mut n = FilterNoise::default();
        save(&n, &path).unwrap();
        assert_eq!(load(&path).unwrap(), n);
        n.measurement_correlation[0][1] = 0.99;
        n.measurement_correlation[1][0] = 0.99;
        n.measurement_correlation[0][2] = -0.99;
        n.measurement_correlation[2][0] = -0.99;
        n.measurement_correlation[1][2] = 0.99;
        n.measurement_correlation[2][1] = 0.99;
        save(&n, &path).unwrap();
        let err = load(&path).unwrap_err().to_string();
        assert!(err.contains("not positive definite"), "{err}");
        // A model file from before the correlation was fitted still loads, uncorrelated.
        std::fs::write(
            &path,
            r#"{"measurement_std": [0.01, 0.05, 0.005, 0.09], "process_std": [1e-4, 1e-4, 1e-4, 1e-4]}"#,
        )
        .unwrap();
        assert_eq!(load(&path).unwrap().measurement_correlation, identity());
    }
}
