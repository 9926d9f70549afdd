//! The paper's shaped reward: r = 1 - l1 |x| - l2 |theta| - l3 [a_k != a_{k-1}].
//! It pulls the cart to the centre, the pole upright, and penalises switching (jerk).

use serde::{Deserialize, Serialize};

use super::dynamics::{Action, State};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShapedReward {
    /// Weight on |x| (the paper's lambda_1).
    pub position: f64,
    /// Weight on |theta| (lambda_2).
    pub angle: f64,
    /// Penalty for changing action (lambda_3).
    pub switch: f64,
}

impl Default for ShapedReward {
    fn default() -> Self {
        Self {
            position: 0.1,
            angle: 1.0,
            switch: 0.35,
        }
    }
}

impl ShapedReward {
    /// The reward for being in `state` after taking `action`, `previous` being the action before
    /// it (`None` at an episode's first step: no switch).
    pub fn reward(&self, state: &State, action: Action, previous: Option<Action>) -> f64 {
        let switched = previous.is_some_and(|p| p != action);
        1.0 - self.position * state.x.abs()
            - self.angle * state.theta.abs()
            - if switched { self.switch } else { 0.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_paper_formula() {
        let r = ShapedReward::default();
        let s = State::new(-0.5, 3.0, 0.1, -2.0);
        let expected = 1.0 - 0.1 * 0.5 - 0.1 - 0.35;
        assert!((r.reward(&s, Action::PushLeft, Some(Action::PushRight)) - expected).abs() < 1e-12);
        let no_switch = 1.0 - 0.05 - 0.1;
        assert!((r.reward(&s, Action::PushLeft, Some(Action::PushLeft)) - no_switch).abs() < 1e-12);
        assert!((r.reward(&s, Action::PushLeft, None) - no_switch).abs() < 1e-12);
    }
}
