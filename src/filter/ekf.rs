//! An extended Kalman filter over the CartPole dynamics that fuses the learned estimate as a
//! measurement of the whole state (H = I).
//!
//! Predict: x <- f(x, a) (gymnasium's Euler step with the applied action), P <- F P F' + Q with
//! F = df/dx at the prior state. Update: the CNN-GRU estimate z, K = P (P + R)^-1 (R may be a
//! full covariance: see `FilterNoise::measurement_correlation`), Joseph form
//! for P. Measurements whose normalised innovation is implausible (chi-square, 4 dof, 99.9 %) are
//! skipped; after `MAX_GATED` skips in a row the filter restarts from the measurement, so a bad
//! prior cannot lock it out. A start no update has confirmed yet is one measurement, as likely
//! the outlier as the next: a measurement the gate refuses restarts it at once (the first
//! estimate of an episode, from a ring just filled, is the least reliable one).

use nalgebra::{Matrix4, Vector4};

use super::noise::FilterNoise;
use crate::sim::dynamics::{
    GRAVITY, HALF_POLE_LENGTH, MASS_POLE, POLE_MASS_LENGTH, TAU, TOTAL_MASS, step,
};
use crate::sim::{Action, State};

/// chi-square(4 dof) at 99.9 %.
pub const GATE_NIS: f64 = 18.47;
/// Consecutive gated measurements before the filter restarts from the measurement.
pub const MAX_GATED: u32 = 8;

/// d f(s, a) / d s of one Euler step.
pub fn jacobian(s: State, a: Action) -> Matrix4<f64> {
    let (sin, cos) = s.theta.sin_cos();
    let td = s.theta_dot;
    let temp = (a.force() + POLE_MASS_LENGTH * td * td * sin) / TOTAL_MASS;
    let dtemp_dth = POLE_MASS_LENGTH * td * td * cos / TOTAL_MASS;
    let dtemp_dtd = 2.0 * POLE_MASS_LENGTH * td * sin / TOTAL_MASS;
    let num = GRAVITY * sin - cos * temp;
    let den = HALF_POLE_LENGTH * (4.0 / 3.0 - MASS_POLE * cos * cos / TOTAL_MASS);
    let thacc = num / den;
    let dnum_dth = GRAVITY * cos + sin * temp - cos * dtemp_dth;
    let dden_dth = HALF_POLE_LENGTH * 2.0 * MASS_POLE * cos * sin / TOTAL_MASS;
    let dthacc_dth = (dnum_dth * den - num * dden_dth) / (den * den);
    let dthacc_dtd = -cos * dtemp_dtd / den;
    let k = POLE_MASS_LENGTH / TOTAL_MASS;
    let dxacc_dth = dtemp_dth - k * (dthacc_dth * cos - thacc * sin);
    let dxacc_dtd = dtemp_dtd - k * dthacc_dtd * cos;
    #[rustfmt::skip]
    let f = Matrix4::new(
        1.0, TAU, 0.0,               0.0,
        0.0, 1.0, TAU * dxacc_dth,   TAU * dxacc_dtd,
        0.0, 0.0, 1.0,               TAU,
        0.0, 0.0, TAU * dthacc_dth,  1.0 + TAU * dthacc_dtd,
    );
    f
}

#[derive(Debug, Clone)]
pub struct Ekf {
    x: Vector4<f64>,
    p: Matrix4<f64>,
    q: Matrix4<f64>,
    r: Matrix4<f64>,
    ready: bool,
    /// Whether an update has been accepted since the (re)start.
    confirmed: bool,
    gated_in_row: u32,
    /// Measurements skipped by the gate, in total.
    pub gated: u64,
    /// Normalised innovations squared since the last [`Ekf::take_nis`]: their sum and count.
    nis: (f64, u64),
}

/// The filter's consistency over a span of measurements, from what it can see without the true
/// state: the mean normalised innovation squared (4, the measurement's dimension, when the
/// filter's covariances are right; NEES needs the truth and is measured offline by
/// `fit-filter`), over `count` measurements (those the gate refused included).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Consistency {
    pub mean_nis: f64,
    pub count: u64,
}

impl Ekf {
    pub fn new(noise: &FilterNoise) -> Self {
        let diag = |v: [f64; 4]| Matrix4::from_diagonal(&Vector4::from(v.map(|s| s * s)));
        Self {
            x: Vector4::zeros(),
            p: Matrix4::identity(),
            q: diag(noise.process_std),
            r: noise.measurement_covariance(),
            ready: false,
            confirmed: false,
            gated_in_row: 0,
            gated: 0,
            nis: (0.0, 0),
        }
    }

