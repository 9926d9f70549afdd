//! `cartpole launch`: the three nodes over real DDS (a participant each, in one process) with
//! the shipped models, a monitor participant for the live status line, and a final summary.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context as _, Result, anyhow};
use serde::Serialize;
use tokio::sync::{oneshot, watch};

use super::camera_sim::{self, CameraSimConfig, CameraSimReport};
use super::context::{ImageTransport, topics};
use super::controller_node::{self, ControllerNodeConfig, ControllerNodeReport};
use super::diagnostics::InputRate;
use super::estimator_node::{self, EstimatorNodeConfig, EstimatorNodeReport};
use super::follow::Rig;
use super::foxglove_bridge::{self, FoxgloveBridgeConfig, FoxgloveBridgeReport};
use super::guard::WireGuard;
use super::monitor::{self, Snapshot};
use super::qos::ReliabilityKind;
use super::recorder::{self, RecorderConfig, RecorderReport};
use super::stats::LatencySummary;
use crate::control::policy::GreedyPolicy;
use crate::filter::FilterKind;
use crate::metrics::MaeAccumulator;
use crate::model_io::{Shipped, resolve};
use crate::perception::{Perception, filter_for, shipped_agent_for};
use crate::sim::MAX_EPISODE_STEPS;

#[derive(clap::Args, Debug, Clone, Serialize, serde::Deserialize)]
pub struct LaunchArgs {
    /// Episodes to play (0: until Ctrl-C).
    #[arg(long, default_value_t = 3)]
    pub episodes: usize,
    /// Run seed (episode i starts as in `cartpole evaluate --seed S`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Camera frames per second.
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
    #[arg(long, default_value_t = 600)]
    pub width: usize,
    #[arg(long, default_value_t = 400)]
    pub height: usize,
    /// Wait for each step's command instead of ticking: reproduces `cartpole evaluate` exactly.
    #[arg(long)]
    pub lockstep: bool,
    /// ROS time from the sim (rcl's `use_sim_time`): with `--lockstep`, the camera stamps with
    /// its simulated clock (0.02 s a step) and every node reads `/clock`.
    #[arg(long, requires = "lockstep")]
    #[serde(default)]
    pub use_sim_time: bool,
    /// Estimator model directory; default: the shipped one.
    #[arg(long)]
    pub estimator: Option<PathBuf>,
    /// DQN agent directory; default: the shipped agent for the loop (on the EKF-filtered
    /// estimate; with `--paper`, on the raw estimate).
    #[arg(long)]
    pub agent: Option<PathBuf>,
    /// The paper's configuration: the agent trained on the raw estimate acts on it, no filter.
    #[arg(long, conflicts_with = "filter")]
    #[serde(default)]
    pub paper: bool,
    /// Write the summary as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Include every episode's states and actions in the JSON.
    #[arg(long)]
    pub trajectories: bool,
    /// No live status line.
    #[arg(long)]
    pub quiet: bool,
    /// Filter in the estimator node: `ekf` (the default loop; it publishes the covariance too)
    /// or `none` (the raw estimate; give `--agent` one trained on it, or use `--paper`).
    #[arg(long, value_enum, default_value = "ekf")]
    pub filter: FilterKind,
    /// The EKF's noise model; default: `filter.json` beside the estimator.
    #[arg(long)]
    pub filter_noise: Option<PathBuf>,
    /// Seconds to wait for the nodes to discover each other.
    #[arg(long, default_value_t = 30.0)]
    pub discovery_timeout: f64,
    /// Record every `/cartpole` topic into this bag: `RUN.mcap` (one MCAP file) or a rosbag2
    /// directory (any other name).
    #[arg(long, value_name = "RUN.mcap|DIR")]
    #[serde(default)]
    pub record: Option<PathBuf>,
    /// Serve a Foxglove live view (WebSocket) on this address (default 127.0.0.1:8765).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    #[serde(default)]
    pub foxglove: Option<std::net::SocketAddr>,
    /// How the camera sends frames: `raw` or `compressed` (image_transport's names).
    #[arg(long, value_enum, default_value = "raw")]
    #[serde(default)]
    pub image_transport: ImageTransport,
    /// The camera the sim looks through (TOML; docs/cameras.md); with a `[calibration]`, the
    /// estimator cuts its frames through the calibrated window.
    #[arg(long)]
    #[serde(default)]
    pub camera: Option<PathBuf>,
    /// How the estimator reads the frames: `best-effort` (the default: the sim keeps only its
    /// last 8 frames; in lockstep a lost frame is sent again) or `reliable` (a lost fragment is
    /// repaired, and the sim keeps every acknowledged frame for 6 s: 130 MB at 600x400 and
    /// 30 Hz, up to 1.5 GB in lockstep; docs/ros.md).
    #[arg(long, value_enum, default_value = "best-effort")]
    #[serde(default = "default_image_reliability")]
    pub image_reliability: ReliabilityKind,
    /// JPEG quality of compressed frames.
    #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
    #[serde(default = "default_quality")]
    pub jpeg_quality: u8,
    /// The controller acts on the true state (`/cartpole/true_state`, the full-state agent
    /// unless `--agent`), as a rig driven from its encoders: a recording whose episodes run
    /// whatever the camera, for `collect --from-bag` (docs/own_camera.md). The estimator still
    /// runs and is scored.
    #[arg(long, conflicts_with = "paper")]
    #[serde(default)]
    pub drive_on_true_state: bool,
    /// DDS Security (SROS2): each node opens its participant with its own enclave's keys and
    /// may publish only its own topics; only authenticated participants join, and data is
    /// encrypted. Uses `--keystore`, else a new keystore in a temporary directory.
    #[arg(long)]
    #[serde(default)]
    pub secure: bool,
    /// The keystore `--secure` runs with (`cartpole security create-keystore DIR`).
    #[arg(long, requires = "secure")]
    #[serde(default)]
    pub keystore: Option<PathBuf>,
}

