//! The camera-sim node: steps CartPole-v1, publishes each frame as `sensor_msgs/Image` (rgb8;
//! or `sensor_msgs/CompressedImage`, jpeg or png) with its `sensor_msgs/CameraInfo`, the true
//! state and the action it applied, and applies the controller's command for each step.
//!
//! Per tick k: render s_k -> publish image k, camera info k and true state k -> pick a_k (random during the
//! 4 warm-up steps, else the command for step k, waited for up to `--command-wait-ms`; a late or
//! missing one holds the fallback and is counted) -> publish applied action k (stamped with
//! frame k) -> step the physics. A new episode starts on termination or truncation, seeded like
//! `cartpole evaluate`'s episode i, so `--lockstep` (wait for each step's command) reproduces the
//! in-process loop exactly.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use futures::{FutureExt, StreamExt};
use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};

use super::clock::{self, Clock, RosClock};
use super::context::{
    ImageTransport, RosNode, WRITER_LINGER, release_paced, topics, until_matched,
};
use super::diagnostics::{self, DiagnosticArray, Health, RateWindow};
use super::follow::{Departures, Follower};
use super::guard::{FUTURE_STAMP, WireGuard};
use super::middleware::{AnyNode, Publisher};
use super::msgs::{
    CameraInfo, CartPoleAction, CartPoleState, CompressedImage, Header, Image, Time, type_names,
};
use super::params::{self, ParameterServices, ParameterTable, Range};
use super::qos;
use super::stats::{Latencies, LatencySummary, Rejections};
use super::timeline::{Timeline, TimelineArgs, stamp_ns};
use crate::sim::episode::{EpisodeRecord, WARMUP_STEPS, episode_seed, warmup_action};
use crate::sim::shutter::{Exposure, Lens, Shutter};
use crate::sim::{Action, CartPoleEnv, Renderer};
use crate::vision::{Codec, encode_compressed};

/// What the sim applies when no command for the step has arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MissingCommand {
    /// Repeat the previous action.
    Hold,
    PushLeft,
    PushRight,
}

#[derive(clap::Args, Debug, Clone, Serialize, Deserialize)]
pub struct CameraSimConfig {
    /// Frames (and control steps) per second; ignored with `--lockstep`.
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
    /// Image width in pixels.
    #[arg(long, default_value_t = 600)]
    pub width: usize,
    /// Image height in pixels.
    #[arg(long, default_value_t = 400)]
    pub height: usize,
    /// Run seed: episode i starts as `cartpole evaluate --seed S`'s episode i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Stop after this many episodes (default: run until stopped).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Stop after this many seconds of publishing (default: no limit).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Wait for each step's command instead of ticking at `--rate` (exact evaluation).
    #[arg(long)]
    pub lockstep: bool,
    /// Take "now" from the simulated clock (rcl's `use_sim_time`): with `--lockstep` the sim
    /// stamps everything with it (0.02 s a step); it publishes `/clock` in lockstep either way.
    #[arg(long, requires = "lockstep")]
    #[serde(default)]
    pub use_sim_time: bool,
    /// With `--lockstep`: how long to wait for a command before applying the fallback.
    #[arg(long, default_value_t = 1000)]
    pub lockstep_timeout_ms: u64,
    /// With `--lockstep`: while a step's command has not come, send its frame again this often
    /// (0: never), so that a frame lost on the way costs this long instead of the timeout and a
    /// different episode. The estimator takes a frame it already has for nothing.
    #[arg(long, default_value_t = 200)]
    #[serde(default = "default_lockstep_resend_ms")]
    pub lockstep_resend_ms: u64,
    /// Ticking at `--rate`: how long after publishing a frame to wait for its step's command
    /// before applying the fallback (default: half the frame period). An estimator of the
    /// frame's own state answers it within a few ms; one of the paper's next-step target has
    /// answered before the frame.
    #[arg(long)]
    #[serde(default)]
    pub command_wait_ms: Option<f64>,
    /// The action applied when a step's command is late or missing.
    #[arg(long, value_enum, default_value = "hold")]
    pub missing_command: MissingCommand,
    /// Seconds to wait at start for a subscriber of the images and a commander (0: don't wait).
    #[arg(long, default_value_t = 10.0)]
    pub wait_for_peers: f64,
    /// `raw` (`sensor_msgs/Image`, rgb8) or `compressed` (`sensor_msgs/CompressedImage` on
    /// `<image-topic>/compressed`, as image_transport names it).
    #[arg(long, value_enum, default_value = "raw")]
    #[serde(default)]
    pub image_transport: ImageTransport,
    /// The codec of compressed images.
    #[arg(long, value_enum, default_value = "jpeg")]
    #[serde(default = "default_codec")]
    pub codec: Codec,
    /// JPEG quality (1..=100) of compressed images.
    #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
    #[serde(default = "default_quality")]
    pub jpeg_quality: u8,
    /// Look through this camera (TOML; docs/cameras.md): pose, background, light, blur, noise,
    /// JPEG.
    #[arg(long, conflicts_with = "camera_randomize")]
    #[serde(default)]
    pub camera: Option<std::path::PathBuf>,
    /// Draw a camera per episode from these ranges (TOML; docs/cameras.md), seeded by the
    /// episode's seed.
    #[arg(long)]
    #[serde(default)]
    pub camera_randomize: Option<std::path::PathBuf>,
    #[arg(long, default_value = topics::IMAGE)]
    pub image_topic: String,
    /// `sensor_msgs/CameraInfo` beside each frame: the renderer's pinhole model.
    #[arg(long, default_value = topics::CAMERA_INFO)]
    #[serde(default = "default_camera_info_topic")]
    pub camera_info_topic: String,
    #[arg(long, default_value = topics::TRUE_STATE)]
    pub true_state_topic: String,
    #[arg(long, default_value = topics::APPLIED_ACTION)]
    pub applied_action_topic: String,
    #[arg(long, default_value = topics::ACTION)]
    pub action_topic: String,
    #[command(flatten)]
    #[serde(flatten)]
    pub guard: WireGuard,
    #[command(flatten)]
    #[serde(flatten)]
    pub timeline: TimelineArgs,
}

