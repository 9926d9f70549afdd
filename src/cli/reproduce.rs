//! `cartpole reproduce [--quick]`: the paper end to end with one command: collect, train the
//! estimator, train both agents, evaluate, print both tables.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use super::agents::{EvaluateArgs, ObservationKind, TrainDqnArgs};
use super::collect::CollectArgs;
use super::device::DeviceKind;
use super::estimation::TrainEstimatorArgs;
use crate::control::dqn::DqnConfig;
use crate::estimator::model::EstimateTarget;
use crate::estimator::train::TrainConfig;
use crate::sim::ResetRanges;

#[derive(Args, Debug)]
pub struct ReproduceArgs {
    /// A small version that finishes in a few minutes (for CI and a first look).
    #[arg(long)]
    pub quick: bool,
    /// Where everything goes.
    #[arg(long, default_value = "runs/reproduce")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_enum, default_value = "flex")]
    pub device: DeviceKind,
    /// What the estimator learns: `current` (the newest frame's own state, as shipped) or
    /// `next` (the paper's timing, one step past the newest frame).
    #[arg(long, value_enum, default_value = "current")]
    pub target: EstimateTarget,
}

pub fn run(args: &ReproduceArgs) -> Result<()> {
    let q = args.quick;
    let data = args.out.join("dataset");
    let samples = if q { 3_000 } else { 200_000 };
    super::collect::run(&CollectArgs {
        samples,
        seed: args.seed,
        bins: 5,
        bin_cap: if q { 200 } else { 4000 },
        x_range: (-2.4, 2.4),
        x_dot_range: (-3.0, 3.0),
        theta_range: (-0.209, 0.209),
        theta_dot_range: (-3.0, 3.0),
        targeted_fraction: 0.4,
        targeted_ranges: ResetRanges::TARGETED,
        render: crate::sim::camera::RenderPath::Direct64,
        camera_randomize: None,
        calibrated_share: 0.0,
        policy: None,
        epsilon: 0.0,
        from_bag: None,
        image_topic: None,
        action_topic: None,
        state_topic: None,
        camera: None,
        state_tolerance_ms: 20.0,
        out: data.clone(),
        quiet: q,
    })?;
    let estimator_dir = args.out.join("estimator");
    super::estimation::train_estimator(&TrainEstimatorArgs {
        train: TrainConfig {
            dataset: data,
            run_dir: args.out.join("estimator_run"),
            max_windows: if q { 4_800 } else { 500_000 },
            eval_every: if q { 1_600 } else { 20_000 },
            val_windows: if q { 300 } else { 4_000 },
            seed: args.seed,
            target: Some(args.target),
            quiet: q,
            ..TrainConfig::default()
        },
        out: Some(estimator_dir.clone()),
        device: args.device,
    })?;
    let dqn = DqnConfig {
        total_steps: if q { 3_000 } else { 100_000 },
        seed: args.seed,
        ..DqnConfig::default()
    };
    let mut agents = Vec::new();
    for observation in [ObservationKind::Full, ObservationKind::Estimated] {
        agents.push(super::agents::train(&TrainDqnArgs {
            observation,
            estimator: Some(estimator_dir.clone()),
            filter: crate::filter::FilterKind::None,
            filter_noise: None,
            dqn: dqn.clone(),
            run_dir: Some(args.out.join(format!("dqn_{observation:?}").to_lowercase())),
            device: args.device,
            quiet: q,
            resume: false,
        })?);
    }
    super::agents::evaluate(&EvaluateArgs {
        episodes: if q { 5 } else { 100 },
        seed: args.seed,
        full_state_agent: Some(agents[0].clone()),
        estimated_state_agent: Some(agents[1].clone()),
        estimator: Some(estimator_dir),
        json: Some(args.out.join("evaluation.json")),
        trajectories: Some(args.out.join("trajectories.csv")),
        plots: args.out.join("plots"),
        filter: crate::filter::FilterKind::None,
        filter_noise: None,
        filtered_state_agent: None,
        no_filtered_agent: true,
        corruption: Default::default(),
        camera: None,
        flatten_wall: true,
    })?;
    Ok(())
}