fn default_quality() -> u8 {
    90
}

fn default_image_reliability() -> ReliabilityKind {
    ReliabilityKind::BestEffort
}

#[derive(Debug, Serialize)]
pub struct LaunchReport {
    /// Which loop ran: `ekf` (the default: the agent on the filtered estimate) or `none` (the
    /// raw estimate; with `--paper`, the paper's configuration).
    pub filter: FilterKind,
    pub agent: PathBuf,
    /// The controller acted on the true state (`--drive-on-true-state`).
    pub driven_on_true_state: bool,
    /// The nodes ran with DDS Security (`--secure`).
    pub secure: bool,
    /// How the estimator read the frames (`--image-reliability`).
    pub image_reliability: ReliabilityKind,
    pub seed: u64,
    pub lockstep: bool,
    pub width: usize,
    pub height: usize,
    pub rate_hz: f64,
    pub episodes: usize,
    pub episodes_balanced_to_500: usize,
    pub mean_length: f64,
    /// Estimate vs true state at the same step, over what the monitor saw (% of state ranges).
    pub estimate_rmse_pct: [f64; 4],
    pub estimate_steps: usize,
    /// True state vs [0, 0, 0, 0] over all played steps (% of state ranges).
    pub tracking_mae_pct: [f64; 4],
    pub image_to_action: LatencySummary,
    pub frames_published: u64,
    pub frames_lost: u64,
    pub commands_missing: u64,
    pub seconds: f64,
    pub steps_per_s: f64,
    pub camera_sim: CameraSimReport,
    pub estimator: EstimatorNodeReport,
    pub controller: ControllerNodeReport,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recorder: Option<RecorderReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub foxglove: Option<FoxgloveBridgeReport>,
}

impl LaunchArgs {
    /// The filter the loop runs (`none` under `--paper`).
    pub fn filter_kind(&self) -> FilterKind {
        filter_for(self.paper, self.filter)
    }

    pub fn estimator_dir(&self) -> PathBuf {
        resolve(self.estimator.as_deref(), Shipped::Estimator)
    }

    /// `--agent`, else the shipped agent trained on what the controller sees: this loop's
    /// filter's output, or the true state.
    pub fn agent_dir(&self) -> PathBuf {
        let shipped = if self.drive_on_true_state {
            Shipped::FullStateAgent
        } else {
            shipped_agent_for(self.filter_kind())
        };
        resolve(self.agent.as_deref(), shipped)
    }
}

