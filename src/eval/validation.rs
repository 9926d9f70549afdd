//! Greedy evaluation on held-out episodes during training: the validator that plays a
//! checkpoint's policy, scores it, and keeps the best ones (training calls it through
//! [`crate::control::checkpoint::Checkpoints`]).

use super::report::summarise;
use super::rollout::play_episode_range;
use crate::control::checkpoint::{Checkpoints, ValidationConfig, ValidationScore, worst_mae_ratio};
use std::path::Path;

use anyhow::{Context, Result};
use burn::prelude::Device;

use crate::control::policy::{GreedyPolicy, load_net, save_agent};
use crate::control::qnet::QNet;
use crate::perception::closed_loop::Observer;
use crate::sim::episode::EpisodeRecord;

fn score_of(step: usize, observation: &str, ts: &[EpisodeRecord]) -> ValidationScore {
    let report = summarise(observation, ts);
    let mae_pct = report.mae_pct.to_array();
    ValidationScore {
        step,
        episodes: ts.len(),
        success_rate: report.success_rate,
        mean_length: report.mean_length,
        mae_pct,
        worst_mae_ratio: worst_mae_ratio(&mae_pct),
    }
}

/// Runs the evaluations and remembers the best networks.
pub struct Validator {
    cfg: ValidationConfig,
    /// Its own observer (estimator ring, filter): training's is mid-episode when this runs.
    observer: Option<Observer>,
    history: Vec<ValidationScore>,
    /// The best `eval_keep` checkpoints, best first.
    best: Vec<(ValidationScore, QNet)>,
}

impl Validator {
    pub fn new(cfg: ValidationConfig, observer: Observer) -> Self {
        Self {
            cfg,
            observer: Some(observer),
            history: Vec::new(),
            best: Vec::new(),
        }
    }

    /// Every score in order, and the best checkpoints, best first.
    pub fn finish(self) -> (Vec<ValidationScore>, Vec<(ValidationScore, QNet)>) {
        (self.history, self.best)
    }
}

impl Checkpoints for Validator {
    fn due(&self, step: usize) -> bool {
        self.cfg.eval_every > 0
            && self.cfg.eval_episodes > 0
            && step.is_multiple_of(self.cfg.eval_every)
    }

    /// Evaluates `net` (greedy) on the validation episodes; returns the score and whether it is
    /// the best so far.
    fn judge(&mut self, step: usize, net: &QNet) -> (ValidationScore, bool) {
        let policy = GreedyPolicy::from_net(net);
        let observer = self
            .observer
            .take()
            .expect("the observer is put back after each run");
        let name = observer.name();
        let (n, seed) = (self.cfg.eval_episodes, self.cfg.eval_seed);
        let screen = self.cfg.eval_screen.min(n);
        let (mut ts, mut observer) = play_episode_range(&policy, observer, seed, 0..screen);
        let screened = score_of(step, name, &ts);
        let dropped = screen > 0
            && screen < n
            && self
                .best
                .first()
                .is_some_and(|(b, _)| screened.clearly_worse_than(b));
        if !dropped {
            let (rest, back) = play_episode_range(&policy, observer, seed, screen..n);
            ts.extend(rest);
            observer = back;
        }
        self.observer = Some(observer);
        let score = score_of(step, name, &ts);
        self.history.push(score);
        let rank = (!dropped).then(|| rank_among(&self.best, &score));
        if let Some(rank) = rank.filter(|&r| r < usize::from(self.cfg.eval_keep)) {
            self.best.insert(rank, (score, net.clone()));
            self.best.truncate(self.cfg.eval_keep.into());
        }
        (score, rank == Some(0))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir)?;
        let kept: Vec<&ValidationScore> = self.best.iter().map(|(s, _)| s).collect();
        let json = serde_json::json!({"history": self.history, "kept": kept});
        crate::atomic_file::write(dir.join(SCORES), serde_json::to_string_pretty(&json)?)?;
        for (i, (_, net)) in self.best.iter().enumerate() {
            save_agent(net, &dir.join(format!("kept_{}", i + 1)))?;
        }
        Ok(())
    }

    fn load(&mut self, dir: &Path, device: &Device) -> Result<()> {
        #[derive(serde::Deserialize)]
        struct Saved {
            history: Vec<ValidationScore>,
            kept: Vec<ValidationScore>,
        }
        let path = dir.join(SCORES);
        let saved: Saved = serde_json::from_str(
            &std::fs::read_to_string(&path)
                .with_context(|| format!("cannot read {}", path.display()))?,
        )
        .with_context(|| format!("{} is not a validation record", path.display()))?;
        self.history = saved.history;
        self.best = saved
            .kept
            .into_iter()
            .enumerate()
            .map(|(i, score)| {
                Ok((
                    score,
                    load_net(&dir.join(format!("kept_{}", i + 1)), device)?,
                ))
            })
            .collect::<Result<_>>()?;
        Ok(())
    }
}

/// The scores inside a training checkpoint's validation directory.
const SCORES: &str = "scores.json";

/// Where `score` goes among `kept` (best first): after every one it does not beat, so a tie
/// keeps the earlier checkpoint ahead.
fn rank_among(kept: &[(ValidationScore, QNet)], score: &ValidationScore) -> usize {
    kept.iter()
        .position(|(k, _)| score.better_than(k))
        .unwrap_or(kept.len())
}
