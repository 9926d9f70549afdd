//! The estimator node: the wire around the perception core. It decodes each image and runs the
//! CNN on it as it arrives, pairs images with applied actions by stamp (in either arrival
//! order), hands them to [`Perception`] keyed by the action's (episode, step), and publishes
//! what perception says is due on `/cartpole/estimated_state`. Timing, ring restarts, the
//! filter and refusals of estimates are all perception's; the node decides none of them.
//!
//! With the current target the frame after the newest pair stands for the next step, so its
//! estimate goes out before the action taken on it exists. When an episode ends that frame is
//! the next episode's first (the sim does not publish the terminal frame), so the one state
//! published for the step after an episode's last is not meaningful; the sim discards the
//! command that answers it, as it discards any command for an ended episode.
//!
//! It takes raw images of any supported encoding and size, or compressed ones (JPEG, PNG) with
//! `--image-transport compressed` (`--crop` picks the region a real camera sees the
//! cart in) and rejects bad images and actions with a counted, rate-limited warning.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::middleware::Publisher;
use anyhow::Result;
use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};

use super::clock::RosClock;
use super::context::{ImageTransport, RosNode, release_paced, topics, until_matched};
use super::diagnostics::{self, DiagnosticArray, Health, InputRate, RateWindow};
use super::estimate_stream::{Due, EstimateStream};
use super::guard::{FUTURE_STAMP, WireGuard};
use super::inbox::Inbox;
use super::msgs::{
    CartPoleAction, CartPoleState, CompressedImage, Header, Image, Time, type_names,
};
use super::pairing::{OldFrame, PairingCounts};
use super::params::{self, ParameterServices, ParameterTable, Range};
use super::qos::{self, ReliabilityKind};
use super::ros_args::ParamValue;
use super::stats::{Latencies, LatencySummary, Rejections};
use super::timeline::{Timeline, TimelineArgs, wall_ns};
use crate::filter::FilterKind;
use crate::perception::self_calibration::CameraFront;
use crate::perception::{Perception, PerceptionCounts};
use crate::vision::{
    Crop, FRAME_BYTES, ImageError, MAX_SIDE, compressed_dimensions, decode_compressed,
};

#[derive(clap::Args, Debug, Clone, Serialize, Deserialize)]
pub struct EstimatorNodeConfig {
    /// Estimator model directory; default: the shipped one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Region of interest `X,Y,W,H` in pixels, cut before resizing to 64x64.
    #[arg(long)]
    pub crop: Option<Crop>,
    /// A calibrated camera file (`cartpole calibrate`): frames are cut through its window
    /// (where the track lies and how many pixels make a metre) instead of `--crop`.
    #[arg(long, conflicts_with = "crop")]
    #[serde(default)]
    pub camera: Option<PathBuf>,
    /// Without `--camera` or `--crop`, frames of 300x200 and more are seen through the
    /// calibration the node learns from its first 10 s of them (roll, row, scale and where
    /// the episodes start; docs/cameras.md); false keeps them as they are.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    #[serde(default = "default_true")]
    pub self_calibrate: bool,
    /// Without `--crop`, frames of 300x200 and more have the static wall behind the cart
    /// learnt from their first 10 s and replaced by the white wall the estimator reads best
    /// (docs/cameras.md); false keeps the wall as it is.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    #[serde(default = "default_true")]
    pub flatten_wall: bool,
    /// Image subscription reliability: best effort matches every camera driver; reliable
    /// repairs lost fragments (our sim publishes reliably).
    #[arg(long, value_enum, default_value = "best-effort")]
    pub image_reliability: ReliabilityKind,
    /// Filter over the estimate: `ekf` (the default loop) also fills the published covariance;
    /// `none` publishes the learned estimate as it is (the paper's configuration).
    #[arg(long, value_enum, default_value = "ekf")]
    pub filter: FilterKind,
    /// The paper's configuration: publish the raw learned estimate (`--filter none`).
    #[arg(long, conflicts_with = "filter")]
    #[serde(default)]
    pub paper: bool,
    /// The EKF's noise model; default: `filter.json` beside the estimator model.
    #[arg(long)]
    pub filter_noise: Option<PathBuf>,
    /// How images arrive (image_transport's names): `raw` (`sensor_msgs/Image` on
    /// `--image-topic`) or `compressed` (`sensor_msgs/CompressedImage`, jpeg or png, on
    /// `<image-topic>/compressed`).
    #[arg(long, value_enum, default_value = "raw")]
    #[serde(default)]
    pub image_transport: ImageTransport,
    #[arg(long, default_value = topics::IMAGE)]
    pub image_topic: String,
    #[arg(long, default_value = topics::APPLIED_ACTION)]
    pub applied_action_topic: String,
    #[arg(long, default_value = topics::ESTIMATED_STATE)]
    pub estimated_state_topic: String,
    /// Refuse images with more pixels than this (width x height, read from the header before
    /// any decoding); the default is 4096 x 4096.
    #[arg(long, default_value_t = DEFAULT_MAX_PIXELS)]
    #[serde(default = "default_max_pixels")]
    pub max_image_pixels: u64,
    /// Take "now" from `/clock` (rcl's `use_sim_time`; the camera sim in lockstep publishes
    /// it), for the stale and future-stamp checks.
    #[arg(long)]
    #[serde(default)]
    pub use_sim_time: bool,
    #[command(flatten)]
    #[serde(flatten)]
    pub input_rate: InputRate,
    #[command(flatten)]
    #[serde(flatten)]
    pub guard: WireGuard,
    #[command(flatten)]
    #[serde(flatten)]
    pub timeline: TimelineArgs,
}

