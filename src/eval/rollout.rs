//! Closed-loop evaluation episodes: a greedy agent acting on what its observer shows, from
//! seeded gymnasium starts, for up to 500 steps.

use rand::RngCore;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::metrics::{MaeAccumulator, RmseAccumulator};
use crate::control::closed_loop::{ClosedLoop, Observer};
use crate::control::policy::GreedyPolicy;
use crate::sim::{Action, CartPoleEnv, MAX_EPISODE_STEPS, State};

/// Everything one episode did.
#[derive(Debug, Clone, Serialize)]
pub struct Trajectory {
    pub seed: u64,
    /// True states s_0 .. s_T.
    pub states: Vec<[f64; 4]>,
    /// What the agent observed of s_k (None where it saw nothing yet: warm-up).
    pub observations: Vec<Option<[f64; 4]>>,
    /// The learned estimator's own output for s_k (differs from the observation when a filter
    /// runs or a lost frame left the agent holding an older one).
    pub estimates: Vec<Option<[f64; 4]>>,
    pub actions: Vec<u8>,
    pub terminated: bool,
}

impl Trajectory {
    /// An episode that starts in `start`.
    pub fn new(seed: u64, start: State) -> Self {
        Self {
            seed,
            states: vec![start.to_array()],
            observations: vec![None],
            estimates: vec![None],
            actions: Vec::new(),
            terminated: false,
        }
    }

    /// Appends one step of the loop.
    pub fn record(&mut self, action: Action, step: &crate::control::closed_loop::LoopStep) {
        self.states.push(step.state.to_array());
        self.observations.push(step.observation);
        self.estimates.push(step.estimate);
        self.actions.push(action.index());
        self.terminated = step.terminated;
    }

    pub fn length(&self) -> usize {
        self.actions.len()
    }

    pub fn switches(&self) -> usize {
        self.actions.windows(2).filter(|w| w[0] != w[1]).count()
    }

    /// The paper's tracking error: the true states after each action against [0, 0, 0, 0].
    pub fn mae(&self) -> MaeAccumulator {
        let mut m = MaeAccumulator::default();
        self.states[1..].iter().for_each(|s| m.add(s));
        m
    }

    /// The observer's error where it observed something (what the agent saw).
    pub fn observation_error(&self) -> RmseAccumulator {
        error_where_some(&self.states, &self.observations)
    }

    /// The learned estimator's own error where it produced an estimate.
    pub fn estimate_error(&self) -> RmseAccumulator {
        error_where_some(&self.states, &self.estimates)
    }
}

fn error_where_some(states: &[[f64; 4]], seen: &[Option<[f64; 4]>]) -> RmseAccumulator {
    let mut r = RmseAccumulator::default();
    for (s, o) in states.iter().zip(seen) {
        if let Some(o) = o {
            r.add(s, o);
        }
    }
    r
}

/// The seed of evaluation episode `i` under run seed `seed`: the same for every agent, so all
/// agents face the same starts and warm-up actions.
pub fn episode_seed(seed: u64, i: usize) -> u64 {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(i as u64);
    r.next_u64()
}

/// Plays one episode: gymnasium's seeded reset, 4 random warm-up actions, then the greedy policy
/// on the observer's output until termination or 500 steps.
pub fn run_episode(policy: &GreedyPolicy, observer: Observer, seed: u64) -> (Trajectory, Observer) {
    let mut lp = ClosedLoop::new(CartPoleEnv::new(seed), observer);
    let start: State = lp.env.reset();
    let mut t = Trajectory::new(seed, start);
    let mut last = None;
    for (a, s) in lp.begin_episode(start) {
        t.record(a, &s);
        last = Some(s);
    }
    while let Some(s) =
        last.filter(|s| !(s.terminated || s.truncated) && t.length() < MAX_EPISODE_STEPS as usize)
    {
        // Nothing observed yet (a degraded camera lost a warm-up frame): hold the last action,
        // as the sim does when no command comes.
        let action: Action = match &s.observation {
            Some(o) => policy.act(o),
            None => Action::from_index(*t.actions.last().expect("warm-up acted")).expect("0 or 1"),
        };
        let next = lp.step(action);
        t.record(action, &next);
        last = Some(next);
    }
    (t, lp.observer)
}

/// Plays episodes `0..episodes` of run seed `seed`; gives the observer back for reuse.
pub fn play_episodes(
    policy: &GreedyPolicy,
    observer: Observer,
    seed: u64,
    episodes: usize,
) -> (Vec<Trajectory>, Observer) {
    play_episode_range(policy, observer, seed, 0..episodes)
}

/// Plays episodes `range` of run seed `seed` (episode i is the same whatever the range).
pub fn play_episode_range(
    policy: &GreedyPolicy,
    mut observer: Observer,
    seed: u64,
    range: std::ops::Range<usize>,
) -> (Vec<Trajectory>, Observer) {
    let mut trajectories = Vec::with_capacity(range.len());
    for i in range {
        let (t, back) = run_episode(policy, observer, episode_seed(seed, i));
        observer = back;
        trajectories.push(t);
    }
    (trajectories, observer)
}
