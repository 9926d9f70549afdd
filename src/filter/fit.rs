//! Fitting the filter's noise model on recorded episodes: the measurement noise from the
//! estimator's errors, the process noise by closed-loop accuracy, one scale for consistency
//! (see [`super::noise`] for the model and why it is fitted this way).

use super::ekf::Ekf;
use super::noise::FilterNoise;
use crate::metrics::RmseAccumulator;
use crate::sim::Action;
use crate::sim::episode::EpisodeRecord;

/// The filter replayed over a recorded trajectory (the estimator's outputs do not depend on the
/// filter, so this is exact for open-loop episodes): filtered states and NEES per step.
pub fn replay(t: &EpisodeRecord, noise: &FilterNoise) -> (Vec<Option<[f64; 4]>>, Vec<f64>) {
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
pub fn measurement_std(ts: &[EpisodeRecord]) -> [f64; 4] {
    let mut all = RmseAccumulator::default();
    ts.iter().for_each(|t| all.merge(&t.estimate_error()));
    all.rmse()
}

/// Correlation of the estimator's error across the states where it observed (second moments
/// about zero, like [`measurement_std`], so R is the error's mean outer product).
pub fn measurement_correlation(ts: &[EpisodeRecord]) -> [[f64; 4]; 4] {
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
pub fn replay_figures(ts: &[EpisodeRecord], noise: &FilterNoise) -> (RmseAccumulator, f64) {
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
    ts: &[EpisodeRecord],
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
pub fn calibrate(ts: &[EpisodeRecord], mut noise: FilterNoise) -> FilterNoise {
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
    use crate::filter::noise::identity;
    use crate::sim::{State, dynamics::step};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    const MEASUREMENT_STD: [f64; 4] = [0.01, 0.05, 0.005, 0.09];

    /// Balancing episodes of the exact dynamics, measured with white noise of `std`.
    fn episodes(n: usize, std: [f64; 4]) -> Vec<EpisodeRecord> {
        correlated_episodes(n, std, identity())
    }

    /// The same with noise whose correlation across the states is `corr`.
    fn correlated_episodes(n: usize, std: [f64; 4], corr: [[f64; 4]; 4]) -> Vec<EpisodeRecord> {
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
                let mut t = EpisodeRecord::new(i as u64, s);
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