const DEFAULT_MAX_PIXELS: u64 = 4096 * 4096;

fn default_max_pixels() -> u64 {
    DEFAULT_MAX_PIXELS
}

fn default_true() -> bool {
    true
}

/// The diagnostics' line on the geometry the node learns of its camera.
fn self_calibration_status(front: &CameraFront) -> String {
    let Some(learner) = front.learner() else {
        return "off (a camera file, a crop or self_calibrate false)".into();
    };
    match learner.calibration() {
        None => format!(
            "{} frames seen, none with the track line and the whole cart (or under 300x200)",
            learner.frames()
        ),
        Some(c) => format!(
            "from {} of {} frames: roll {:.2} deg, {:.1} px per metre, x = 0 at column {:.1} ({})",
            c.track.frames,
            learner.frames(),
            c.track.roll_deg,
            c.track.px_per_m,
            c.track.centre_px,
            match c.track.home_starts {
                0 => "the image's centre".to_string(),
                n => format!("where {n} episodes started"),
            }
        ),
    }
}

/// The diagnostics' line on the wall the node learns behind the cart.
fn wall_status(front: &CameraFront) -> String {
    match front.wall() {
        None => "not learnt (a crop, flatten_wall false, under 300x200, or the cart not found yet)"
            .into(),
        Some(w) if !w.flattening => format!(
            "from {} frames: the reference's own white wall, frames kept as they are",
            w.frames
        ),
        Some(w) => format!(
            "from {} frames: flattened ({:.1} % of the pixels seen bare, noise {:.1})",
            w.frames,
            100.0 * w.known_share,
            w.noise
        ),
    }
}

/// The flags' defaults (a test checks they agree).
impl Default for EstimatorNodeConfig {
    fn default() -> Self {
        Self {
            model: None,
            crop: None,
            camera: None,
            self_calibrate: true,
            flatten_wall: true,
            image_reliability: ReliabilityKind::BestEffort,
            filter: FilterKind::Ekf,
            paper: false,
            filter_noise: None,
            image_transport: ImageTransport::Raw,
            image_topic: topics::IMAGE.into(),
            applied_action_topic: topics::APPLIED_ACTION.into(),
            estimated_state_topic: topics::ESTIMATED_STATE.into(),
            max_image_pixels: DEFAULT_MAX_PIXELS,
            use_sim_time: false,
            input_rate: InputRate::default(),
            guard: WireGuard::default(),
            timeline: TimelineArgs::default(),
        }
    }
}

