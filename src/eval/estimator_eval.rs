//! `cartpole evaluate-estimator`: the estimator's error on held-out random-action episodes,
//! from gymnasium's seeded resets (the paper's test) and from targeted resets.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::metrics::{PerState, RmseAccumulator};
use crate::perception::closed_loop::{ClosedLoop, Observer};
use crate::sim::episode::{EpisodeRecord, episode_seed};
use crate::sim::{Action, CartPoleEnv, ResetRanges};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum StartKind {
    /// gymnasium's reset box (-0.05, 0.05).
    Default,
    /// The paper's targeted reset ranges.
    Targeted,
}

#[derive(Debug, Clone, Serialize)]
pub struct EstimatorEval {
    pub start: StartKind,
    pub episodes: usize,
    pub steps: usize,
    pub rmse: PerState,
    pub rmse_pct: PerState,
}

/// Random-action episodes (to termination or 500 steps) watched by the estimator.
pub fn random_action_episodes(
    observer: Observer,
    start: StartKind,
    seed: u64,
    episodes: usize,
) -> (EstimatorEval, Vec<EpisodeRecord>, Observer) {
    let mut observer = observer;
    let mut all = RmseAccumulator::default();
    let mut ts = Vec::new();
    for i in 0..episodes {
        let s = episode_seed(seed ^ 0xE57, i);
        let mut lp = ClosedLoop::new(CartPoleEnv::new(s), observer);
        let start_state = match start {
            StartKind::Default => lp.env.reset(),
            StartKind::Targeted => lp.env.reset_in(&ResetRanges::TARGETED),
        };
        lp.start(start_state);
        let mut rng = ChaCha8Rng::seed_from_u64(s);
        let mut t = EpisodeRecord::new(s, start_state);
        t.episode = i as u32;
        loop {
            let a = Action::from_index(rng.random_range(0..2)).expect("0 or 1");
            let step = lp.step(a);
            t.record(a, &step);
            if step.terminated || step.truncated {
                break;
            }
        }
        all.merge(&t.estimate_error());
        ts.push(t);
        observer = lp.observer;
    }
    let eval = EstimatorEval {
        start,
        episodes,
        steps: all.count(),
        rmse: PerState::from_array(all.rmse()),
        rmse_pct: PerState::from_array(all.rmse_pct()),
    };
    (eval, ts, observer)
}
