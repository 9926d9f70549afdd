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

use super::ekf::Ekf;
use crate::eval::metrics::RmseAccumulator;
use crate::eval::rollout::Trajectory;
use crate::sim::Action;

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

fn identity() -> [[f64; 4]; 4] {
    std::array::from_fn(|i| std::array::from_fn(|j| if i == j { 1.0 } else { 0.0 }))
}

impl FilterNoise {
    /// R = D C D with D the measurement standard deviations and C their correlation.
    pub fn measurement_covariance(&self) -> Matrix4<f64> {
        let (d, c) = (self.measurement_std, self.measurement_correlation);
        Matrix4::from_fn(|i, j| d[i] * c[i][j] * d[j])
    }

    /// Why the correlation matrix cannot be a correlation matrix, if it cannot.
    fn correlation_problem(&self) -> Option<String> {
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
    if let Some(problem) = n.correlation_problem() {
        anyhow::bail!(
            "{}: measurement_correlation is not a correlation matrix: {problem}",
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

/// Correlation of the estimator's error across the states where it observed (second moments
/// about zero, like [`measurement_std`], so R is the error's mean outer product).
pub fn measurement_correlation(ts: &[Trajectory]) -> [[f64; 4]; 4] {
    let mut m = [[0.0; 4]; 4];
    for t in ts {
        for (s, z) in t.states.iter().zip(&t.estimates) {
            if let Some(z) = z {
                let e: [f64; 4] = std::array::from_fn(|i| z[i] - s[i]);
                for i in 0..4 {
                    for j in 0..4 {
                        m[i][j] += e[i] * e[j];
                    }
                }
            }
        }
    }
    std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            if i == j {
                1.0
            } else {
                m[i][j] / (m[i][i] * m[j][j]).sqrt()
            }
        })
    })
}