    /// The consistency since the last call (None without a measurement since), then starts over.
    pub fn take_nis(&mut self) -> Option<Consistency> {
        let (sum, count) = std::mem::take(&mut self.nis);
        (count > 0).then(|| Consistency {
            mean_nis: sum / count as f64,
            count,
        })
    }

    /// Forgets the state (a new episode).
    pub fn reset(&mut self) {
        self.ready = false;
        self.gated_in_row = 0;
    }

    pub fn is_ready(&self) -> bool {
        self.ready
    }

    /// Propagates the state through one step with the applied action.
    pub fn predict(&mut self, a: Action) {
        if !self.ready {
            return;
        }
        let prior = State::from_array(self.x.into());
        let f = jacobian(prior, a);
        self.x = Vector4::from(step(prior, a).to_array());
        self.p = f * self.p * f.transpose() + self.q;
    }

    /// Fuses a measurement of the whole state; returns its normalised innovation squared (None
    /// when it started or restarted the filter).
    pub fn update(&mut self, z: [f64; 4]) -> Option<f64> {
        let z = Vector4::from(z);
        if !z.iter().all(|v| v.is_finite()) {
            return None;
        }
        if !self.ready {
            self.start_from(z);
            return None;
        }
        let y = z - self.x;
        let s = self.p + self.r;
        let Some(s_inv) = s.try_inverse() else {
            self.start_from(z);
            return None;
        };
        let nis = (y.transpose() * s_inv * y)[0];
        self.nis.0 += nis;
        self.nis.1 += 1;
        if nis > GATE_NIS {
            self.gated += 1;
            self.gated_in_row += 1;
            if self.gated_in_row >= MAX_GATED || !self.confirmed {
                self.start_from(z);
            }
            return Some(nis);
        }
        self.gated_in_row = 0;
        self.confirmed = true;
        let k = self.p * s_inv;
        let i_k = Matrix4::identity() - k;
        self.x += k * y;
        self.p = i_k * self.p * i_k.transpose() + k * self.r * k.transpose();
        Some(nis)
    }

    /// One pipeline step: the action applied after the previous estimate, then the new
    /// measurement if there is one. Returns the filtered state once the filter has started.
    pub fn step(&mut self, applied: Action, z: Option<[f64; 4]>) -> Option<[f64; 4]> {
        self.predict(applied);
        if let Some(z) = z {
            self.update(z);
        }
        self.state()
    }

    fn start_from(&mut self, z: Vector4<f64>) {
        self.x = z;
        self.p = self.r;
        self.ready = true;
        self.confirmed = false;
        self.gated_in_row = 0;
    }

    pub fn state(&self) -> Option<[f64; 4]> {
        self.ready.then(|| self.x.into())
    }

    /// Row-major 4x4 covariance (zeros before the filter starts).
    pub fn covariance(&self) -> [f64; 16] {
        if !self.ready {
            return [0.0; 16];
        }
        let mut out = [0.0; 16];
        for r in 0..4 {
            for c in 0..4 {
                out[r * 4 + c] = self.p[(r, c)];
            }
        }
        out
    }

