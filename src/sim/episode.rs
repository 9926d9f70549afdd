//! The episode protocol every loop shares (the offline closed loop, the rollouts, the camera sim
//! node): which seed episode i of a run gets, the paper's random warm-up actions that fill the
//! estimator's ring, and the record of what an episode did.

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Action, State};
use crate::metrics::{MaeAccumulator, RmseAccumulator};

/// Random actions at the start of each episode (fills the estimator's ring of 4).
pub const WARMUP_STEPS: usize = 4;

/// The seed of episode `i` under run seed `seed`: the same for every agent and every loop, so
/// all of them face the same starts and warm-up actions.
pub fn episode_seed(seed: u64, i: usize) -> u64 {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(i as u64);
    r.next_u64()
}

/// One warm-up action, drawn from the episode's own generator (the environment's).
pub fn warmup_action(rng: &mut impl Rng) -> Action {
    Action::from_index(rng.random_range(0..2)).expect("0 or 1")
}

/// One step of a loop: what the agent observes next and what the world did.
#[derive(Debug, Clone, Copy)]
pub struct LoopStep {
    /// What the agent observes after the action (None only while the estimator's ring fills).
    pub observation: Option<[f64; 4]>,
    /// The learned estimator's own output for this step (None in warm-up or after a lost
    /// frame), before any filter; the true state for a full-state agent.
    pub estimate: Option<[f64; 4]>,
    /// The simulator's state after the action.
    pub state: State,
    pub terminated: bool,
    pub truncated: bool,
}

/// Everything one episode did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Its index in the run (episode i gets [`episode_seed`]`(run seed, i)`).
    pub episode: u32,
    pub seed: u64,
    /// True states s_0 .. s_T.
    pub states: Vec<[f64; 4]>,
    /// What the agent observed of s_k (None where it saw nothing yet: warm-up; empty where the
    /// recorder, as the camera sim, does not know).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub observations: Vec<Option<[f64; 4]>>,
    /// The learned estimator's own output for s_k (differs from the observation when a filter
    /// runs or a lost frame left the agent holding an older one; empty as `observations`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub estimates: Vec<Option<[f64; 4]>>,
    /// Applied actions a_0 .. a_{T-1}.
    pub actions: Vec<u8>,
    pub terminated: bool,
    /// Steps where no command came in time and the fallback action was applied (the wire).
    #[serde(default)]
    pub commands_missing: u64,
}

impl EpisodeRecord {
    /// An episode that starts in `start`.
    pub fn new(seed: u64, start: State) -> Self {
        Self {
            episode: 0,
            seed,
            states: vec![start.to_array()],
            observations: vec![None],
            estimates: vec![None],
            actions: Vec::new(),
            terminated: false,
            commands_missing: 0,
        }
    }

    /// An episode that starts in `start` and records only states and actions (what the world
    /// knows; the camera sim's record).
    pub fn states_only(episode: u32, seed: u64, start: State) -> Self {
        Self {
            episode,
            observations: Vec::new(),
            estimates: Vec::new(),
            ..Self::new(seed, start)
        }
    }

    /// Appends an applied action and the state it led to (for a states-only record).
    pub fn record_state(&mut self, action: Action, state: State, terminated: bool) {
        self.states.push(state.to_array());
        self.actions.push(action.index());
        self.terminated = terminated;
    }

    /// Appends one step of the loop.
    pub fn record(&mut self, action: Action, step: &LoopStep) {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_seeds_differ_by_episode_and_run_and_repeat() {
        assert_eq!(episode_seed(0, 3), episode_seed(0, 3));
        assert_ne!(episode_seed(0, 3), episode_seed(0, 4));
        assert_ne!(episode_seed(0, 3), episode_seed(1, 3));
    }
}
