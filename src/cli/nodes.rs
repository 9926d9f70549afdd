//! `cartpole launch` and `cartpole node camera-sim|estimator|controller`.

use anyhow::{Context, Result};
use clap::Subcommand;
use tokio::sync::watch;

use crate::control::policy::GreedyPolicy;
use crate::model_io::{Shipped, resolve};
use crate::ros::camera_sim::{self, CameraSimConfig};
use crate::ros::controller_node::{self, ControllerNodeConfig};
use crate::ros::estimator_node::{self, EstimatorNodeConfig};
use crate::ros::launch::{LaunchArgs, launch};

#[derive(Subcommand, Debug)]
pub enum NodeCommand {
    /// Simulated camera: steps CartPole, publishes images, true state and applied actions.
    CameraSim(CameraSimConfig),
    /// Images + applied actions in, estimated state out.
    Estimator(EstimatorNodeConfig),
    /// Estimated state in, DQN command out.
    Controller(ControllerNodeConfig),
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")
}

pub fn run_launch(args: &LaunchArgs) -> Result<()> {
    runtime()?.block_on(launch(args)).map(|_| ())
}

/// Runs one node until Ctrl-C (or, for the sim, `--episodes`), then prints its report as JSON.
pub fn run_node(cmd: &NodeCommand) -> Result<()> {
    let rt = runtime()?;
    rt.block_on(async {
        let (stop_tx, stop_rx) = watch::channel(false);
        tokio::spawn(async move {
            if tokio::signal::ctrl_c().await.is_ok() {
                tracing::info!("Ctrl-C: stopping");
                let _ = stop_tx.send(true);
            }
        });
        let json = match cmd {
            NodeCommand::CameraSim(cfg) => {
                let mut r = camera_sim::run(cfg.clone(), stop_rx, None).await?;
                r.episodes.clear();
                serde_json::to_string_pretty(&r)?
            }
            NodeCommand::Estimator(cfg) => {
                let path = resolve(cfg.model.as_deref(), Shipped::Estimator);
                let perception =
                    crate::perception::load(&path, cfg.filter_kind(), cfg.filter_noise.as_deref())?;
                let report = estimator_node::run(cfg.clone(), perception, stop_rx, None).await?;
                serde_json::to_string_pretty(&report)?
            }
            NodeCommand::Controller(cfg) => {
                let policy = GreedyPolicy::load(&cfg.agent_dir())?;
                serde_json::to_string_pretty(
                    &controller_node::run(cfg.clone(), policy, stop_rx, None).await?,
                )?
            }
        };
        println!("{json}");
        Ok(())
    })
}
