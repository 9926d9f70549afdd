//! The `cartpole` command line: argument structs and dispatch into the library.

pub mod agents;
pub mod bench_codec;
pub mod bench_inference;
pub mod bench_pipeline;
pub mod bench_sim;
mod bench_stages;
pub mod bench_train;
pub mod calibrate;
pub mod collect;
pub mod config;
pub mod device;
pub mod estimation;
pub mod filtering;
mod log_filter;
pub mod nodes;
pub mod reproduce;
pub mod ros_params;
pub mod security;
pub mod simulation;

use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "cartpole",
    version,
    about = "Perception-based CartPole control: simulate, collect, train, evaluate, and run the ROS 2 nodes",
    after_help = "The ROS node commands (launch, record, node ...) also take rcl's arguments after \
                  --ros-args: -r from:=to, -r __ns:=/rig2, -r __node:=name, -p name:=value, \
                  --params-file FILE, --log-level LEVEL (docs/ros.md).",
    args_override_self = true
)]
pub struct Cli {
    /// TOML file with defaults for the subcommand's flags (a table per subcommand).
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Log filter (tracing's env-filter syntax), e.g. "info" or "cartpole=debug".
    #[arg(long, global = true, default_value = "info")]
    pub log: String,
    /// ROS 2 middleware of the nodes: dds, or zenoh (through a Zenoh router, configured as
    /// rmw_zenoh is: ZENOH_CONFIG_OVERRIDE, ZENOH_SESSION_CONFIG_URI). Default:
    /// RMW_IMPLEMENTATION's (rmw_zenoh_cpp is zenoh), else dds.
    #[arg(long, global = true, value_name = "MIDDLEWARE")]
    pub middleware: Option<crate::ros::middleware::Middleware>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Step the simulator from a state through a list of actions; one JSON line per step.
    Rollout(simulation::RolloutArgs),
    /// Draw a state as gymnasium's rgb_array frame into a PNG.
    Render(simulation::RenderArgs),
    /// Collect the state-space-balanced estimator dataset.
    Collect(collect::CollectArgs),
    /// Train the CNN-GRU state estimator on a collected dataset.
    TrainEstimator(estimation::TrainEstimatorArgs),
    /// Find the track's centre and scale in a camera's image from a recording with measured
    /// states; writes them into the camera file.
    Calibrate(calibrate::CalibrateArgs),
    /// Estimate states from frames (PNG files) or a bag; one JSON line per estimate.
    Estimate(estimation::EstimateArgs),
    /// The estimator's RMSE on held-out random-action episodes; JSON and plots.
    EvaluateEstimator(estimation::EvaluateEstimatorArgs),
    /// Fit the EKF's noise model on held-out episodes (writes filter.json beside the estimator).
    FitFilter(filtering::FitFilterArgs),
    /// Train a DQN agent on the true or the estimated state.
    TrainDqn(agents::TrainDqnArgs),
    /// Evaluate both agents closed loop: the paper's two tables, JSON, plots.
    Evaluate(agents::EvaluateArgs),
    /// The paper end to end: collect, train the estimator and both agents, evaluate.
    Reproduce(reproduce::ReproduceArgs),
    /// The closed loop over ROS 2: camera-sim, estimator and controller nodes over DDS with the
    /// shipped models, a live status line and a summary.
    Launch(crate::ros::launch::LaunchArgs),
    /// Record the pipeline's topics into an MCAP bag (what `ros2 bag record` is).
    Record(crate::ros::recorder::RecorderConfig),
    /// Run one ROS 2 node on its own (to mix with rclpy tools or a real camera).
    #[command(subcommand)]
    Node(nodes::NodeCommand),
    /// DDS Security (SROS2): make the keystore the nodes run with.
    #[command(subcommand)]
    Security(security::SecurityCommand),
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
    /// Encode and decode cost and size of compressed camera frames (JPEG, PNG).
    Codec(bench_codec::BenchCodecArgs),
    /// Where an estimator training step spends its time (whole step and per block).
    TrainStep(bench_train::BenchTrainArgs),
    /// Streaming estimator and policy latency per frame (median, p99).
    Estimator(bench_inference::BenchEstimatorArgs),
}

/// Subcommand names that may have a table in the config file.
pub const SUBCOMMANDS: &[&str] = &[
    "rollout",
    "render",
    "collect",
    "train-estimator",
    "calibrate",
    "estimate",
    "evaluate-estimator",
    "fit-filter",
    "train-dqn",
    "evaluate",
    "reproduce",
    "launch",
    "record",
    "node",
    "security",
    "bench",
];

/// The command line as clap should see it, and its `--ros-args`: the ROS sections taken out,
/// `--config`'s table expanded, then the ROS parameters added as flags (in that order of
/// precedence, later winning).
pub fn expand_args(
    args: Vec<std::ffi::OsString>,
) -> anyhow::Result<(Vec<std::ffi::OsString>, crate::ros::ros_args::RosArgs)> {
    use clap::CommandFactory;
    let (args, ros) = crate::ros::ros_args::RosArgs::split(args)?;
    let args = config::expand_config(args, SUBCOMMANDS)?;
    let args = ros_params::apply(args, &ros, &Cli::command(), SUBCOMMANDS)?;
    Ok((args, ros))
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    if matches!(
        cli.command,
        Command::TrainEstimator(_)
            | Command::TrainDqn(_)
            | Command::Reproduce(_)
            | Command::Bench(BenchCommand::TrainStep(_))
    ) {
        crate::heap::keep_freed_memory();
    }
    if matches!(
        cli.command,
        Command::Launch(_) | Command::Record(_) | Command::Node(_)
    ) {
        crate::heap::keep_frame_buffers();
    }
    match cli.command {
        Command::Rollout(a) => simulation::rollout(&a),
        Command::Render(a) => simulation::render(&a),
        Command::Collect(a) => collect::run(&a),
        Command::TrainEstimator(a) => estimation::train_estimator(&a),
        Command::Calibrate(a) => calibrate::run(&a),
        Command::Estimate(a) => estimation::estimate(&a),
        Command::EvaluateEstimator(a) => estimation::evaluate_estimator(&a),
        Command::FitFilter(a) => filtering::fit_filter(&a),
        Command::TrainDqn(a) => agents::train(&a).map(|_| ()),
        Command::Evaluate(a) => agents::evaluate(&a).map(|_| ()),
        Command::Reproduce(a) => reproduce::run(&a),
        Command::Launch(a) => nodes::run_launch(&a),
        Command::Security(c) => security::run(&c),
        Command::Record(a) => nodes::run_record(&a),
        Command::Node(n) => nodes::run_node(&n),
        Command::Bench(BenchCommand::Sim { frames }) => bench_sim::run(frames),
        Command::Bench(BenchCommand::Pipeline(a)) => bench_pipeline::run(&a),
        Command::Bench(BenchCommand::TrainStep(a)) => bench_train::run(&a),
        Command::Bench(BenchCommand::Codec(a)) => bench_codec::run(&a),
        Command::Bench(BenchCommand::Estimator(args)) => bench_inference::run(&args),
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
/// Logs to stderr (unless `stdout_logs` is off: `--ros-args --disable-stdout-logs`), and
/// warnings and errors to `/rosout`.
pub fn init_tracing(filter: &str, stdout_logs: bool) {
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
        .with(stdout_logs.then_some(fmt))
        .with(log_filter::KnownDdsNoise)
        // Warnings and errors of a node also go to /rosout, where ROS tools look for them.
        .with(crate::ros::rosout::RosoutLayer)
        .try_init();
}