/// Without `--episodes`, the report keeps the records of this many latest episodes (a node
/// that runs for days must not grow with them); the counts cover every episode.
const EPISODE_RECORDS_KEPT: usize = 100;

fn default_lockstep_resend_ms() -> u64 {
    200
}

/// The flags' defaults (a test checks they agree).
impl Default for CameraSimConfig {
    fn default() -> Self {
        Self {
            rate: 30.0,
            width: 600,
            height: 400,
            seed: 0,
            episodes: None,
            duration: None,
            lockstep: false,
            use_sim_time: false,
            lockstep_timeout_ms: 1000,
            lockstep_resend_ms: default_lockstep_resend_ms(),
            command_wait_ms: None,
            missing_command: MissingCommand::Hold,
            wait_for_peers: 10.0,
            image_transport: ImageTransport::Raw,
            codec: Codec::Jpeg,
            jpeg_quality: 90,
            camera: None,
            camera_randomize: None,
            image_topic: topics::IMAGE.into(),
            camera_info_topic: topics::CAMERA_INFO.into(),
            true_state_topic: topics::TRUE_STATE.into(),
            applied_action_topic: topics::APPLIED_ACTION.into(),
            action_topic: topics::ACTION.into(),
            guard: WireGuard::default(),
            timeline: TimelineArgs::default(),
        }
    }
}

fn default_codec() -> Codec {
    Codec::Jpeg
}

fn default_quality() -> u8 {
    90
}

fn default_camera_info_topic() -> String {
    topics::CAMERA_INFO.into()
}

/// The renderer's `sensor_msgs/CameraInfo`: an ideal pinhole (see `Renderer::pinhole_k`), no
/// distortion, identity rectification, P = [K | 0].
fn camera_info(shutter: &Shutter, stamp: Time) -> CameraInfo {
    let renderer = shutter.renderer();
    let k = shutter.k();
    CameraInfo {
        header: Header::new(stamp),
        height: renderer.height() as u32,
        width: renderer.width() as u32,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k,
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        binning_x: 0,
        binning_y: 0,
        roi: Default::default(),
    }
}

/// The image publisher of the chosen transport.
enum ImagePublisher {
    Raw(Publisher<Image>),
    Compressed(Publisher<CompressedImage>, Codec, u8),
}

impl ImagePublisher {
    fn gid(&self) -> ros2_client::Gid {
        match self {
            ImagePublisher::Raw(p) => p.gid(),
            ImagePublisher::Compressed(p, ..) => p.gid(),
        }
    }

