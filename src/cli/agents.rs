//! `cartpole train-dqn` and `cartpole evaluate`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};

use super::device::{DeviceKind, device};
use crate::control::checkpoint::Checkpoints;
use crate::control::dqn::{DqnConfig, train_dqn};
use crate::control::dqn_checkpoint::RunFiles;
use crate::control::policy::{GreedyPolicy, save_agent};
use crate::eval::report::{
    Agents, EvaluationReport, estimator_report, evaluate_agent, paper_json, plot_trajectory, table,
};
use crate::eval::training_plots::{plot_returns, write_episodes_csv, write_validation_csv};
use crate::eval::validation::Validator;
use crate::model_io::{Shipped, resolve};
use crate::perception::closed_loop::Observer;
use crate::perception::{load_estimator, load_filter};
use crate::sim::corruption::{CorruptionArgs, FrameCorruption};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Serialize)]
pub enum ObservationKind {
    /// The simulator's true state (the full-state agent).
    #[value(name = "full", alias = "true")]
    Full,
    /// The estimator's output on rendered frames, nothing else.
    Estimated,
}

impl ObservationKind {
    fn name(self) -> &'static str {
        match self {
            ObservationKind::Full => "full",
            ObservationKind::Estimated => "estimated",
        }
    }
}

#[derive(Args, Debug)]
pub struct TrainDqnArgs {
    /// What the agent sees.
    #[arg(long, value_enum)]
    pub observation: ObservationKind,
    /// Estimator model directory (for `--observation estimated`); default: the shipped one.
    #[arg(long)]
    pub estimator: Option<PathBuf>,
    /// Filter between the estimator and the agent (with `--observation estimated`).
    #[arg(long, value_enum, default_value = "none")]
    pub filter: crate::filter::FilterKind,
    /// The EKF's noise model; default: `filter.json` beside the estimator.
    #[arg(long)]
    pub filter_noise: Option<PathBuf>,
    #[command(flatten)]
    pub dqn: DqnConfig,
    /// Run directory (episode CSV, reward plot, the model in `model/`).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "flex")]
    pub device: DeviceKind,
    #[arg(long)]
    pub quiet: bool,
    /// Continue the run in `--run-dir` from its last training checkpoint (`RUN/checkpoint`,
    /// written every `--checkpoint-every` steps), exactly as if it had never stopped; the
    /// settings must be the run's own.
    #[arg(long)]
    pub resume: bool,
}

pub fn train(args: &TrainDqnArgs) -> Result<PathBuf> {
    let dev = device(args.device)?;
    let run_dir = args
        .run_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/dqn_{}_state", args.observation.name())));
    std::fs::create_dir_all(&run_dir)
        .with_context(|| format!("cannot create {}", run_dir.display()))?;
    let mut validator = (args.dqn.validation.eval_every > 0)
        .then(|| observer_for(args).map(|o| Validator::new(args.dqn.validation.clone(), o)))
        .transpose()?;
    let run = RunFiles {
        dir: run_dir.join("checkpoint"),
        resume: args.resume,
        stop_after: None,
    };
    let out = train_dqn(
        &args.dqn,
        observer_for(args)?,
        validator.as_mut().map(|v| v as &mut dyn Checkpoints),
        &dev,
        !args.quiet,
        Some(&run),
    )?;
    let (validation, best) = validator.map(Validator::finish).unwrap_or_default();
    write_episodes_csv(&run_dir.join("episodes.csv"), &out.episodes)?;
    // `model/` is what `evaluate` and the nodes take: the best validated checkpoint when there
    // is one, else the last weights; the last weights are kept beside it either way. With
    // `--eval-keep K` the runners-up go to `model_2/` .. `model_K/`.
    let model_dir = run_dir.join("model");
    let final_dir = run_dir.join("final_model");
    save_agent(&out.model, &final_dir)?;
    save_agent(best.first().map_or(&out.model, |(_, m)| m), &model_dir)?;
    for (i, (_, net)) in best.iter().enumerate().skip(1) {
        save_agent(net, &run_dir.join(format!("model_{}", i + 1)))?;
    }
    remove_stale_runners_up(&run_dir, best.len())?;
    write_validation_csv(&run_dir.join("validation.csv"), &validation)?;
    let title = format!(
        "DQN on the {} state ({} steps)",
        args.observation.name(),
        args.dqn.total_steps
    );
    plot_returns(
        &run_dir.join("rewards.png"),
        &out.episodes,
        &validation,
        &title,
    )?;
    let last: Vec<_> = out.episodes.iter().rev().take(20).collect();
    let mean_len = last.iter().map(|e| e.length as f64).sum::<f64>() / last.len().max(1) as f64;
    let report = serde_json::json!({
        "observation": args.observation,
        "filter": args.filter,
        "config": args.dqn,
        "episodes": out.episodes.len(),
        "seconds": out.seconds,
        "validation_seconds": out.validation_seconds,
        "steps_per_s": out.steps_per_s,
        "mean_length_last_20_episodes": mean_len,
        "model": match best.first() {
            Some((score, _)) => serde_json::json!({"checkpoint": "best validated", "validation": score}),
            None => serde_json::json!({"checkpoint": "final"}),
        },
        "runners_up": best.iter().skip(1).map(|(score, _)| score).collect::<Vec<_>>(),
    });
    crate::atomic_file::write(
        run_dir.join("training_report.json"),
        serde_json::to_string_pretty(&report)? + "\n",
    )?;
    println!(
        "trained {} steps in {:.1} s ({:.0} steps/s without validation), {} episodes, mean length of the last 20: {mean_len:.1}",
        args.dqn.total_steps,
        out.seconds,
        out.steps_per_s,
        out.episodes.len(),
    );
    match best.first() {
        Some((s, _)) => println!(
            "model in {}: the checkpoint at step {} (validation: {:.0} % balanced, MAE % {:.2} / {:.2} / {:.2} / {:.2}, worst ratio to the paper's full-state agent {:.2}); last weights in {}",
            model_dir.display(),
            s.step,
            s.success_rate * 100.0,
            s.mae_pct[0],
            s.mae_pct[1],
            s.mae_pct[2],
            s.mae_pct[3],
            s.worst_mae_ratio,
            final_dir.display()
        ),
        None => println!("model in {} (the last weights)", model_dir.display()),
    }
    Ok(model_dir)
}

