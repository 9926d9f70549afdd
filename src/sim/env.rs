//! The CartPole-v1 episode: seeded resets, termination, the 500-step time limit and reward 1 per
//! step (the terminating step included), as `gymnasium.make("CartPole-v1")` behaves.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::dynamics::{self, Action, State};

/// CartPole-v1's `max_episode_steps`.
pub const MAX_EPISODE_STEPS: u32 = 500;

/// Half-width of gymnasium's default reset box: every state component uniform in (-0.05, 0.05).
pub const DEFAULT_RESET_HALF_WIDTH: f64 = 0.05;

/// Ranges for a targeted reset (the paper's dataset draws starts from these to cover the state
/// space): each component uniform in `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResetRanges {
    pub x: (f64, f64),
    pub x_dot: (f64, f64),
    pub theta: (f64, f64),
    pub theta_dot: (f64, f64),
}

impl ResetRanges {
    /// The paper's targeted resets.
    pub const TARGETED: ResetRanges = ResetRanges {
        x: (-1.5, 1.5),
        x_dot: (-3.0, 3.0),
        theta: (-0.18, 0.18),
        theta_dot: (-2.5, 2.5),
    };

    /// gymnasium's default reset box.
    pub const DEFAULT: ResetRanges = ResetRanges {
        x: (-DEFAULT_RESET_HALF_WIDTH, DEFAULT_RESET_HALF_WIDTH),
        x_dot: (-DEFAULT_RESET_HALF_WIDTH, DEFAULT_RESET_HALF_WIDTH),
        theta: (-DEFAULT_RESET_HALF_WIDTH, DEFAULT_RESET_HALF_WIDTH),
        theta_dot: (-DEFAULT_RESET_HALF_WIDTH, DEFAULT_RESET_HALF_WIDTH),
    };

    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> State {
        let u = |rng: &mut R, (lo, hi): (f64, f64)| lo + (hi - lo) * rng.random::<f64>();
        State::new(
            u(rng, self.x),
            u(rng, self.x_dot),
            u(rng, self.theta),
            u(rng, self.theta_dot),
        )
    }
}

/// What one step returns, gymnasium's `(obs, reward, terminated, truncated)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    pub state: State,
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
}

impl StepOutcome {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A CartPole-v1 episode runner with its own seeded random stream.
#[derive(Debug, Clone)]
pub struct CartPoleEnv {
    state: State,
    steps: u32,
    max_steps: u32,
    rng: ChaCha8Rng,
}

impl CartPoleEnv {
    pub fn new(seed: u64) -> Self {
        let mut env = Self {
            state: State::default(),
            steps: 0,
            max_steps: MAX_EPISODE_STEPS,
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        env.reset();
        env
    }

    /// Overrides the time limit (500 in CartPole-v1).
    pub fn with_max_steps(mut self, max_steps: u32) -> Self {
        self.max_steps = max_steps;
        self
    }

    /// A new episode from gymnasium's default reset box.
    pub fn reset(&mut self) -> State {
        self.reset_in(&ResetRanges::DEFAULT)
    }

    /// A new episode from a uniform draw in `ranges`.
    pub fn reset_in(&mut self, ranges: &ResetRanges) -> State {
        let s = ranges.sample(&mut self.rng);
        self.reset_to(s)
    }

    /// A new episode from a given state.
    pub fn reset_to(&mut self, state: State) -> State {
        self.state = state;
        self.steps = 0;
        self.state
    }

    pub fn state(&self) -> State {
        self.state
    }

    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The environment's random stream, for callers that draw warm-up or exploration actions
    /// from the same seed.
    pub fn rng(&mut self) -> &mut ChaCha8Rng {
        &mut self.rng
    }

    pub fn step(&mut self, action: Action) -> StepOutcome {
        self.state = dynamics::step(self.state, action);
        self.steps += 1;
        let terminated = self.state.is_terminal();
        StepOutcome {
            state: self.state,
            reward: 1.0,
            terminated,
            truncated: !terminated && self.steps >= self.max_steps,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_episode() {
        let mut a = CartPoleEnv::new(7);
        let mut b = CartPoleEnv::new(7);
        assert_eq!(a.state(), b.state());
        for _ in 0..5 {
            assert_eq!(a.reset(), b.reset());
        }
        assert_ne!(CartPoleEnv::new(8).state(), CartPoleEnv::new(7).state());
    }

    #[test]
    fn resets_stay_in_their_box() {
        let mut env = CartPoleEnv::new(1);
        for _ in 0..1000 {
            let s = env.reset().to_array();
            assert!(s.iter().all(|v| v.abs() < DEFAULT_RESET_HALF_WIDTH));
            let t = env.reset_in(&ResetRanges::TARGETED);
            assert!(t.x.abs() <= 1.5 && t.x_dot.abs() <= 3.0);
            assert!(t.theta.abs() <= 0.18 && t.theta_dot.abs() <= 2.5);
        }
    }

    #[test]
    fn truncates_at_the_time_limit_unless_terminated() {
        let mut env = CartPoleEnv::new(0).with_max_steps(3);
        env.reset_to(State::default());
        let outcomes: Vec<_> = Action::ALL
            .iter()
            .cycle()
            .take(3)
            .map(|&a| env.step(a))
            .collect();
        assert!(!outcomes[1].done());
        assert!(outcomes[2].truncated && !outcomes[2].terminated);
        assert!(outcomes.iter().all(|o| o.reward == 1.0));
    }
}
