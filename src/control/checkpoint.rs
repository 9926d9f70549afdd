//! Checkpoints during training: when to judge one, what a judgement scores, and the hook
//! training calls (`eval`'s validator plays the episodes, as stable-baselines3's
//! `EvalCallback` with `best_model_save_path` does). DQN's greedy policy swings between
//! checkpoints by more than it improves late in training, so the last weights are a draw; the
//! best validated ones are a choice made on episodes `evaluate` never plays.

use std::path::Path;

use anyhow::Result;
use burn::prelude::Device;
use serde::{Deserialize, Serialize};

use super::qnet::QNet;
use crate::metrics::PAPER_MAE_FULL_PCT;

/// When and on what to validate; part of the training config.
#[derive(Debug, Clone, Serialize, Deserialize, clap::Args)]
pub struct ValidationConfig {
    /// Evaluate the greedy policy every this many environment steps and keep the best
    /// checkpoint (0: never; the final weights are the model).
    #[arg(long, default_value_t = 10_000)]
    pub eval_every: usize,
    /// Validation episodes per evaluation.
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: usize,
    /// Run seed of the validation episodes; keep it apart from `cartpole evaluate --seed`.
    #[arg(long, default_value_t = 1_000)]
    pub eval_seed: u64,
    /// Racing: after this many episodes, a checkpoint clearly worse than the best so far (it
    /// balanced less often, or its worst MAE ratio is over twice the best's) is not played to
    /// the end (0: always play every episode).
    #[arg(long, default_value_t = 3)]
    #[serde(default)]
    pub eval_screen: usize,
    /// Keep this many of the best checkpoints (the best is the model; the runners-up are saved
    /// beside it), so a choice between them can be re-made on more episodes than one
    /// validation plays: the best of many 10-episode scores is flattered by its luck.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..))]
    #[serde(default = "one")]
    pub eval_keep: u16,
}

fn one() -> u16 {
    1
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self {
            eval_every: 10_000,
            eval_episodes: 10,
            eval_seed: 1_000,
            eval_screen: 3,
            eval_keep: 1,
        }
    }
}

/// One evaluation's result.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct ValidationScore {
    pub step: usize,
    /// Episodes played (fewer than asked when racing dropped the checkpoint early).
    pub episodes: usize,
    pub success_rate: f64,
    pub mean_length: f64,
    pub mae_pct: [f64; 4],
    /// The largest ratio of an MAE % to the paper's full-state agent's (Table 2): below 1 means
    /// every state is tracked at least as well as the paper's full-state agent.
    pub worst_mae_ratio: f64,
}

impl ValidationScore {
    /// Balancing comes first; among equally reliable checkpoints, the tighter tracking wins.
    pub fn better_than(&self, other: &ValidationScore) -> bool {
        if self.success_rate != other.success_rate {
            return self.success_rate > other.success_rate;
        }
        self.worst_mae_ratio < other.worst_mae_ratio
    }

    /// So much worse than `best` after a few episodes that the rest would hardly make it the best
    /// (with a best that balanced every time, one fall already rules it out).
    pub fn clearly_worse_than(&self, best: &ValidationScore) -> bool {
        self.success_rate < best.success_rate || self.worst_mae_ratio > 2.0 * best.worst_mae_ratio
    }
}

pub fn worst_mae_ratio(mae_pct: &[f64; 4]) -> f64 {
    mae_pct
        .iter()
        .zip(PAPER_MAE_FULL_PCT)
        .map(|(m, r)| m / r)
        .fold(0.0, f64::max)
}

/// What training calls at each step: `due` says whether to judge the network now, `judge`
/// plays its greedy policy and keeps it if it is among the best (eval's `Validator`).
pub trait Checkpoints {
    fn due(&self, step: usize) -> bool;
    /// Judges `net` at `step`; returns its score and whether it is the best so far.
    fn judge(&mut self, step: usize, net: &QNet) -> (ValidationScore, bool);
    /// Writes what it has judged and kept so far into `dir` (part of a training checkpoint).
    fn save(&self, dir: &Path) -> Result<()>;
    /// Reads back what [`Checkpoints::save`] wrote, its networks onto `device`.
    fn load(&mut self, dir: &Path, device: &Device) -> Result<()>;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn score(success_rate: f64, mae_pct: [f64; 4]) -> ValidationScore {
        ValidationScore {
            step: 0,
            episodes: 10,
            success_rate,
            mean_length: 500.0,
            mae_pct,
            worst_mae_ratio: worst_mae_ratio(&mae_pct),
        }
    }

    #[test]
    fn the_worst_state_decides_the_ratio() {
        // x at twice the paper's 0.53 %, the rest at half theirs.
        let s = score(1.0, [1.06, 1.995, 0.8, 1.95]);
        assert!((s.worst_mae_ratio - 2.0).abs() < 1e-12);
    }

    #[test]
    fn racing_drops_only_clear_losers() {
        let best = score(1.0, [0.5, 4.0, 1.5, 4.0]);
        assert!(score(0.9, [0.5, 4.0, 1.5, 4.0]).clearly_worse_than(&best));
        assert!(score(1.0, [0.5, 4.0, 3.5, 4.0]).clearly_worse_than(&best));
        assert!(!score(1.0, [0.5, 4.0, 2.5, 4.0]).clearly_worse_than(&best));
    }

    #[test]
    fn balancing_beats_tracking() {
        let reliable = score(1.0, [5.0, 5.0, 5.0, 5.0]);
        let tight_but_falls = score(0.9, [0.1, 0.1, 0.1, 0.1]);
        assert!(reliable.better_than(&tight_but_falls));
        assert!(!tight_but_falls.better_than(&reliable));
        let tighter = score(1.0, [0.5, 3.0, 1.0, 3.0]);
        assert!(tighter.better_than(&reliable));
        assert!(!reliable.better_than(&reliable));
    }
}