/// Perception, the agent and the camera, loaded before any DDS traffic (a bad file fails here).
fn load_models(args: &LaunchArgs) -> Result<(Perception, GreedyPolicy)> {
    // A bad camera file stops the sim node at its start; said here, not as a discovery timeout.
    if let Some(camera) = &args.camera {
        crate::sim::CameraModel::load(camera)?;
    }
    let perception = crate::perception::load(
        &args.estimator_dir(),
        args.filter_kind(),
        args.filter_noise.as_deref(),
    )?;
    Ok((perception, GreedyPolicy::load(&args.agent_dir())?))
}

async fn ready_or_timeout(rx: oneshot::Receiver<()>, who: &str, timeout: Duration) -> Result<()> {
    match tokio::time::timeout(timeout, rx).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(_)) => Err(anyhow!("the {who} node stopped before it was ready")),
        Err(_) => Err(anyhow!(
            "the {who} node did not discover its peers within {} s; DDS discovery needs multicast \
             (on an isolated machine: loopback with multicast on, e.g. launch_scripts/netns-run)",
            timeout.as_secs_f64()
        )),
    }
}

/// Runs the pipeline; returns the summary (also printed, and written as JSON if asked).
pub async fn launch(args: &LaunchArgs) -> Result<LaunchReport> {
    let (perception, policy) = load_models(args)?;
    let (stop_tx, stop_rx) = watch::channel(false);
    // The camera stops first, on its own channel, so that a signal drains the loop as the
    // end of the last episode does: the frames and commands in flight still arrive.
    let (sim_stop_tx, sim_stop_rx) = watch::channel(false);
    let (snap_tx, snap_rx) = watch::channel(Snapshot::default());
    let timeout = Duration::from_secs_f64(args.discovery_timeout);

    // This launch's nodes take input only from each other, whoever else is on the domain.
    let rig = Rig::default();
    let guard = WireGuard {
        rig: Some(rig.clone()),
        ..Default::default()
    };
    let (mon_ready, mon_ready_rx) = oneshot::channel();
    let monitor = tokio::spawn(monitor::run(
        snap_tx,
        Some(rig),
        stop_rx.clone(),
        Some(mon_ready),
    ));
    let (ctl_ready, ctl_ready_rx) = oneshot::channel();
    let controller = tokio::spawn(controller_node::run(
        ControllerNodeConfig {
            agent: Some(args.agent_dir()),
            paper: args.paper,
            // In lockstep the sim waits for every command: age says nothing there.
            max_state_age_ms: if args.lockstep { 0.0 } else { 100.0 },
            state_topic: if args.drive_on_true_state {
                topics::TRUE_STATE.into()
            } else {
                topics::ESTIMATED_STATE.into()
            },
            input_rate: InputRate::of_loop(args.lockstep, args.rate),
            use_sim_time: args.use_sim_time,
            guard: guard.clone(),
            ..Default::default()
        },
        policy,
        stop_rx.clone(),
        Some(ctl_ready),
    ));
    let (est_ready, est_ready_rx) = oneshot::channel();
    let estimator = tokio::spawn(estimator_node::run(
        EstimatorNodeConfig {
            model: args.estimator.clone(),
            image_reliability: args.image_reliability,
            image_transport: args.image_transport,
            camera: args
                .camera
                .clone()
                .filter(|c| crate::perception::calibration::load(c).is_ok_and(|cal| cal.is_some())),
            filter: args.filter_kind(),
            filter_noise: args.filter_noise.clone(),
            input_rate: InputRate::of_loop(args.lockstep, args.rate),
            use_sim_time: args.use_sim_time,
            guard: guard.clone(),
            ..Default::default()
        },
        perception,
        stop_rx.clone(),
        Some(est_ready),
    ));
    let (go_tx, go_rx) = oneshot::channel();
    let sim = tokio::spawn(camera_sim::run(
        CameraSimConfig {
            rate: args.rate,
            width: args.width,
            height: args.height,
            seed: args.seed,
            episodes: (args.episodes > 0).then_some(args.episodes),
            duration: None,
            lockstep: args.lockstep,
            use_sim_time: args.use_sim_time,
            lockstep_timeout_ms: 2000,
            wait_for_peers: args.discovery_timeout,
            image_transport: args.image_transport,
            jpeg_quality: args.jpeg_quality,
            camera: args.camera.clone(),
            guard,
            ..Default::default()
        },
        sim_stop_rx,
        Some(go_rx),
    ));

    // The recorder waits for the loop's six topics (one image transport, camera info, true
    // state, applied action, estimate, command) to have their publishers.
    let (rec_ready, rec_ready_rx) = oneshot::channel();
    let recorder = args.record.as_ref().map(|out| {
        tokio::spawn(recorder::run(
            RecorderConfig {
                out: out.clone(),
                topics: None,
                duration: None,
            },
            stop_rx.clone(),
            Some((rec_ready, 6)),
        ))
    });
    let (fox_ready, fox_ready_rx) = oneshot::channel();
    let foxglove = args.foxglove.map(|addr| {
        tokio::spawn(foxglove_bridge::run(
            FoxgloveBridgeConfig { addr, topics: None },
            stop_rx.clone(),
            Some(fox_ready),
        ))
    });
    let started = async {
        ready_or_timeout(est_ready_rx, "estimator", timeout).await?;
        ready_or_timeout(ctl_ready_rx, "controller", timeout).await?;
        ready_or_timeout(mon_ready_rx, "monitor", timeout).await?;
        if recorder.is_some() {
            ready_or_timeout(rec_ready_rx, "recorder", timeout).await?;
        }
        if foxglove.is_some() {
            let port = tokio::time::timeout(timeout, fox_ready_rx)
                .await
                .map_err(|_| {
                    anyhow!(
                        "the Foxglove bridge did not start within {} s",
                        timeout.as_secs_f64()
                    )
                })?
                .map_err(|_| anyhow!("the Foxglove bridge stopped before it was ready"))?;
            eprintln!(
                "Foxglove live view: open ws://{}:{port} in Foxglove (layout: docs/foxglove_layout.json)",
                args.foxglove.expect("checked").ip()
            );
        }
        Ok::<(), anyhow::Error>(())
    };
    if let Err(e) = started.await {
        let _ = sim_stop_tx.send(true);
        let _ = stop_tx.send(true);
        return Err(e);
    }
    let _ = go_tx.send(());
    tracing::info!("all nodes matched; running");

    let status = (!args.quiet).then(|| status_line(snap_rx.clone()));
    let mut sim = sim;
    let sim_report = tokio::select! {
        r = &mut sim => r,
        signal = super::context::stop_requested() => {
            tracing::info!("{signal}: stopping");
            let _ = sim_stop_tx.send(true);
            sim.await
        }
    }
    .context("camera_sim task")??;
    // Let the last estimates and commands arrive before the others stop.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let _ = stop_tx.send(true);
    let est_report = estimator.await.context("estimator task")??;
    let ctl_report = controller.await.context("controller task")??;
    let mon_report = monitor.await.context("monitor task")??;
    let rec_report = match recorder {
        Some(r) => Some(r.await.context("recorder task")??),
        None => None,
    };
    let fox_report = match foxglove {
        Some(f) => Some(f.await.context("Foxglove bridge task")??),
        None => None,
    };
    if let Some(s) = status {
        s.abort();
        eprintln!();
    }

    let mut mae = MaeAccumulator::default();
    for e in &sim_report.episodes {
        e.states[1..].iter().for_each(|s| mae.add(s));
    }
    let n = sim_report.episodes.len();
    let steps: usize = sim_report.episodes.iter().map(|e| e.actions.len()).sum();
    let report = LaunchReport {
        filter: args.filter_kind(),
        agent: args.agent_dir(),
        driven_on_true_state: args.drive_on_true_state,
        secure: args.secure,
        image_reliability: args.image_reliability,
        seed: args.seed,
        lockstep: args.lockstep,
        width: args.width,
        height: args.height,
        rate_hz: args.rate,
        episodes: n,
        episodes_balanced_to_500: sim_report
            .episodes
            .iter()
            .filter(|e| e.actions.len() == MAX_EPISODE_STEPS as usize)
            .count(),
        mean_length: steps as f64 / n.max(1) as f64,
        estimate_rmse_pct: mon_report.estimate_error.rmse_pct(),
        estimate_steps: mon_report.estimate_error.count(),
        tracking_mae_pct: mae.mae_pct(),
        image_to_action: sim_report.image_to_action,
        frames_published: sim_report.frames_published,
        frames_lost: sim_report
            .frames_published
            .saturating_sub(est_report.frames_received),
        commands_missing: sim_report.commands_missing,
        seconds: sim_report.seconds,
        // Every step played, those of episodes past the records kept and of one cut short too.
        steps_per_s: sim_report.steps_played as f64 / sim_report.seconds.max(1e-9),
        camera_sim: strip_episodes(&sim_report, args.trajectories),
        estimator: est_report,
        controller: ctl_report,
        recorder: rec_report,
        foxglove: fox_report,
    };
    print!("{}", summary_table(&report));
    if let Some(r) = &report.recorder {
        println!(
            "recorded {} messages ({:.1} MB) into {}",
            r.messages,
            r.file_bytes as f64 / 1e6,
            r.path.display()
        );
    }
    if let Some(path) = &args.json {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        crate::atomic_file::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(report)
}

fn strip_episodes(r: &CameraSimReport, keep: bool) -> CameraSimReport {
    let mut r = r.clone();
    if !keep {
        r.episodes = Vec::<crate::sim::episode::EpisodeRecord>::new();
    }
    r
}

/// Redraws one status line on stderr four times a second.
fn status_line(mut snap: watch::Receiver<Snapshot>) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let bar = indicatif::ProgressBar::new_spinner();
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg}").expect("template"),
        );
        let mut tick = tokio::time::interval(Duration::from_millis(250));
        loop {
            tick.tick().await;
            let _ = snap.has_changed();
            let s = snap.borrow_and_update().clone();
            bar.set_message(status_text(&s));
            bar.tick();
        }
    })
}