/// Removes `model_K/` with K over `kept` that an earlier run in the same directory left, so every
/// runner-up there belongs to this run.
fn remove_stale_runners_up(run_dir: &Path, kept: usize) -> Result<()> {
    for entry in std::fs::read_dir(run_dir)? {
        let path = entry?.path();
        let rank = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("model_"))
            .and_then(|k| k.parse::<usize>().ok());
        if rank.is_some_and(|k| k > kept) && path.is_dir() {
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("cannot remove {}", path.display()))?;
        }
    }
    Ok(())
}

/// What the agent sees: a fresh observer each call (training and validation need their own).
fn observer_for(args: &TrainDqnArgs) -> Result<Observer> {
    Ok(match args.observation {
        ObservationKind::Full => Observer::TrueState,
        ObservationKind::Estimated => {
            let dir = resolve(args.estimator.as_deref(), Shipped::Estimator);
            let filter = load_filter(args.filter, args.filter_noise.as_deref(), &dir)?;
            Observer::estimated(load_estimator(&dir)?).with_filter(filter)
        }
    })
}

#[derive(Args, Debug)]
pub struct EvaluateArgs {
    /// Seeded episodes per agent.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Picks the episodes; the same seed gives the same numbers.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Full-state agent; default: the shipped one.
    #[arg(long)]
    pub full_state_agent: Option<PathBuf>,
    /// Estimated-state agent; default: the shipped one.
    #[arg(long)]
    pub estimated_state_agent: Option<PathBuf>,
    /// Estimator; default: the shipped one.
    #[arg(long)]
    pub estimator: Option<PathBuf>,
    /// Write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write every step of every episode here as CSV (true state, observation, estimate,
    /// action; one `agent` column per agent).
    #[arg(long)]
    pub trajectories: Option<PathBuf>,
    /// Directory for trajectory PNGs.
    #[arg(long, default_value = "runs/evaluate")]
    pub plots: PathBuf,
    /// Filter over the estimate the estimated-state agent acts on.
    #[arg(long, value_enum, default_value = "none")]
    pub filter: crate::filter::FilterKind,
    /// The EKF's noise model; default: `filter.json` beside the estimator.
    #[arg(long)]
    pub filter_noise: Option<PathBuf>,
    /// Agent trained on EKF-filtered estimates, evaluated with the EKF; default: the shipped
    /// one if there is one.
    #[arg(long)]
    pub filtered_state_agent: Option<PathBuf>,
    /// Skip the agent trained on filtered estimates.
    #[arg(long)]
    pub no_filtered_agent: bool,
    #[command(flatten)]
    pub corruption: CorruptionArgs,
    /// Look through this camera (`docs/cameras.md`): frames render at 600x400 through it; with
    /// a `[calibration]` (`cartpole calibrate`) the estimator cuts them through its window.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// With `--camera`: the wall behind the cart is learnt from the first 10 s of frames and
    /// replaced by the white wall the estimator reads best, as the estimator node does
    /// (docs/cameras.md); false keeps it as the camera sees it.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub flatten_wall: bool,
}