/// The correlation `c` with its off-diagonals weighted by `weight` in [0, 1]: 0 gives the
/// identity (a diagonal R), 1 gives `c`. A convex blend of two correlation matrices, so it stays
/// one (unit diagonal, symmetric, positive definite).
pub fn weighted_correlation(c: [[f64; 4]; 4], weight: f64) -> [[f64; 4]; 4] {
    std::array::from_fn(|i| std::array::from_fn(|j| if i == j { 1.0 } else { weight * c[i][j] }))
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

/// One row of the fit table: process-noise scale (x measurement std), mean NEES, RMSE % per state.
pub type FitRow = (f64, f64, [f64; 4]);

/// The error a scale is judged by: the mean square of the filtered RMSE % over the four states.
fn closed_loop_error(rmse_pct: &[f64; 4]) -> f64 {
    rmse_pct.iter().map(|e| e * e).sum::<f64>() / 4.0
}

/// Process noise as a fraction `scale` of the measurement noise per state, 1e-4 .. 1 in eighths
/// of a decade, replayed over `ts`; picks the scale with the smallest error, then calibrates it
/// (see [`calibrate`]). Returns the model and the table of every scale tried (before calibration).
pub fn fit_process_noise(
    ts: &[Trajectory],
    measurement: [f64; 4],
    correlation: [[f64; 4]; 4],
) -> (FilterNoise, Vec<FitRow>) {
    let mut tried = Vec::new();
    let mut best: Option<(f64, FilterNoise)> = None;
    for exp in -32..=0 {
        let scale = 10f64.powf(exp as f64 / 8.0);
        let noise = FilterNoise {
            measurement_std: measurement,
            measurement_correlation: correlation,
            process_std: measurement.map(|m| m * scale),
            fit: serde_json::Value::Null,
        };
        let (acc, nees) = replay_figures(ts, &noise);
        let rmse = acc.rmse_pct();
        tried.push((scale, nees, rmse));
        let err = closed_loop_error(&rmse);
        if best.as_ref().is_none_or(|(e, _)| err < *e) {
            best = Some((err, noise));
        }
    }
    (calibrate(ts, best.expect("tried some").1), tried)
}

/// Scales both noise covariances by the same factor until the mean NEES over `ts` is 4. Without
/// the measurement gate that is one factor (mean NEES / 4); the gate makes it a few fixed-point
/// steps.
pub fn calibrate(ts: &[Trajectory], mut noise: FilterNoise) -> FilterNoise {
    for _ in 0..6 {
        let (_, nees) = replay_figures(ts, &noise);
        if !nees.is_finite() || nees <= 0.0 || (nees / 4.0 - 1.0).abs() < 0.01 {
            break;
        }
        let std_factor = (nees / 4.0).sqrt();
        noise.measurement_std = noise.measurement_std.map(|s| s * std_factor);
        noise.process_std = noise.process_std.map(|s| s * std_factor);
    }
    noise
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{State, dynamics::step};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    const MEASUREMENT_STD: [f64; 4] = [0.01, 0.05, 0.005, 0.09];

    /// Balancing episodes of the exact dynamics, measured with white noise of `std`.
    fn episodes(n: usize, std: [f64; 4]) -> Vec<Trajectory> {
        correlated_episodes(n, std, identity())
    }

    /// The same with noise whose correlation across the states is `corr`.
    fn correlated_episodes(n: usize, std: [f64; 4], corr: [[f64; 4]; 4]) -> Vec<Trajectory> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let cov = FilterNoise {
            measurement_std: std,
            measurement_correlation: corr,
            ..FilterNoise::default()
        }
        .measurement_covariance();
        let l = cov.cholesky().expect("positive definite").l();
        let unit = Normal::new(0.0, 1.0).unwrap();
        (0..n)
            .map(|i| {
                let mut s = State::new(0.0, 0.0, 0.01 * (i as f64 - 1.0), 0.0);
                let mut t = Trajectory::new(i as u64, s);
                t.estimates[0] = None;
                for _ in 0..200 {
                    let a = crate::filter::stabilising_action(&s);
                    s = step(s, a);
                    let w = nalgebra::Vector4::from_fn(|_, _| unit.sample(&mut rng));
                    let v = l * w;
                    let z = std::array::from_fn(|d| s.to_array()[d] + v[d]);
                    t.states.push(s.to_array());
                    t.estimates.push(Some(z));
                    t.observations.push(Some(z));
                    t.actions.push(a.index());
                }
                t
            })
            .collect()
    }

    /// Errors correlated like the shipped estimator's.
    #[rustfmt::skip]
    const CORRELATION: [[f64; 4]; 4] = [
        [ 1.0,   0.75, -0.5,  -0.5 ],
        [ 0.75,  1.0,  -0.55, -0.65],
        [-0.5,  -0.55,  1.0,   0.85],
        [-0.5,  -0.65,  0.85,  1.0 ],
    ];

    #[test]
    fn the_error_correlation_is_recovered_and_makes_the_filter_more_accurate() {
        let ts = correlated_episodes(8, MEASUREMENT_STD, CORRELATION);
        let c = measurement_correlation(&ts);
        for i in 0..4 {
            for j in 0..4 {
                assert!((c[i][j] - CORRELATION[i][j]).abs() < 0.05, "{c:?}");
            }
        }
        let std = measurement_std(&ts);
        let (full, _) = fit_process_noise(&ts, std, c);
        let (diagonal, _) = fit_process_noise(&ts, std, identity());
        let theta = |n: &FilterNoise| replay_figures(&ts, n).0.rmse_pct()[2];
        let (with, without) = (theta(&full), theta(&diagonal));
        assert!(with < 0.8 * without, "theta RMSE % {with} vs {without}");
    }

    #[test]
    fn a_weighted_correlation_blends_the_identity_and_the_measured_one() {
        assert_eq!(weighted_correlation(CORRELATION, 0.0), identity());
        assert_eq!(weighted_correlation(CORRELATION, 1.0), CORRELATION);
        let half = FilterNoise {
            measurement_correlation: weighted_correlation(CORRELATION, 0.5),
            ..FilterNoise::default()
        };
        assert_eq!(half.measurement_correlation[2][3], 0.425);
        assert_eq!(half.measurement_correlation[1][1], 1.0);
        assert_eq!(half.correlation_problem(), None);
    }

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

    #[test]
    fn the_fit_takes_the_most_accurate_scale_and_makes_it_consistent() {
        let ts = episodes(3, MEASUREMENT_STD);
        let (fitted, tried) = fit_process_noise(&ts, MEASUREMENT_STD, identity());
        let best = tried
            .iter()
            .min_by(|a, b| closed_loop_error(&a.2).total_cmp(&closed_loop_error(&b.2)))
            .unwrap();
        // The dynamics are exact, so the smallest process noise tried filters best.
        assert_eq!(best.0, 1e-4);
        let ratio: Vec<f64> = (0..4)
            .map(|d| fitted.process_std[d] / fitted.measurement_std[d])
            .collect();
        assert!(
            ratio.iter().all(|r| (r / best.0 - 1.0).abs() < 1e-9),
            "{ratio:?}"
        );
        let (acc, nees) = replay_figures(&ts, &fitted);
        assert!((nees - 4.0).abs() < 0.1, "mean NEES {nees}");
        // Calibrating leaves the estimates as accurate as the best uncalibrated ones.
        let (a, b) = (
            closed_loop_error(&acc.rmse_pct()),
            closed_loop_error(&best.2),
        );
        assert!(a <= b * 1.05, "calibrated {a} vs uncalibrated {b}");
    }

    #[test]
    fn calibration_undoes_a_wrongly_scaled_model() {
        let ts = episodes(2, MEASUREMENT_STD);
        let right = calibrate(
            &ts,
            FilterNoise {
                measurement_std: MEASUREMENT_STD,
                process_std: MEASUREMENT_STD.map(|m| m * 1e-2),
                ..FilterNoise::default()
            },
        );
        let wrong = calibrate(
            &ts,
            FilterNoise {
                measurement_std: MEASUREMENT_STD.map(|m| m * 5.0),
                process_std: MEASUREMENT_STD.map(|m| m * 5e-2),
                ..FilterNoise::default()
            },
        );
        for d in 0..4 {
            let r = wrong.measurement_std[d] / right.measurement_std[d];
            assert!((r - 1.0).abs() < 0.05, "state {d}: {r}");
        }
    }
}