    fn subscription_count(&self, node: &AnyNode) -> usize {
        match self {
            ImagePublisher::Raw(p) => p.get_subscription_count(node),
            ImagePublisher::Compressed(p, ..) => p.get_subscription_count(node),
        }
    }

    /// Publishes one rgb8 frame, compressing it first for the compressed transport.
    async fn publish(
        &self,
        stamp: Time,
        width: usize,
        height: usize,
        frame: Vec<u8>,
    ) -> Result<()> {
        match self {
            ImagePublisher::Raw(p) => p
                .async_publish(Image {
                    header: Header::new(stamp),
                    height: height as u32,
                    width: width as u32,
                    encoding: "rgb8".into(),
                    is_bigendian: 0,
                    step: (width * 3) as u32,
                    data: frame,
                })
                .await
                .map_err(|e| anyhow!("{e:?}")),
            ImagePublisher::Compressed(p, codec, quality) => {
                let data =
                    encode_compressed(*codec, *quality, width as u32, height as u32, &frame)?;
                p.async_publish(CompressedImage {
                    header: Header::new(stamp),
                    format: codec.format_string().into(),
                    data,
                })
                .await
                .map_err(|e| anyhow!("{e:?}"))
            }
        }
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct CameraSimReport {
    pub frames_published: u64,
    /// Frames sent again in lockstep because their command was late (not in `frames_published`).
    pub frames_resent: u64,
    /// Lockstep frames made while the step before waited for its command (`sim::shutter`).
    pub frames_made_ahead: u64,
    pub commands_applied: u64,
    /// Steps after warm-up with no command in time (the fallback was applied).
    pub commands_missing: u64,
    /// Commands that arrived after their step was played.
    pub commands_late: u64,
    /// Commands for an episode that had just ended (the answer to its last frame): normal.
    pub commands_after_episode: u64,
    pub rejected: BTreeMap<String, u64>,
    /// From publishing frame k to receiving the command computed from it.
    pub image_to_action: LatencySummary,
    /// From the first frame to the end of the last step: the stepping, without the discovery
    /// before it or the linger and shutdown after it (what a lockstep steps/s divides by).
    pub seconds: f64,
    /// Steps begun, each episode's warm-up included (what a lockstep steps/s counts).
    pub steps_played: u64,
    /// Every episode played (the records below may be only the latest, see
    /// `EPISODE_RECORDS_KEPT`).
    pub episodes_played: u64,
    pub episodes: Vec<EpisodeRecord>,
}

/// Commands waiting for their step, and the lateness bookkeeping.
#[derive(Default)]
struct PendingCommands {
    by_step: BTreeMap<u64, u8>,
}

/// Where an incoming command goes.
#[derive(Debug, PartialEq, Eq)]
enum CommandFate {
    Booked,
    Late,
    AfterEpisode,
    Rejected(&'static str),
}

impl PendingCommands {
    const MAX_AHEAD: u64 = 16;

    fn file(&mut self, cmd: &CartPoleAction, episode: u32, next_step: u64) -> CommandFate {
        if cmd.action > 1 {
            return CommandFate::Rejected("action out of range");
        }
        if cmd.episode != episode {
            return if cmd.episode.wrapping_add(1) == episode {
                CommandFate::AfterEpisode
            } else {
                CommandFate::Rejected("command for another episode")
            };
        }
        if cmd.step < next_step {
            return CommandFate::Late;
        }
        if cmd.step > next_step.saturating_add(Self::MAX_AHEAD) {
            return CommandFate::Rejected("command for a step far ahead");
        }
        // The first command for a step wins: a duplicate must not change a decision.
        self.by_step.entry(cmd.step).or_insert(cmd.action);
        CommandFate::Booked
    }

    fn take(&mut self, step: u64) -> Option<u8> {
        let a = self.by_step.remove(&step);
        self.by_step.retain(|s, _| *s > step);
        a
    }

    fn clear(&mut self) {
        self.by_step.clear();
    }
}

struct Episode {
    index: u32,
    env: CartPoleEnv,
    record: EpisodeRecord,
    step: u64,
}

impl Episode {
    fn start(run_seed: u64, index: u32) -> Self {
        let seed = episode_seed(run_seed, index as usize);
        let mut env = CartPoleEnv::new(seed);
        let s0 = env.reset();
        Self {
            index,
            env,
            record: EpisodeRecord::states_only(index, seed, s0),
            step: 0,
        }
    }
}

/// How long a tick waits for its step's command after the frame went out.
fn command_wait_for(cfg: &CameraSimConfig) -> Result<Duration> {
    if cfg.lockstep {
        return Ok(Duration::from_millis(cfg.lockstep_timeout_ms));
    }
    let period_ms = 1e3 / cfg.rate;
    let ms = cfg.command_wait_ms.unwrap_or(0.5 * period_ms);
    if !(0.0..period_ms).contains(&ms) {
        return Err(anyhow!(
            "--command-wait-ms must be in [0, the frame period {period_ms:.1} ms), got {ms}"
        ));
    }
    Ok(Duration::from_secs_f64(ms / 1e3))
}

/// The sim's ROS parameters: every flag, the frame rate and the missing-command policy
/// settable while it runs.
fn parameters(cfg: &CameraSimConfig, node: &str) -> Result<ParameterTable> {
    let probe = cfg.clone();
    Ok(ParameterTable::from_config(node, cfg)?
        .live(
            "rate",
            Some(Range::Double(0.1, 1000.0)),
            Box::new(move |v| {
                let mut c = probe.clone();
                c.rate = v.as_f64().ok_or("expected a number")?;
                command_wait_for(&c).map(|_| ()).map_err(|e| e.to_string())
            }),
        )
        .live("missing_command", None, params::one_of::<MissingCommand>()))
}

/// Runs the node until `shutdown` turns true or `--episodes` are played. With `go`, the first
/// frame waits for it (the launcher sends it once every node has matched its peers).
pub async fn run(
    mut cfg: CameraSimConfig,
    mut shutdown: watch::Receiver<bool>,
    go: Option<oneshot::Receiver<()>>,
) -> Result<CameraSimReport> {
    if !(cfg.rate > 0.0 && cfg.rate <= 1000.0) {
        return Err(anyhow!("--rate must be in (0, 1000] Hz, got {}", cfg.rate));
    }
    cfg.guard.validate()?;
    // How long a tick waits for its step's command after the frame went out. Checked before
    // any DDS traffic, as every bad flag is.
    let mut command_wait = command_wait_for(&cfg)?;
    let resend_every = (cfg.lockstep && cfg.lockstep_resend_ms > 0)
        .then(|| Duration::from_millis(cfg.lockstep_resend_ms));
    let renderer = Renderer::new(cfg.width, cfg.height)
        .map_err(|e| anyhow!("cannot render {}x{}: {e}", cfg.width, cfg.height))?;
    let lens = Lens::load(
        cfg.camera.as_deref(),
        cfg.camera_randomize.as_deref(),
        cfg.seed,
    )?;
    let mut shutter = Shutter::new(renderer, lens);
    let mut ros = RosNode::open("camera_sim")?;
    // In lockstep the sim owns ROS time (one step = 0.02 s) and publishes it; with
    // use_sim_time it stamps with it too.
    let clock = if cfg.use_sim_time {
        RosClock::owned()
    } else {
        RosClock::wall()
    };
    let clock_pub = if cfg.lockstep {
        Some(ros.publisher::<Clock>(clock::TOPIC, clock::TYPE_NAME, qos::clock_publisher())?)
    } else {
        None
    };
    let mut steps_played = 0u64;
    let table = parameters(&cfg, &ros.fully_qualified_name())?;
    let (parameter_services, mut param_changes) = ParameterServices::start(&mut ros, table)?;
    let image_pub = match cfg.image_transport {
        ImageTransport::Raw => ImagePublisher::Raw(ros.publisher(
            &cfg.image_topic,
            type_names::IMAGE,
            qos::image_publisher(),
        )?),
        ImageTransport::Compressed => ImagePublisher::Compressed(
            ros.publisher(
                &cfg.image_transport.topic_of(&cfg.image_topic),
                type_names::COMPRESSED_IMAGE,
                qos::image_publisher(),
            )?,
            cfg.codec,
            cfg.jpeg_quality,
        ),
    };
    let info_pub = ros.publisher::<CameraInfo>(
        &cfg.camera_info_topic,
        type_names::CAMERA_INFO,
        qos::per_frame_deep_history(),
    )?;
    let true_pub = ros.publisher::<CartPoleState>(
        &cfg.true_state_topic,
        type_names::STATE,
        qos::per_frame_deep_history(),
    )?;
    let applied_pub = ros.publisher::<CartPoleAction>(
        &cfg.applied_action_topic,
        type_names::ACTION,
        qos::per_frame_deep_history(),
    )?;
    let cmd_sub = ros.subscription::<CartPoleAction>(
        &cfg.action_topic,
        type_names::ACTION,
        qos::small_input(),
    )?;
    if let Some(rig) = &cfg.guard.rig {
        for gid in [
            image_pub.gid(),
            info_pub.gid(),
            true_pub.gid(),
            applied_pub.gid(),
        ] {
            rig.join(gid);
        }
    }
    let mut commands = Box::pin(cmd_sub.async_stream());

    if let Some(go) = go {
        tokio::select! {
            _ = go => {}
            _ = shutdown.changed() => return Ok(CameraSimReport::default()),
        }
    }
    // Publishing before the readers are matched would lose the first frames and commands.
    if cfg.wait_for_peers > 0.0 {
        let image_topic = cfg.image_transport.topic_of(&cfg.image_topic);
        let matched = until_matched(|| {
            image_pub.subscription_count(&ros.node) > 0
                && applied_pub.get_subscription_count(&ros.node) > 0
                && cmd_sub.get_publisher_count(&ros.node) > 0
                && ros.rig_discovered(
                    cfg.guard.rig.as_ref(),
                    &[&cfg.action_topic],
                    &[&image_topic, &cfg.applied_action_topic],
                )
        });
        let wait = Duration::from_secs_f64(cfg.wait_for_peers);
        tokio::select! {
            r = tokio::time::timeout(wait, matched) => if r.is_err() {
                tracing::warn!(node = "camera_sim", "no estimator or controller matched within {} s; starting anyway", cfg.wait_for_peers);
            },
            _ = shutdown.changed() => return Ok(CameraSimReport::default()),
        }
    }
    // Secured participants are matched before their keys are: until each pair has exchanged
    // them, RustDDS drops what it cannot encrypt or decrypt, and a reliable sample can then
    // take seconds to be repaired. Measured at 30 Hz: decryption errors for ~1 s after every
    // reader matched, none during the episode after, and one command late at the start.
    if ros.secured() && cfg.wait_for_peers > 0.0 {
        tokio::select! {
            _ = tokio::time::sleep(SECURE_SETTLE) => {}
            _ = shutdown.changed() => return Ok(CameraSimReport::default()),
        }
    }
    tracing::info!(
        node = "camera_sim",
        width = cfg.width,
        height = cfg.height,
        rate = cfg.rate,
        lockstep = cfg.lockstep,
        "publishing {} -> {}",
        cfg.image_topic,
        cfg.action_topic
    );

    let diag_pub = ros.publisher::<DiagnosticArray>(
        diagnostics::TOPIC,
        diagnostics::TYPE_NAME,
        qos::state_and_action(),
    )?;
    let (mut frames_out, mut commands_in) = (RateWindow::default(), RateWindow::default());
    let mut steps_missing = 0u64;
    let mut last_diag = Instant::now();
    let t0 = Instant::now();
    let mut desk = CommandDesk::new(&cfg, &ros.departures())?;
    let mut ep = Episode::start(cfg.seed, 0);
    shutter.start_episode(ep.record.seed);
    let mut last_action = Action::PushLeft;
    let period = Duration::from_secs_f64(1.0 / cfg.rate);
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);

    'run: loop {
        // Parameter changes take effect from this step on.
        while let Ok(change) = param_changes.try_recv() {
            match change.name.as_str() {
                "rate" => {
                    cfg.rate = change.value.as_f64().expect("checked: a number");
                    command_wait = command_wait_for(&cfg).unwrap_or(command_wait);
                    ticker = tokio::time::interval(Duration::from_secs_f64(1.0 / cfg.rate));
                    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                }
                "missing_command" => {
                    cfg.missing_command = change.value.choice().expect("checked: a choice");
                }
                _ => {}
            }
        }
        // Pace the loop (or not, in lockstep), taking commands while waiting.
        if !cfg.lockstep {
            loop {
                tokio::select! {
                    _ = ticker.tick() => break,
                    Some(c) = commands.next() => desk.receive(c, &ep, clock.now()),
                    _ = shutdown.changed() => break 'run,
                }
            }
        } else if *shutdown.borrow() {
            break 'run;
        }
        if cfg
            .duration
            .is_some_and(|d| t0.elapsed().as_secs_f64() >= d)
        {
            break 'run;
        }

        if let Some(p) = &clock_pub {
            let t = clock::sim_time(steps_played);
            clock.set(t);
            if let Err(e) = p.async_publish(Clock { clock: t }).await {
                tracing::warn!(node = "camera_sim", "clock not sent: {e:?}");
            }
        }
        steps_played += 1;
        let stamp = clock.now();
        // The stamp is the wall clock here (the timeline writes nothing under sim time).
        desk.timeline.mark_at(stamp, "stamped", stamp_ns(stamp));
        let state = ep.env.state();
        // The message's buffer: a copy of the renderer's frame (from gymnasium's view only the
        // box the cart and pole moved in is drawn again), or in lockstep the frame made ahead.
        let Exposure { frame, noise } = shutter.expose(&state);
        desk.timeline.mark(stamp, "rendered");
        desk.sent(stamp);
        if let Err(e) = image_pub.publish(stamp, cfg.width, cfg.height, frame).await {
            tracing::warn!(node = "camera_sim", "image not sent: {e:#}");
        }
        desk.timeline.mark(stamp, "image_published");
        if let Err(e) = info_pub.async_publish(camera_info(&shutter, stamp)).await {
            tracing::warn!(node = "camera_sim", "camera info not sent: {e:?}");
        }
        desk.report.frames_published += 1;
        frames_out.add(Instant::now());
        let truth = CartPoleState::new(Header::new(stamp), ep.step, ep.index, state.to_array());
        if let Err(e) = true_pub.async_publish(truth).await {
            tracing::warn!(node = "camera_sim", "true state not sent: {e:?}");
        }

        let action = if (ep.step as usize) < WARMUP_STEPS {
            warmup_action(ep.env.rng())
        } else {
            if cfg.lockstep {
                // While the command is on its way, the next frame for either action (the last
                // one first); stopped as soon as the command is in.
                let other = Action::ALL.into_iter().find(|&a| a != last_action);
                for action in std::iter::once(last_action).chain(other) {
                    while let Some(Some(c)) = commands.next().now_or_never() {
                        desk.receive(c, &ep, clock.now());
                    }
                    if desk.pending.by_step.contains_key(&ep.step) {
                        break;
                    }
                    shutter.expose_ahead(&ep.env, action);
                }
            }
            if !desk.pending.by_step.contains_key(&ep.step) {
                let start = tokio::time::Instant::now();
                let deadline = start + command_wait;
                let mut resend_at = resend_every.map(|every| start + every);
                while !desk.pending.by_step.contains_key(&ep.step) {
                    tokio::select! {
                        Some(c) = commands.next() => desk.receive(c, &ep, clock.now()),
                        _ = tokio::time::sleep_until(deadline) => break,
                        _ = tokio::time::sleep_until(resend_at.unwrap_or(deadline)), if resend_at.is_some() => {
                            // The same frame, rendered and developed again: byte for byte.
                            let again = shutter.expose_again(&state, &noise);
                            if let Err(e) = image_pub.publish(stamp, cfg.width, cfg.height, again).await {
                                tracing::warn!(node = "camera_sim", "image not sent again: {e:#}");
                            }
                            desk.report.frames_resent += 1;
                            resend_at = resend_every.map(|every| tokio::time::Instant::now() + every);
                        }
                        _ = shutdown.changed() => break 'run,
                    }
                }
            }
            match desk.pending.take(ep.step).and_then(Action::from_index) {
                Some(a) => {
                    desk.report.commands_applied += 1;
                    commands_in.add(Instant::now());
                    a
                }
                None => {
                    desk.report.commands_missing += 1;
                    steps_missing += 1;
                    ep.record.commands_missing += 1;
                    match cfg.missing_command {
                        MissingCommand::Hold => last_action,
                        MissingCommand::PushLeft => Action::PushLeft,
                        MissingCommand::PushRight => Action::PushRight,
                    }
                }
            }
        };
        last_action = action;
        let applied = CartPoleAction {
            header: Header::new(stamp),
            step: ep.step,
            episode: ep.index,
            action: action.index(),
        };
        if let Err(e) = applied_pub.async_publish(applied).await {
            tracing::warn!(node = "camera_sim", "applied action not sent: {e:?}");
        }
        if last_diag.elapsed() >= diagnostics::PERIOD {
            let now = Instant::now();
            last_diag = now;
            let expected = if cfg.lockstep { 0.0 } else { cfg.rate };
            let applied_hz = commands_in.take_hz(now);
            let mut health = Health::new(&ros.fully_qualified_name())
                .input("commands", applied_hz, commands_in.silent_for(now), 0.0)
                .value("frames out (Hz)", format!("{:.1}", frames_out.take_hz(now)))
                .value("expected frame rate (Hz)", format!("{expected:.1}"))
                .value("steps without a command", steps_missing)
                .value("episode", ep.index)
                .value(
                    "followed commander",
                    format!("{:?}", desk.follower.followed()),
                )
                .rejections(&desk.rejections.counts());
            let period_steps =
                applied_hz * diagnostics::PERIOD.as_secs_f64() + steps_missing as f64;
            if steps_missing as f64 > 0.1 * period_steps {
                health.raise(
                    diagnostics::WARN,
                    format!(
                        "{steps_missing} of the last {period_steps:.0} steps had no command in time"
                    ),
                );
            }
            steps_missing = 0;
            if let Err(e) = diag_pub
                .async_publish(DiagnosticArray::one(health.status()))
                .await
            {
                tracing::debug!(node = "camera_sim", "diagnostics not sent: {e:?}");
            }
        }
        let out = ep.env.step(action);
        ep.step += 1;
        ep.record.record_state(action, out.state, out.terminated);
        if out.done() {
            tracing::info!(
                node = "camera_sim",
                episode = ep.index,
                steps = ep.step,
                terminated = out.terminated,
                commands_missing = ep.record.commands_missing,
                "episode over"
            );
            let next = ep.index + 1;
            let done = std::mem::replace(&mut ep, Episode::start(cfg.seed, next));
            shutter.start_episode(ep.record.seed);
            desk.report.episodes.push(done.record);
            desk.report.episodes_played += 1;
            if cfg.episodes.is_none() && desk.report.episodes.len() > EPISODE_RECORDS_KEPT {
                desk.report.episodes.remove(0);
            }
            desk.pending.clear();
            if cfg
                .episodes
                .is_some_and(|n| desk.report.episodes_played >= n as u64)
            {
                break 'run;
            }
        }
    }
    let stepping = t0.elapsed();
    tokio::time::sleep(WRITER_LINGER).await;
    drop(commands);
    release_paced(vec![
        Box::new(cmd_sub),
        Box::new(image_pub),
        Box::new(info_pub),
        Box::new(true_pub),
        Box::new(applied_pub),
        Box::new(diag_pub),
        Box::new(clock_pub),
    ])
    .await;
    parameter_services.close().await;
    ros.close().await;
    let mut report = desk.report;
    report.rejected = desk.rejections.counts();
    report.image_to_action = desk.latencies.summary();
    report.frames_made_ahead = shutter.taken_ahead();
    report.seconds = stepping.as_secs_f64();
    report.steps_played = steps_played;
    Ok(report)
}

/// How long a secured sim waits after its peers matched before the first frame (above).
const SECURE_SETTLE: Duration = Duration::from_secs(2);

/// Incoming commands and what the sim counts about them.
struct CommandDesk {
    pending: PendingCommands,
    follower: Follower,
    guard: WireGuard,
    report: CameraSimReport,
    rejections: Rejections,
    latencies: Latencies,
    /// When recent frames went out, by stamp (for the image-to-action latency).
    sent: VecDeque<(Time, Instant)>,
    timeline: Timeline,
}

impl CommandDesk {
    const SENT_KEPT: usize = 64;