impl EstimatorNodeConfig {
    /// The filter this node runs (`none` under `--paper`).
    pub fn filter_kind(&self) -> FilterKind {
        crate::perception::filter_for(self.paper, self.filter)
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct EstimatorNodeReport {
    /// Frames and applied actions taken from the followed camera; whatever was refused is in
    /// `rejected`, by reason.
    pub frames_received: u64,
    pub actions_received: u64,
    pub states_published: u64,
    pub pairing: PairingCounts,
    /// What perception saw of the stream: episodes (ring restarts on a new one), step gaps
    /// (ring restarts inside one), refused estimates.
    pub perception: PerceptionCounts,
    pub rejected: BTreeMap<String, u64>,
    /// From receiving the message that completes a window (the paper's target: the action after
    /// the newest frame; the current target: that frame or the action before it) to publishing.
    pub action_to_state: LatencySummary,
    /// Frames taken before the first estimate went out (4 when the first window was whole).
    pub frames_before_first_estimate: Option<u64>,
    /// Without a camera file or crop: the geometry the node learnt from its first frames.
    pub self_calibration: Option<crate::perception::calibration::TrackFit>,
    /// Unless cropped or `flatten_wall` is false: the wall the node learnt behind the cart.
    pub wall: Option<crate::perception::wall::WallFit>,
}

const NODE: &str = "estimator";
/// Each publisher's samples the inboxes keep for the node: what the participant's cache held
/// for all of them before. A camera sends a burst at each episode's start (lockstep: the last
/// frame of one episode, then the next one's first four, none waiting for a command), which a
/// queue of the image reader's depth of 4 did not hold on a busy machine.
const IMAGE_DEPTH: usize = qos::IMAGE_CACHE_SAMPLES as usize;
const ACTION_DEPTH: usize = qos::DEFAULT_CACHE_SAMPLES as usize;
/// Why an inbox dropped a sample.
pub const OVERRUN: &str =
    "not taken in time (a publisher's queue overran while the estimator was busy)";

pub async fn run(
    mut cfg: EstimatorNodeConfig,
    perception: Perception,
    mut shutdown: watch::Receiver<bool>,
    ready: Option<oneshot::Sender<()>>,
) -> Result<EstimatorNodeReport> {
    // A bad camera file or flag fails here, before any DDS traffic.
    let window = crate::perception::calibration::window_of(cfg.camera.as_deref())?;
    cfg.guard.validate()?;
    let mut ros = RosNode::open(NODE)?;
    // The filter can be switched off and on again while the node runs: keep the one it
    // started with.
    let spare_filter = perception.filter().cloned();
    let has_filter = spare_filter.is_some();
    let table = ParameterTable::from_config(&ros.fully_qualified_name(), &cfg)?
        .live(
            "filter",
            None,
            Box::new(move |v| match v {
                ParamValue::String(s) if s == "none" => Ok(()),
                ParamValue::String(s) if s == "ekf" && has_filter => Ok(()),
                ParamValue::String(s) if s == "ekf" => Err(
                    "this estimator started without a filter (--filter none or --paper): \
                     restart it with --filter ekf"
                        .into(),
                ),
                other => Err(format!("filter is ekf or none, not {other:?}")),
            }),
        )
        .live(
            "max_image_pixels",
            Some(Range::Integer(1, 1 << 32)),
            params::any_value(),
        );
    let (parameter_services, mut param_changes) = ParameterServices::start(&mut ros, table)?;
    let clock = RosClock::for_node(&mut ros, cfg.use_sim_time)?;
    let image_qos = qos::image_subscription(cfg.image_reliability);
    let (raw_sub, compressed_sub) = match cfg.image_transport {
        ImageTransport::Raw => (
            Some(Arc::new(ros.subscription_capped::<Image>(
                &cfg.image_topic,
                type_names::IMAGE,
                image_qos,
                qos::IMAGE_CACHE_SAMPLES,
            )?)),
            None,
        ),
        ImageTransport::Compressed => (
            None,
            Some(Arc::new(ros.subscription_capped::<CompressedImage>(
                &cfg.image_transport.topic_of(&cfg.image_topic),
                type_names::COMPRESSED_IMAGE,
                image_qos,
                qos::IMAGE_CACHE_SAMPLES,
            )?)),
        ),
    };
    let action_sub = Arc::new(ros.subscription::<CartPoleAction>(
        &cfg.applied_action_topic,
        type_names::ACTION,
        qos::state_and_action(),
    )?);
    let state_pub = ros.publisher::<CartPoleState>(
        &cfg.estimated_state_topic,
        type_names::STATE,
        qos::state_and_action(),
    )?;
    // One inbox of images whichever transport: raw ones as they are, compressed ones as their
    // bytes, decoded below. Each drained on its own thread (`inbox`: another camera on the
    // topic cannot push this one's frames out of the participant's cache).
    let images = match (&raw_sub, &compressed_sub) {
        (Some(s), _) => Inbox::spawn(&cfg.image_topic, s.clone(), IMAGE_DEPTH, Incoming::Raw)?,
        (_, Some(s)) => Inbox::spawn(
            &cfg.image_topic,
            s.clone(),
            IMAGE_DEPTH,
            Incoming::Compressed,
        )?,
        (None, None) => unreachable!("one transport"),
    };
    let actions = Inbox::spawn(
        &cfg.applied_action_topic,
        action_sub.clone(),
        ACTION_DEPTH,
        std::convert::identity,
    )?;
    let mut ready = ready;

    let diag_pub = ros.publisher::<DiagnosticArray>(
        diagnostics::TOPIC,
        diagnostics::TYPE_NAME,
        qos::state_and_action(),
    )?;
    let mut diag_tick = tokio::time::interval(diagnostics::PERIOD);
    let mut frames_in = RateWindow::default();
    // When the camera falls silent the ERROR goes out at once, not at the next period (as
    // diagnostic_updater's force_update).
    let mut silence_check = tokio::time::interval(Duration::from_millis(100));
    let mut silence_flagged = false;
    if let Some(rig) = &cfg.guard.rig {
        rig.join(state_pub.gid());
    }
    let departures = ros.departures();
    let mut image_follower = cfg.guard.follower(&cfg.image_topic, &departures);
    let mut action_follower = cfg.guard.follower(&cfg.applied_action_topic, &departures);
    let mut front = CameraFront::new(cfg.crop, window, cfg.self_calibrate, cfg.flatten_wall);
    let mut frame = [0u8; FRAME_BYTES];
    let mut publisher = EstimatePublisher {
        state_pub: &state_pub,
        stream: EstimateStream::new(perception),
        report: EstimatorNodeReport::default(),
        rejections: Rejections::default(),
        latencies: Latencies::default(),
        window_latencies: Latencies::default(),
        estimates_out: RateWindow::default(),
        timeline: Timeline::open(NODE, &cfg.timeline, cfg.use_sim_time)?,
    };
    let image_publishers = || {
        raw_sub
            .as_ref()
            .map_or(0, |s| s.get_publisher_count(&ros.node))
            + compressed_sub
                .as_ref()
                .map_or(0, |s| s.get_publisher_count(&ros.node))
    };
    let image_topic = cfg.image_transport.topic_of(&cfg.image_topic);
    let mut matched = Box::pin(until_matched(|| {
        image_publishers() > 0
            && action_sub.get_publisher_count(&ros.node) > 0
            && state_pub.get_subscription_count(&ros.node) > 0
            && ros.rig_discovered(
                cfg.guard.rig.as_ref(),
                &[&image_topic, &cfg.applied_action_topic],
                &[&cfg.estimated_state_topic],
            )
    }));
    tracing::info!(
        node = NODE,
        transport = ?cfg.image_transport,
        "estimating {} + {} -> {}",
        cfg.image_topic,
        cfg.applied_action_topic,
        cfg.estimated_state_topic
    );

    loop {
        tokio::select! {
            msg = images.next() => {
                let received = Instant::now();
                let received_ns = wall_ns();
                let (img, info) = match msg {
                    Ok(m) => m,
                    Err(e) => {
                        publisher.rejections.reject(NODE, "undecodable image message", &e);
                        continue;
                    }
                };
                // Who, when and how big, before any decoding: a refused frame costs nothing.
                let gid = info.publisher_gid();
                if let Err(reason) = image_follower.admit(gid, received) {
                    publisher.rejections.reject(NODE, reason, &format_args!("an image from {gid:?}"));
                    continue;
                }
                frames_in.add(received);
                silence_flagged = false;
                let stamp = img.stamp();
                // A frame already here again (a lockstep camera's resend) is not one more
                // frame received; a late one is.
                let old = publisher.stream.refuse_old_frame(stamp);
                if old == Some(OldFrame::Repeated) {
                    continue;
                }
                publisher.report.frames_received += 1;
                if old.is_some() {
                    continue;
                }
                if cfg.guard.from_the_future(stamp, clock.now()) {
                    publisher.rejections.reject(NODE, FUTURE_STAMP, &format_args!("an image stamped {stamp:?}"));
                    continue;
                }
                publisher.timeline.mark_at(stamp, "received", received_ns);
                if let Err(e) = img.check_size(cfg.max_image_pixels) {
                    publisher.rejections.reject(NODE, e.reason(), &e);
                    continue;
                }
                // Decoding and the CNN are 0.2-1.5 ms of CPU (more for large or rolled frames):
                // off the reactor, so the other tasks on this runtime (the DDS spinner, other
                // nodes of a launch) keep running.
                let encoded = tokio::task::block_in_place(|| {
                    img.into_rgb()
                        .and_then(|rgb| front.to_frame64_into(&rgb, &mut frame))
                        .map(|()| {
                            if front.take_view_change() {
                                publisher.stream.perception.view_changed();
                            }
                            publisher.timeline.mark(stamp, "decoded");
                            let features = publisher.stream.perception.encode(&frame);
                            publisher.timeline.mark(stamp, "cnn");
                            features
                        })
                });
                match encoded {
                    Ok(features) => {
                        let due = publisher.stream.frame(stamp, features);
                        publisher.publish(due, received).await;
                    }
                    Err(e) => publisher.rejections.reject(NODE, e.reason(), &e),
                }
            }
            msg = actions.next() => {
                let received = Instant::now();
                let (a, info) = match msg {
                    Ok(m) => m,
                    Err(e) => {
                        publisher.rejections.reject(NODE, "undecodable action message", &format_args!("{e:?}"));
                        continue;
                    }
                };
                let gid = info.publisher_gid();
                if let Err(reason) = action_follower.admit(gid, received) {
                    publisher.rejections.reject(NODE, reason, &format_args!("an applied action from {gid:?}"));
                    continue;
                }
                publisher.report.actions_received += 1;
                if cfg.guard.from_the_future(a.header.stamp, clock.now()) {
                    publisher.rejections.reject(NODE, FUTURE_STAMP, &format_args!("an applied action stamped {:?}", a.header.stamp));
                    continue;
                }
                let (step, action) = (a.step, a.action);
                match publisher.stream.action(a) {
                    Some(due) => publisher.publish(due, received).await,
                    None => publisher.rejections.reject(NODE, "action out of range", &format_args!("applied action {action} at step {step}")),
                }
            }
            _ = silence_check.tick(), if !silence_flagged => {
                if frames_in.silent_for(Instant::now()).is_some_and(|s| s >= diagnostics::SILENCE_ERROR) {
                    silence_flagged = true;
                    diag_tick.reset_immediately();
                }
            }
            _ = diag_tick.tick() => {
                publisher.count_overruns(&images, &actions);
                let now = Instant::now();
                let status = Health::new(&ros.fully_qualified_name())
                    .input("frames", frames_in.take_hz(now), frames_in.silent_for(now), cfg.input_rate.expected_rate_hz)
                    .value("estimates out (Hz)", format!("{:.1}", publisher.estimates_out.take_hz(now)))
                    .latency(&publisher.window_latencies.take_summary())
                    .value("filter", if publisher.stream.perception.has_filter() { "ekf" } else { "none" })
                    .value("filter NIS, mean over the period (4 when consistent)", publisher.stream.perception.take_filter_consistency().map_or("-".into(), |c| format!("{:.2} over {} estimates", c.mean_nis, c.count)))
                    .value("model", cfg.model.as_ref().map_or("shipped".into(), |m| m.display().to_string()))
                    .value("self-calibration", self_calibration_status(&front))
                    .value("wall", wall_status(&front))
                    .value("followed camera", format!("{:?}", image_follower.followed()))
                    .value("followed actuator", format!("{:?}", action_follower.followed()))
                    .rejections(&publisher.rejections.counts())
                    .status();
                if let Err(e) = diag_pub.async_publish(DiagnosticArray::one(status)).await {
                    tracing::debug!(node = NODE, "diagnostics not sent: {e:?}");
                }
            }
            _ = &mut matched, if ready.is_some() => {
                let _ = ready.take().expect("checked").send(());
            }
            Some(change) = param_changes.recv() => match change.name.as_str() {
                // The stream starts over with the new filter (from the next fourth frame).
                "filter" => publisher.stream.perception.set_filter(match change.value.choice() {
                    Some(FilterKind::Ekf) => spare_filter.clone(),
                    _ => None,
                }),
                "max_image_pixels" => {
                    cfg.max_image_pixels = change.value.as_i64().expect("checked: an integer") as u64;
                }
                _ => {}
            },
            _ = shutdown.changed() => break,
        }
    }
    publisher.count_overruns(&images, &actions);
    let mut report = publisher.finish();
    report.self_calibration = front
        .learner()
        .and_then(|l| l.calibration())
        .map(|c| c.track);
    report.wall = front.wall();
    drop(matched);
    images.close().await;
    actions.close().await;
    release_paced(vec![
        Box::new(raw_sub),
        Box::new(compressed_sub),
        Box::new(action_sub),
        Box::new(state_pub),
        Box::new(diag_pub),
    ])
    .await;
    clock.close().await;
    parameter_services.close().await;
    ros.close().await;
    Ok(report)
}

/// An image as it came off the wire.
enum Incoming {
    Raw(Image),
    Compressed(CompressedImage),
}

impl Incoming {
    fn stamp(&self) -> Time {
        match self {
            Incoming::Raw(i) => i.header.stamp,
            Incoming::Compressed(c) => c.header.stamp,
        }
    }

    /// Refuses an image whose header names more pixels than `max_pixels`, or a bad
    /// `is_bigendian` flag, before any decoding.
    fn check_size(&self, max_pixels: u64) -> Result<(), ImageError> {
        let (width, height) = match self {
            Incoming::Raw(img) => {
                if img.is_bigendian > 1 {
                    return Err(ImageError::BadEndianFlag(img.is_bigendian));
                }
                (img.width, img.height)
            }
            Incoming::Compressed(c) => compressed_dimensions(&c.format, &c.data)?,
        };
        if width > MAX_SIDE || height > MAX_SIDE {
            return Err(ImageError::TooLarge { width, height });
        }
        if width as u64 * height as u64 > max_pixels {
            return Err(ImageError::TooManyPixels {
                width,
                height,
                limit: max_pixels,
            });
        }
        Ok(())
    }

    fn into_rgb(self) -> Result<crate::vision::RgbImage, ImageError> {
        match self {
            Incoming::Raw(img) => img.into_rgb(),
            Incoming::Compressed(c) => decode_compressed(&c.format, &c.data),
        }
    }
}

/// Perception behind the publisher, and the node's books on what it did.
struct EstimatePublisher<'a> {
    state_pub: &'a Publisher<CartPoleState>,
    stream: EstimateStream,
    report: EstimatorNodeReport,
    rejections: Rejections,
    latencies: Latencies,
    /// This diagnostics period's latencies and estimates.
    window_latencies: Latencies,
    estimates_out: RateWindow,
    timeline: Timeline,
}

impl EstimatePublisher<'_> {
    /// Publishes what perception made due, stamped with the newest frame it used; logs what it
    /// refused.
    async fn publish(&mut self, due: Vec<Due>, received: Instant) {
        for refusal in self.stream.perception.take_refusals() {
            self.rejections.reject(NODE, refusal.reason(), &refusal);
        }
        // The GRU and the filter ran just now, in that order, for what is due.
        let timing = self.stream.perception.take_timing();
        if self.timeline.is_on() {
            let now = wall_ns();
            for d in &due {
                let gru_end = now - timing.filter.as_nanos() as i64;
                self.timeline.mark_at(d.stamp, "gru", gru_end);
                self.timeline.mark_at(d.stamp, "ekf", now);
            }
        }
        for Due { estimate: e, stamp } in due {
            let mut msg =
                CartPoleState::new(Header::new(stamp), e.key.step, e.key.episode, e.state);
            msg.covariance = e.covariance.unwrap_or([0.0; 16]);
            if self.report.frames_before_first_estimate.is_none() {
                self.report.frames_before_first_estimate = Some(self.report.frames_received);
            }
            match self.state_pub.async_publish(msg).await {
                Ok(()) => {
                    self.report.states_published += 1;
                    self.estimates_out.add(Instant::now());
                    self.timeline.mark(stamp, "state_published");
                }
                Err(e) => tracing::warn!(node = NODE, "estimate not sent: {e:?}"),
            }
            self.latencies.add(received.elapsed());
            self.window_latencies.add(received.elapsed());
        }
    }

    /// Counts the samples the inboxes dropped unread since the last call: once a diagnostics
    /// period (they show there) and at the end, off the per-frame path.
    fn count_overruns(&mut self, images: &Inbox<Incoming>, actions: &Inbox<CartPoleAction>) {
        for (n, what) in [
            (images.take_overrun(), "images"),
            (actions.take_overrun(), "applied actions"),
        ] {
            let detail = format_args!("{n} {what} dropped unread");
            self.rejections.reject_n(NODE, OVERRUN, n, &detail);
        }
    }

    /// The report, with the rejection counts, perception's counts and latencies filled in.
    fn finish(self) -> EstimatorNodeReport {
        let mut report = self.report;
        report.rejected = self.rejections.counts();
        report.pairing = self.stream.pairing_counts();
        report.perception = self.stream.perception.counts();
        report.action_to_state = self.latencies.summary();
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimator_config_defaults_are_the_flags_defaults() {
        crate::flag_values::assert_default_is_the_flags::<EstimatorNodeConfig>(&[]);
    }
}
