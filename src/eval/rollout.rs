//! Closed-loop evaluation episodes: a greedy agent acting on what its observer shows, from
//! seeded gymnasium starts, for up to 500 steps.

use crate::control::policy::GreedyPolicy;
use crate::perception::closed_loop::{ClosedLoop, Observer};
use crate::sim::episode::{EpisodeRecord, episode_seed};
use crate::sim::{Action, CartPoleEnv, MAX_EPISODE_STEPS, State};

/// Plays one episode: gymnasium's seeded reset, 4 random warm-up actions, then the greedy policy
/// on the observer's output until termination or 500 steps.
pub fn run_episode(
    policy: &GreedyPolicy,
    observer: Observer,
    seed: u64,
) -> (EpisodeRecord, Observer) {
    let mut lp = ClosedLoop::new(CartPoleEnv::new(seed), observer);
    let start: State = lp.env.reset();
    let mut t = EpisodeRecord::new(seed, start);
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
) -> (Vec<EpisodeRecord>, Observer) {
    play_episode_range(policy, observer, seed, 0..episodes)
}

/// Plays episodes `range` of run seed `seed` (episode i is the same whatever the range).
pub fn play_episode_range(
    policy: &GreedyPolicy,
    mut observer: Observer,
    seed: u64,
    range: std::ops::Range<usize>,
) -> (Vec<EpisodeRecord>, Observer) {
    let mut trajectories = Vec::with_capacity(range.len());
    for i in range {
        let (mut t, back) = run_episode(policy, observer, episode_seed(seed, i));
        t.episode = i as u32;
        observer = back;
        trajectories.push(t);
    }
    (trajectories, observer)
}
