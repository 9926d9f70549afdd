//! The `cartpole` command line: argument structs and dispatch into the library.

pub mod bench_inference;
pub mod bench_pipeline;
pub mod bench_sim;
pub mod bench_train;
pub mod collect;
pub mod config;
pub mod control_cmds;
pub mod device;
pub mod estimator_cmds;
pub mod filter_cmds;
mod log_noise;
pub mod reproduce;
pub mod ros_cmds;
pub mod sim_cmds;

use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "cartpole",
    version,
    about = "Perception-based CartPole control: simulate, collect, train, evaluate, and run the ROS 2 nodes",
    args_override_self = true
)]
pub struct Cli {
    /// TOML file with defaults for the subcommand's flags (a table per subcommand).
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Log filter (tracing's env-filter syntax), e.g. "info" or "cartpole=debug".
    #[arg(long, global = true, default_value = "info")]
    pub log: String,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Step the simulator from a state through a list of actions; one JSON line per step.
    Rollout(sim_cmds::RolloutArgs),
    /// Draw a state as gymnasium's rgb_array frame into a PNG.
    Render(sim_cmds::RenderArgs),
    /// Collect the state-space-balanced estimator dataset.
    Collect(collect::CollectArgs),
    /// Train the CNN-GRU state estimator on a collected dataset.
    TrainEstimator(estimator_cmds::TrainEstimatorArgs),
    /// Estimate states from a recorded sequence of frames; one JSON line per full window.
    Estimate(estimator_cmds::EstimateArgs),
    /// The estimator's RMSE on held-out random-action episodes; JSON and plots.
    EvaluateEstimator(estimator_cmds::EvaluateEstimatorArgs),
    /// Fit the EKF's noise model on held-out episodes (writes filter.json beside the estimator).
    FitFilter(filter_cmds::FitFilterArgs),
    /// Train a DQN agent on the true or the estimated state.
    TrainDqn(control_cmds::TrainDqnArgs),
    /// Evaluate both agents closed loop: the paper's two tables, JSON, plots.
    Evaluate(control_cmds::EvaluateArgs),
    /// The paper end to end: collect, train the estimator and both agents, evaluate.
    Reproduce(reproduce::ReproduceArgs),
    /// The closed loop over ROS 2: camera-sim, estimator and controller nodes over DDS with the
    /// shipped models, a live status line and a summary.
    Launch(crate::ros::launch::LaunchArgs),
    /// Run one ROS 2 node on its own (to mix with rclpy tools or a real camera).
    #[command(subcommand)]
    Node(ros_cmds::NodeCommand),
    /// Benchmarks that print a table.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Frames per second of rendering and preprocessing.
    Sim {
        /// Frames per measurement.
        #[arg(long, default_value_t = 20_000)]
        frames: usize,
    },
    /// The three nodes over DDS at 30 Hz: latency, frames lost, CPU, RSS; lockstep steps/s.
    Pipeline(bench_pipeline::BenchPipelineArgs),
    /// Where an estimator training step spends its time (whole step and per block).
    TrainStep(bench_train::BenchTrainArgs),
    /// Streaming estimator and policy latency per frame (median, p99).
    Estimator {
        /// Estimator model directory; default: the shipped one.
        #[arg(long)]
        model: Option<std::path::PathBuf>,
        #[arg(long, default_value_t = 2_000)]
        frames: usize,
    },
}

/// Subcommand names that may have a table in the config file.
pub const SUBCOMMANDS: &[&str] = &[
    "rollout",
    "render",
    "collect",
    "train-estimator",
    "estimate",
    "evaluate-estimator",
    "fit-filter",
    "train-dqn",
    "evaluate",
    "reproduce",
    "launch",
    "node",
    "bench",
];

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Rollout(a) => sim_cmds::rollout(&a),
        Command::Render(a) => sim_cmds::render(&a),
        Command::Collect(a) => collect::run(&a),
        Command::TrainEstimator(a) => estimator_cmds::train_estimator(&a),
        Command::Estimate(a) => estimator_cmds::estimate(&a),
        Command::EvaluateEstimator(a) => estimator_cmds::evaluate_estimator(&a),
        Command::FitFilter(a) => filter_cmds::fit_filter(&a),
        Command::TrainDqn(a) => control_cmds::train(&a).map(|_| ()),
        Command::Evaluate(a) => control_cmds::evaluate(&a).map(|_| ()),
        Command::Reproduce(a) => reproduce::run(&a),
        Command::Launch(a) => ros_cmds::run_launch(&a),
        Command::Node(n) => ros_cmds::run_node(&n),
        Command::Bench(BenchCommand::Sim { frames }) => bench_sim::run(frames),
        Command::Bench(BenchCommand::Pipeline(a)) => bench_pipeline::run(&a),
        Command::Bench(BenchCommand::TrainStep(a)) => bench_train::run(&a),
        Command::Bench(BenchCommand::Estimator { model, frames }) => bench_inference::run(
            &model.unwrap_or_else(crate::estimator::bundle::shipped_dir),
            frames,
        ),
    }
}

/// RustDDS warns on every datagram above 1500 bytes and ros2-client logs routine discovery at
/// info: unless the filter names them, only their errors show.
fn quiet_dds(filter: &str) -> String {
    if filter.contains("rustdds") || filter.contains("ros2_client") {
        filter.to_string()
    } else {
        format!("{filter},rustdds=error,ros2_client=error")
    }
}

/// Logs to stderr so that stdout stays machine-readable.
pub fn init_tracing(filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .or_else(|_| tracing_subscriber::EnvFilter::try_new(quiet_dds(filter)))
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal: logs piped to files stay greppable.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(fmt)
        .with(log_noise::UnmatchedCountNoise)
        .try_init();
}
