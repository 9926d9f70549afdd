//! `cartpole launch`, `cartpole record` and `cartpole node camera-sim|estimator|controller|
//! replay|foxglove-bridge`.

use anyhow::{Context, Result};
use clap::Subcommand;
use tokio::sync::watch;

use crate::control::policy::GreedyPolicy;
use crate::model_io::{Shipped, resolve};
use crate::ros::camera_sim::{self, CameraSimConfig};
use crate::ros::controller_node::{self, ControllerNodeConfig};
use crate::ros::estimator_node::{self, EstimatorNodeConfig};
use crate::ros::foxglove_bridge::{self, FoxgloveBridgeConfig};
use crate::ros::keystore;
use crate::ros::launch::{LaunchArgs, launch};
use crate::ros::recorder::{self, RecorderConfig};
use crate::ros::replay::{self, ReplayConfig};
use crate::ros::security;

#[derive(Subcommand, Debug)]
pub enum NodeCommand {
    /// Simulated camera: steps CartPole, publishes images, true state and applied actions.
    CameraSim(CameraSimConfig),
    /// Images + applied actions in, estimated state out.
    Estimator(EstimatorNodeConfig),
    /// Estimated state in, DQN command out.
    Controller(ControllerNodeConfig),
    /// Publish a bag's camera and actuator topics with their recorded timing.
    Replay(ReplayConfig),
    /// Foxglove WebSocket live view of the pipeline's topics.
    FoxgloveBridge(FoxgloveBridgeConfig),
    /// A Zenoh router (what zenohd is) for nodes on `--middleware zenoh`.
    #[cfg(feature = "zenoh")]
    ZenohRouter(crate::ros::zenoh_router::ZenohRouterConfig),
}

/// Runs `work` on a fresh runtime, then gives its tasks at most `SHUTDOWN_GRACE` to end.
///
/// RustDDS 0.15.1 can deadlock a participant: its discovery thread blocks on a full channel to
/// the participant's event loop while it holds the discovery database's read lock, a thread
/// creating an endpoint waits for the write lock, and the event loop, waiting for a read lock
/// behind that writer, never drains the channel (seen once here, with gdb, in a launch started
/// beside an rclpy participant). Dropping that participant's endpoints at shutdown then blocks
/// for ever; with the grace the process exits with its error instead of hanging.
fn block_on<T>(work: impl std::future::Future<Output = Result<T>>) -> Result<T> {
    const SHUTDOWN_GRACE: std::time::Duration = std::time::Duration::from_secs(5);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    let out = rt.block_on(work);
    rt.shutdown_timeout(SHUTDOWN_GRACE);
    out
}

pub fn run_launch(args: &LaunchArgs) -> Result<()> {
    // Kept until the launch ends: a keystore made for this run only.
    let _keystore = if args.secure {
        let (dir, temp) = match &args.keystore {
            Some(dir) => (dir.clone(), None),
            None => {
                let temp = tempfile::Builder::new()
                    .prefix("cartpole-keystore-")
                    .tempdir()?;
                let dir = temp.path().join("keystore");
                // The enclaves and topics under the namespace the launch's nodes run in.
                let namespace = crate::ros::ros_args::installed()
                    .identity("camera_sim")?
                    .namespace;
                keystore::create(&dir, &keystore::pipeline_policies(&namespace)?)?;
                tracing::info!("--secure: a new keystore in {}", dir.display());
                (dir, Some(temp))
            }
        };
        security::install(security::Settings::enforced(&dir))?;
        temp
    } else {
        None
    };
    block_on(launch(args)).map(|_| ())
}

/// Stops on Ctrl-C or SIGTERM (what `docker stop` and process managers send).
fn stop_on_signal(stop_tx: watch::Sender<bool>) {
    tokio::spawn(async move {
        let signal = crate::ros::context::stop_requested().await;
        tracing::info!("{signal}: stopping");
        let _ = stop_tx.send(true);
    });
}

/// `cartpole record`: records until Ctrl-C, SIGTERM or `--duration`, then prints its report.
pub fn run_record(cfg: &RecorderConfig) -> Result<()> {
    block_on(async {
        let (stop_tx, stop_rx) = watch::channel(false);
        stop_on_signal(stop_tx);
        let report = recorder::run(cfg.clone(), stop_rx, None).await?;
        eprintln!(
            "{:<40} {:<36} {:>8} {:>10}",
            "topic", "type", "messages", "MB"
        );
        for (topic, c) in &report.topics {
            eprintln!(
                "{topic:<40} {:<36} {:>8} {:>10.2}",
                c.ty,
                c.messages,
                c.bytes as f64 / 1e6
            );
        }
        println!("{}", serde_json::to_string_pretty(&report)?);
        Ok(())
    })
}

/// Runs one node until Ctrl-C (or, for the sim, `--episodes`), then prints its report as JSON.
pub fn run_node(cmd: &NodeCommand) -> Result<()> {
    block_on(async {
        let (stop_tx, stop_rx) = watch::channel(false);
        stop_on_signal(stop_tx);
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
            NodeCommand::Replay(cfg) => {
                serde_json::to_string_pretty(&replay::run(cfg.clone(), stop_rx, None).await?)?
            }
            NodeCommand::FoxgloveBridge(cfg) => serde_json::to_string_pretty(
                &foxglove_bridge::run(cfg.clone(), stop_rx, None).await?,
            )?,
            #[cfg(feature = "zenoh")]
            NodeCommand::ZenohRouter(cfg) => serde_json::to_string_pretty(
                &crate::ros::zenoh_router::run(cfg.clone(), stop_rx).await?,
            )?,
        };
        println!("{json}");
        Ok(())
    })
}