/// The estimated-state observer with the asked filter, camera and camera corruption.
fn estimated_observer(
    estimator: &std::path::Path,
    filter: Option<crate::filter::Ekf>,
    args: &EvaluateArgs,
) -> Result<Observer> {
    let est = load_estimator(estimator)?;
    let (corruption, seed) = (args.corruption, args.seed);
    let c = (!corruption.is_clean()).then(|| FrameCorruption::new(corruption, seed));
    let (camera, window) =
        crate::perception::calibration::simulated_camera(args.camera.as_deref())?.unzip();
    Ok(Observer::estimated(est)
        .with_filter(filter)
        .with_corruption(c)
        .with_camera(camera, window.flatten(), args.flatten_wall, seed))
}

pub fn evaluate(args: &EvaluateArgs) -> Result<EvaluationReport> {
    let full = GreedyPolicy::load(&resolve(
        args.full_state_agent.as_deref(),
        Shipped::FullStateAgent,
    ))?;
    let est_agent = GreedyPolicy::load(&resolve(
        args.estimated_state_agent.as_deref(),
        Shipped::EstimatedStateAgent,
    ))?;
    args.corruption.validate()?;
    let est_dir = resolve(args.estimator.as_deref(), Shipped::Estimator);
    let filter = load_filter(args.filter, args.filter_noise.as_deref(), &est_dir)?;
    let (full_report, full_ts) =
        evaluate_agent(&full, Observer::TrueState, args.seed, args.episodes);
    let observer = estimated_observer(&est_dir, filter, args)?;
    let (est_report, est_ts) = evaluate_agent(&est_agent, observer, args.seed, args.episodes);
    let filtered_dir = args
        .filtered_state_agent
        .clone()
        .or_else(|| {
            Some(Shipped::FilteredStateAgent.dir())
                .filter(|d| d.join(crate::model_io::WEIGHTS_FILE).exists())
        })
        .filter(|_| !args.no_filtered_agent);
    let filtered = match filtered_dir {
        Some(dir) => {
            let agent = GreedyPolicy::load(&dir)?;
            let ekf = load_filter(
                crate::filter::FilterKind::Ekf,
                args.filter_noise.as_deref(),
                &est_dir,
            )?;
            let observer = estimated_observer(&est_dir, ekf, args)?;
            let (mut r, ts) = evaluate_agent(&agent, observer, args.seed, args.episodes);
            r.observation = "ekf-filtered".into();
            Some((r, ts))
        }
        None => None,
    };
    let report = EvaluationReport {
        seed: args.seed,
        episodes: args.episodes,
        filter: args.filter,
        corruption: args.corruption,
        camera: args.camera.clone(),
        estimator: estimator_report(&est_ts),
        agents: Agents {
            full_state: full_report,
            estimated_state: est_report,
            filtered_state: filtered.as_ref().map(|(r, _)| r.clone()),
        },
        paper: paper_json(),
    };
    print!("{}", table(&report));
    std::fs::create_dir_all(&args.plots)
        .with_context(|| format!("cannot create {}", args.plots.display()))?;
    if let (Some(f), Some(e)) = (full_ts.first(), est_ts.first()) {
        plot_trajectory(
            &args.plots.join("full_state_episode0.png"),
            f,
            "Full-state agent, episode 0",
        )?;
        plot_trajectory(
            &args.plots.join("estimated_state_episode0.png"),
            e,
            "Estimated-state agent, episode 0 (true vs estimate)",
        )?;
        if let Some(t) = filtered.as_ref().and_then(|(_, ts)| ts.first()) {
            plot_trajectory(
                &args.plots.join("filtered_state_episode0.png"),
                t,
                "Agent on the EKF-filtered estimate, episode 0 (true vs filtered)",
            )?;
        }
        println!("trajectory plots in {}", args.plots.display());
    }
    if let Some(path) = &args.trajectories {
        let mut runs: Vec<(&str, &[crate::sim::episode::EpisodeRecord])> =
            vec![("full_state", &full_ts), ("estimated_state", &est_ts)];
        if let Some((_, ts)) = &filtered {
            runs.push(("filtered_state", ts));
        }
        crate::eval::export::write_trajectories_csv(path, &runs)?;
    }
    if let Some(path) = &args.json {
        crate::atomic_file::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_runners_up_beyond_the_kept_ones_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["model", "model_2", "model_3", "model_12", "final_model"] {
            std::fs::create_dir(dir.path().join(name)).unwrap();
        }
        std::fs::write(dir.path().join("model_9"), "a file, not a checkpoint").unwrap();
        remove_stale_runners_up(dir.path(), 2).unwrap();
        let mut left: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        left.sort();
        assert_eq!(left, ["final_model", "model", "model_2", "model_9"]);
    }
}