    fn new(cfg: &CameraSimConfig, departures: &Departures) -> Result<Self> {
        Ok(Self {
            pending: PendingCommands::default(),
            follower: cfg.guard.follower(&cfg.action_topic, departures),
            guard: cfg.guard.clone(),
            report: CameraSimReport::default(),
            rejections: Rejections::default(),
            latencies: Latencies::default(),
            sent: VecDeque::new(),
            timeline: Timeline::open("camera_sim", &cfg.timeline, cfg.use_sim_time)?,
        })
    }

    fn sent(&mut self, stamp: Time) {
        if self.sent.len() == Self::SENT_KEPT {
            self.sent.pop_front();
        }
        self.sent.push_back((stamp, Instant::now()));
    }

    fn receive(
        &mut self,
        msg: super::middleware::Received<CartPoleAction>,
        ep: &Episode,
        now: Time,
    ) {
        let (cmd, info) = match msg {
            Ok(m) => m,
            Err(e) => {
                self.rejections
                    .reject("camera_sim", "undecodable command", &format_args!("{e:?}"));
                return;
            }
        };
        let gid = info.publisher_gid();
        if let Err(reason) = self.follower.admit(gid, Instant::now()) {
            self.rejections.reject(
                "camera_sim",
                reason,
                &format_args!("a command from {gid:?}"),
            );
            return;
        }
        if self.guard.from_the_future(cmd.header.stamp, now) {
            self.rejections.reject(
                "camera_sim",
                FUTURE_STAMP,
                &format_args!("a command stamped {:?}", cmd.header.stamp),
            );
            return;
        }
        match self.pending.file(&cmd, ep.index, ep.step) {
            CommandFate::Booked => {
                if let Some((_, at)) = self.sent.iter().find(|(t, _)| *t == cmd.header.stamp) {
                    self.latencies.add(at.elapsed());
                    self.timeline.mark(cmd.header.stamp, "command_received");
                }
            }
            CommandFate::Late => self.report.commands_late += 1,
            CommandFate::AfterEpisode => self.report.commands_after_episode += 1,
            CommandFate::Rejected(reason) => self.rejections.reject(
                "camera_sim",
                reason,
                &format_args!(
                    "episode {} step {} action {}",
                    cmd.episode, cmd.step, cmd.action
                ),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sim_config_defaults_are_the_flags_defaults() {
        crate::flag_values::assert_default_is_the_flags::<CameraSimConfig>(&[]);
    }

    fn cmd(episode: u32, step: u64, action: u8) -> CartPoleAction {
        CartPoleAction {
            header: Header::default(),
            step,
            episode,
            action,
        }
    }

    #[test]
    fn commands_are_booked_for_their_step_and_checked() {
        let mut b = PendingCommands::default();
        assert_eq!(b.file(&cmd(2, 5, 1), 2, 5), CommandFate::Booked);
        assert_eq!(b.file(&cmd(2, 5, 0), 2, 5), CommandFate::Booked); // duplicate: first one wins
        assert_eq!(b.file(&cmd(2, 4, 0), 2, 5), CommandFate::Late);
        assert_eq!(b.file(&cmd(1, 9, 0), 2, 5), CommandFate::AfterEpisode);
        assert!(matches!(
            b.file(&cmd(7, 5, 0), 2, 5),
            CommandFate::Rejected(_)
        ));
        assert!(matches!(
            b.file(&cmd(2, 5, 2), 2, 5),
            CommandFate::Rejected(_)
        ));
        assert!(matches!(
            b.file(&cmd(2, 500, 0), 2, 5),
            CommandFate::Rejected(_)
        ));
        assert_eq!(b.take(5), Some(1));
        assert_eq!(b.take(5), None);
    }

    #[test]
    fn episodes_start_like_the_evaluation_loop() {
        let ep = Episode::start(0, 3);
        let mut env = CartPoleEnv::new(episode_seed(0, 3));
        assert_eq!(ep.record.states[0], env.reset().to_array());
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #[test]
            fn any_command_is_filed_or_refused_without_panic_or_growth(
                cmds in proptest::collection::vec((any::<u32>(), any::<u64>(), any::<u8>()), 0..200),
                episode in any::<u32>(),
                next_step in any::<u64>(),
            ) {
                let mut b = PendingCommands::default();
                for (e, step, action) in cmds {
                    let _ = b.file(&cmd(e, step, action), episode, next_step);
                    prop_assert!(b.by_step.len() as u64 <= PendingCommands::MAX_AHEAD + 1);
                }
                let _ = b.take(next_step);
                prop_assert!(b.by_step.keys().all(|s| *s > next_step));
            }
        }
    }
}