fn status_text(s: &Snapshot) -> String {
    let fmt = |v: &Option<super::msgs::CartPoleState>| match v {
        Some(v) => format!("x {:+.3} θ {:+.3}", v.x, v.theta),
        None => "-".into(),
    };
    let (ep, step) = s.truth.as_ref().map_or((0, 0), |t| (t.episode, t.step));
    let (action, latency) = match &s.command {
        Some(c) => (
            if c.action == 1 { "right" } else { "left" },
            format!(
                "{:.1} ms",
                c.header.stamp.seconds_until(super::msgs::Time::now()) * 1e3
            ),
        ),
        None => ("-", "-".into()),
    };
    format!(
        "episode {ep} step {step:>3} | true {} | estimated {} | action {action:<5} | age of last command {latency}",
        fmt(&s.truth),
        fmt(&s.estimate)
    )
}

pub fn summary_table(r: &LaunchReport) -> String {
    let p = |v: [f64; 4]| format!("{:>7.2} {:>7.2} {:>7.2} {:>9.2}", v[0], v[1], v[2], v[3]);
    format!(
        "\ncartpole launch: {} episodes at {}x{}, {}; {}\n\
         episodes balanced to 500   {} of {} (mean length {:.1})\n\
         {:<26} {:>7} {:>7} {:>7} {:>9}\n\
         {:<26} {}\n\
         {:<26} {}\n\
         image-to-action latency    p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms ({} samples)\n\
         frames                     {} published, {} lost; {} steps without a command in time\n\
         {:.1} s, {:.0} steps/s\n",
        r.episodes,
        r.width,
        r.height,
        if r.lockstep {
            "lockstep".to_string()
        } else {
            format!("{} Hz", r.rate_hz)
        },
        match r.filter {
            _ if r.driven_on_true_state => format!("agent {} on the true state", r.agent.display()),
            FilterKind::Ekf => format!("agent {} on the EKF-filtered estimate", r.agent.display()),
            FilterKind::None => format!("agent {} on the raw estimate", r.agent.display()),
        },
        r.episodes_balanced_to_500,
        r.episodes,
        r.mean_length,
        "% of state range",
        "x",
        "x_dot",
        "theta",
        "theta_dot",
        "estimate RMSE",
        p(r.estimate_rmse_pct),
        "tracking MAE",
        p(r.tracking_mae_pct),
        r.image_to_action.p50_ms,
        r.image_to_action.p99_ms,
        r.image_to_action.max_ms,
        r.image_to_action.samples,
        r.frames_published,
        r.frames_lost,
        r.commands_missing,
        r.seconds,
        r.steps_per_s,
    )
}