    /// Normalised estimation error squared against the true state (4 on average when the
    /// filter is consistent).
    pub fn nees(&self, truth: [f64; 4]) -> Option<f64> {
        let e = self.x - Vector4::from(truth);
        let p_inv = self.p.try_inverse()?;
        self.ready.then(|| (e.transpose() * p_inv * e)[0])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_jacobian_matches_finite_differences() {
        for (s, a) in [
            (State::new(0.1, -0.3, 0.15, 1.2), Action::PushRight),
            (State::new(-1.0, 0.8, -0.2, -2.0), Action::PushLeft),
            (State::new(0.0, 0.0, 0.0, 0.0), Action::PushRight),
        ] {
            let f = jacobian(s, a);
            for j in 0..4 {
                let h = 1e-6;
                let (mut up, mut dn) = (s.to_array(), s.to_array());
                up[j] += h;
                dn[j] -= h;
                let (fu, fd) = (
                    step(State::from_array(up), a).to_array(),
                    step(State::from_array(dn), a).to_array(),
                );
                for i in 0..4 {
                    let numeric = (fu[i] - fd[i]) / (2.0 * h);
                    assert!(
                        (f[(i, j)] - numeric).abs() < 1e-7,
                        "F[{i}][{j}] {} vs {numeric}",
                        f[(i, j)]
                    );
                }
            }
        }
    }

    fn noise() -> FilterNoise {
        FilterNoise {
            measurement_std: [0.01, 0.05, 0.005, 0.09],
            process_std: [1e-4, 1e-3, 1e-4, 1e-3],
            ..FilterNoise::default()
        }
    }

    #[test]
    fn filtering_noisy_measurements_beats_them() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let n = noise();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut ekf = Ekf::new(&n);
        let mut s = State::new(0.0, 0.0, 0.02, 0.0);
        let (mut raw, mut filt, mut steps) = ([0.0; 4], [0.0; 4], 0.0);
        for k in 0..200 {
            let a = crate::filter::stabilising_action(&s);
            s = step(s, a);
            let truth = s.to_array();
            let z: [f64; 4] = std::array::from_fn(|i| {
                truth[i]
                    + Normal::new(0.0, n.measurement_std[i])
                        .unwrap()
                        .sample(&mut rng)
            });
            let x = ekf.step(a, Some(z)).unwrap();
            if k >= 20 {
                for i in 0..4 {
                    raw[i] += (z[i] - truth[i]).powi(2);
                    filt[i] += (x[i] - truth[i]).powi(2);
                }
                steps += 1.0;
            }
        }
        for i in 0..4 {
            let (r, f) = ((raw[i] / steps).sqrt(), (filt[i] / steps).sqrt());
            assert!(f < 0.5 * r, "state {i}: filtered {f} vs raw {r}");
        }
        // Measurements drawn with the filter's own R: the innovations are about as large as
        // the filter expects (its Q makes it expect a little more than it gets).
        let c = ekf.take_nis().unwrap();
        assert_eq!(
            c.count, 199,
            "every update but the one that started the filter"
        );
        assert!((1.0..6.0).contains(&c.mean_nis), "mean NIS {}", c.mean_nis);
        assert_eq!(ekf.take_nis(), None, "taken: it starts over");
    }

    /// A step whose measurement is the filter's own prediction: accepted, so it confirms.
    fn confirm(ekf: &mut Ekf, a: Action) {
        ekf.predict(a);
        let agreeing = ekf.state().unwrap();
        assert!(ekf.update(agreeing).unwrap() < GATE_NIS);
    }

    /// A step whose measurement `z` the gate refuses, the state kept.
    fn assert_gated(ekf: &mut Ekf, a: Action, z: [f64; 4]) {
        ekf.predict(a);
        let before = ekf.state().unwrap();
        assert!(ekf.update(z).unwrap() > GATE_NIS);
        assert_eq!(ekf.state().unwrap(), before);
    }

    #[test]
    fn gating_skips_outliers_and_restarts_when_stuck() {
        let mut ekf = Ekf::new(&noise());
        ekf.update([0.0; 4]);
        // A second measurement that agrees confirms the start.
        confirm(&mut ekf, Action::PushRight);
        assert_gated(&mut ekf, Action::PushRight, [1.0, 0.0, 0.0, 0.0]);
        // The first was gated above; the MAX_GATED-th in a row restarts from the measurement.
        for _ in 1..MAX_GATED {
            ekf.predict(Action::PushRight);
            ekf.update([1.0, 0.0, 0.0, 0.0]);
        }
        assert_eq!(ekf.state().unwrap()[0], 1.0);
        assert_eq!(ekf.gated, MAX_GATED as u64);
        assert!(ekf.covariance()[0] > 0.0);
    }

    /// A first measurement far off (3.6 m/s of x_dot, as an episode's first estimate on a
    /// moved camera gave) would lock the filter out for `MAX_GATED` steps; the next
    /// measurement the gate refuses restarts it instead, and the one after confirms it.
    #[test]
    fn an_outlier_start_is_replaced_by_the_next_measurement() {
        let mut ekf = Ekf::new(&noise());
        ekf.update([0.0, 3.6, 0.0, 0.0]);
        ekf.predict(Action::PushRight);
        assert!(ekf.update([0.0, 0.2, 0.0, 0.0]).unwrap() > GATE_NIS);
        assert_eq!(ekf.state().unwrap(), [0.0, 0.2, 0.0, 0.0]);
        confirm(&mut ekf, Action::PushLeft);
        // Confirmed: an outlier now is skipped, the state kept.
        assert_gated(&mut ekf, Action::PushLeft, [0.0, 3.6, 0.0, 0.0]);
    }
}
