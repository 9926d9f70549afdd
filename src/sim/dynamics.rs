//! CartPole-v1 physics, line for line as gymnasium 1.x `envs/classic_control/cartpole.py`.
//!
//! The equations are Florian's corrected cart-pole dynamics
//! (<https://coneural.org/florian/papers/05_cart_pole.pdf>), integrated with explicit Euler.
//! Every expression keeps gymnasium's order of operations so that results are bit-identical
//! (Rust never fuses `a * b + c` into an FMA unless asked to).

use serde::{Deserialize, Serialize};

/// Gravity [m/s^2].
pub const GRAVITY: f64 = 9.8;
/// Cart mass [kg].
pub const MASS_CART: f64 = 1.0;
/// Pole mass [kg].
pub const MASS_POLE: f64 = 0.1;
/// Cart plus pole [kg]; gymnasium computes `masspole + masscart`.
pub const TOTAL_MASS: f64 = MASS_POLE + MASS_CART;
/// Half the pole's length [m] (gymnasium calls it `length`).
pub const HALF_POLE_LENGTH: f64 = 0.5;
/// Pole mass times half length [kg m].
pub const POLE_MASS_LENGTH: f64 = MASS_POLE * HALF_POLE_LENGTH;
/// Magnitude of the push [N].
pub const FORCE_MAG: f64 = 10.0;
/// Integration step [s] (50 Hz).
pub const TAU: f64 = 0.02;
/// Cart position beyond which the episode terminates [m].
pub const X_THRESHOLD: f64 = 2.4;
/// Pole angle beyond which the episode terminates [rad]: 12 degrees, computed as gymnasium does.
pub const THETA_THRESHOLD_RADIANS: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;

/// The four-dimensional CartPole state `[x, x_dot, theta, theta_dot]` in SI units.
///
/// | index | name      | unit  | meaning                         |
/// |-------|-----------|-------|---------------------------------|
/// | 0     | x         | m     | cart position, 0 = track centre |
/// | 1     | x_dot     | m/s   | cart velocity                   |
/// | 2     | theta     | rad   | pole angle, 0 = upright, + = leaning right |
/// | 3     | theta_dot | rad/s | pole angular velocity           |
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct State {
    pub x: f64,
    pub x_dot: f64,
    pub theta: f64,
    pub theta_dot: f64,
}

impl State {
    pub const fn new(x: f64, x_dot: f64, theta: f64, theta_dot: f64) -> Self {
        Self {
            x,
            x_dot,
            theta,
            theta_dot,
        }
    }

    pub const fn to_array(self) -> [f64; 4] {
        [self.x, self.x_dot, self.theta, self.theta_dot]
    }

    pub const fn from_array(a: [f64; 4]) -> Self {
        Self::new(a[0], a[1], a[2], a[3])
    }

    /// gymnasium's termination test: strictly outside the position or angle limits.
    pub fn is_terminal(&self) -> bool {
        self.x < -X_THRESHOLD
            || self.x > X_THRESHOLD
            || self.theta < -THETA_THRESHOLD_RADIANS
            || self.theta > THETA_THRESHOLD_RADIANS
    }

    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

/// The two discrete actions of CartPole-v1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Action {
    PushLeft = 0,
    PushRight = 1,
}

impl Action {
    pub const ALL: [Action; 2] = [Action::PushLeft, Action::PushRight];

    pub fn from_index(i: u8) -> Option<Self> {
        match i {
            0 => Some(Action::PushLeft),
            1 => Some(Action::PushRight),
            _ => None,
        }
    }

    pub const fn index(self) -> u8 {
        self as u8
    }

    /// Horizontal force on the cart [N].
    pub const fn force(self) -> f64 {
        match self {
            Action::PushLeft => -FORCE_MAG,
            Action::PushRight => FORCE_MAG,
        }
    }
}

/// Growth rate [1/s] of the upright pole's unstable mode (theta_dot = omega theta) in the
/// linearised dynamics: d thetaacc / d theta at upright, whatever the force.
pub fn upright_growth_rate() -> f64 {
    (GRAVITY / (HALF_POLE_LENGTH * (4.0 / 3.0 - MASS_POLE / TOTAL_MASS))).sqrt()
}

/// One explicit-Euler step of `TAU` seconds: gymnasium's `step` without the bookkeeping.
pub fn step(s: State, action: Action) -> State {
    let force = action.force();
    let costheta = s.theta.cos();
    let sintheta = s.theta.sin();
    let temp = (force + POLE_MASS_LENGTH * (s.theta_dot * s.theta_dot) * sintheta) / TOTAL_MASS;
    let thetaacc = (GRAVITY * sintheta - costheta * temp)
        / (HALF_POLE_LENGTH * (4.0 / 3.0 - MASS_POLE * (costheta * costheta) / TOTAL_MASS));
    let xacc = temp - POLE_MASS_LENGTH * thetaacc * costheta / TOTAL_MASS;
    State {
        x: s.x + TAU * s.x_dot,
        x_dot: s.x_dot + TAU * xacc,
        theta: s.theta + TAU * s.theta_dot,
        theta_dot: s.theta_dot + TAU * thetaacc,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_upright_pole_grows_at_the_linearised_rate_whichever_way_it_is_pushed() {
        let omega = upright_growth_rate();
        let tilt = 1e-6;
        for a in Action::ALL {
            let tilted = step(State::new(0.0, 0.0, tilt, 0.0), a).theta_dot;
            let upright = step(State::new(0.0, 0.0, 0.0, 0.0), a).theta_dot;
            let rate_sq = (tilted - upright) / (TAU * tilt);
            assert!(
                (rate_sq / (omega * omega) - 1.0).abs() < 1e-4,
                "{rate_sq} vs {omega}^2"
            );
        }
    }

    #[test]
    fn threshold_is_twelve_degrees() {
        assert!((THETA_THRESHOLD_RADIANS - 12f64.to_radians()).abs() < 1e-15);
    }

    #[test]
    fn pushes_accelerate_the_cart_their_way() {
        let s = State::default();
        assert!(step(step(s, Action::PushRight), Action::PushRight).x > 0.0);
        assert!(step(step(s, Action::PushLeft), Action::PushLeft).x < 0.0);
    }

    #[test]
    fn termination_is_strict() {
        assert!(!State::new(X_THRESHOLD, 0.0, 0.0, 0.0).is_terminal());
        assert!(State::new(X_THRESHOLD + 1e-12, 0.0, 0.0, 0.0).is_terminal());
        assert!(!State::new(0.0, 0.0, -THETA_THRESHOLD_RADIANS, 0.0).is_terminal());
        assert!(State::new(0.0, 0.0, -THETA_THRESHOLD_RADIANS - 1e-12, 0.0).is_terminal());
    }
}
