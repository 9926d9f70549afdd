//! `cartpole train-estimator`: train, then install the best checkpoint as a model directory.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use super::device::{DeviceKind, device};
use crate::estimator::model_dir::{CONFIG_FILE, WEIGHTS_FILE};
use crate::estimator::train::{TrainConfig, train};
use crate::eval::training_plots::plot_estimator_history;
use crate::model_io::{Shipped, resolve, resolve_filter_noise};
use crate::perception::StepKey;
use crate::perception::self_calibration::CameraFront;

#[derive(Args, Debug)]
pub struct TrainEstimatorArgs {
    #[command(flatten)]
    pub train: TrainConfig,
    /// Where the trained model directory goes (model.bpk + model_config.json + report); default:
    /// `model/` in the run directory, so runs with different `--run-dir`s never overwrite each
    /// other's model.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "flex")]
    pub device: DeviceKind,
}

pub fn train_estimator(args: &TrainEstimatorArgs) -> Result<()> {
    let dev = device(args.device)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.train.run_dir.join("model"));
    let loss_plot = args.train.run_dir.join("loss.png");
    let outcome = train(&args.train, &dev, &mut |history| {
        plot_estimator_history(&loss_plot, history)
    })?;
    std::fs::create_dir_all(&out)?;
    // The best checkpoint, with the run directory's model_config.json beside it.
    let (config, model) =
        crate::estimator::model_dir::load_estimator_and_config(&outcome.model_path, &dev)?;
    crate::estimator::model_dir::save_estimator(&model, &config, &out)?;
    let report = serde_json::json!({
        "train_config": args.train,
        "best": outcome.best,
        "evaluations": outcome.history.len(),
        "train_seconds": outcome.train_seconds,
        "weights": WEIGHTS_FILE,
        "config": CONFIG_FILE,
    });
    crate::atomic_file::write(
        out.join("training_report.json"),
        serde_json::to_string_pretty(&report)? + "\n",
    )?;
    if let Some(b) = &outcome.best {
        println!(
            "best at {} windows: val RMSE % x {:.2} x_dot {:.2} theta {:.2} theta_dot {:.2}; model in {}",
            b.windows,
            b.val_rmse_pct[0],
            b.val_rmse_pct[1],
            b.val_rmse_pct[2],
            b.val_rmse_pct[3],
            out.display()
        );
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct EstimateArgs {
    /// The action applied after each frame, comma separated (as many as frames; a model of the
    /// current target does not use the last).
    #[arg(long, value_parser = crate::cli::simulation::parse_actions, conflicts_with = "bag", required_unless_present = "bag")]
    pub actions: Option<std::vec::Vec<crate::sim::Action>>,
    /// Estimate from a bag (an `.mcap` file or a rosbag2 directory) instead of PNG frames:
    /// images and applied actions pair by stamp as the estimator node pairs them.
    #[arg(long)]
    pub bag: Option<PathBuf>,
    /// The bag's image topic (`sensor_msgs/Image` or `CompressedImage`); default: its only one.
    #[arg(long, requires = "bag")]
    pub image_topic: Option<String>,
    /// The bag's applied-action topic; default: its only one (or the one named
    /// `*applied_action`).
    #[arg(long, requires = "bag")]
    pub action_topic: Option<String>,
    /// A topic of measured states (`cartpole_msgs/CartPoleState`, e.g. from encoders): score
    /// each estimate against the state of its step (RMSE % on stderr and in `--json`).
    #[arg(long, requires = "bag")]
    pub state_topic: Option<String>,
    /// A calibrated camera file (`cartpole calibrate`): frames are cut through its window.
    #[arg(long, conflicts_with = "crop")]
    pub camera: Option<PathBuf>,
    /// Without `--camera` or `--crop`, frames of 300x200 and more are seen through the
    /// calibration the estimator learns from the first 10 s of them (docs/cameras.md); false
    /// keeps them as they are.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub self_calibrate: bool,
    /// Without `--crop`, frames of 300x200 and more have the static wall behind the cart
    /// learnt from their first 10 s and replaced by the white wall the estimator reads best
    /// (docs/cameras.md); false keeps the wall as it is.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub flatten_wall: bool,
    /// With `--bag`: write the summary (counts, RMSE %) as JSON here.
    #[arg(long, requires = "bag")]
    pub json: Option<PathBuf>,
    /// Estimator model directory; default: the shipped one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Crop X,Y,W,H (pixels) applied before the resize to 64x64.
    #[arg(long)]
    pub crop: Option<crate::vision::Crop>,
    /// `ekf`: also print the filtered state and its covariance.
    #[arg(long, value_enum, default_value = "none")]
    pub filter: crate::filter::FilterKind,
    /// The EKF's noise model; default: `filter.json` beside the estimator.
    #[arg(long)]
    pub filter_noise: Option<PathBuf>,
    /// Frames in time order (PNG, any size).
    #[arg(required_unless_present = "bag", conflicts_with = "bag")]
    pub frames: Vec<PathBuf>,
}

/// One estimate as a JSON line: the state of step `step` (and `episode`), with the filtered
/// state and its covariance under `--filter ekf`.
fn estimate_line(e: &crate::perception::Estimate, extra: serde_json::Value) -> serde_json::Value {
    let mut line = match e.covariance {
        Some(covariance) => serde_json::json!({
            "step": e.key.step, "state": e.learned, "filtered": e.state, "covariance": covariance,
        }),
        None => serde_json::json!({"step": e.key.step, "state": e.state}),
    };
    if let (Some(l), serde_json::Value::Object(x)) = (line.as_object_mut(), extra) {
        l.extend(x);
    }
    line
}

/// `estimate`'s frames to the model: a crop, a calibrated camera's window, or neither and the
/// calibration it learns itself.
fn camera_front(args: &EstimateArgs) -> Result<CameraFront> {
    let window = crate::perception::calibration::window_of(args.camera.as_deref())?;
    Ok(CameraFront::new(
        args.crop,
        window,
        args.self_calibrate,
        args.flatten_wall,
    ))
}

fn estimate_from_bag(args: &EstimateArgs, bag: &std::path::Path) -> Result<()> {
    use std::io::Write;
    let model = resolve(args.model.as_deref(), Shipped::Estimator);
    let perception = crate::perception::load(&model, args.filter, args.filter_noise.as_deref())?;
    let topics = crate::ros::bag_estimate::BagTopics {
        image: args.image_topic.clone(),
        action: args.action_topic.clone(),
        state: args.state_topic.clone(),
    };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let report = crate::ros::bag_estimate::estimate_bag(
        bag,
        &topics,
        camera_front(args)?,
        perception,
        &mut |due, measured| {
            let mut extra = serde_json::json!({
                "episode": due.estimate.key.episode,
                "stamp_ns": due.stamp.as_nanos(),
            });
            if let Some(m) = measured {
                extra["measured"] = serde_json::json!(m);
            }
            writeln!(out, "{}", estimate_line(&due.estimate, extra))?;
            Ok(())
        },
    )?;
    eprintln!(
        "{}: {} frames on {}, {} actions on {}, {} estimates ({} pairs; {} frames and {} actions unpaired)",
        bag.display(),
        report.frames,
        report.image_topic,
        report.actions,
        report.action_topic,
        report.estimates,
        report.pairing.pairs,
        report.pairing.frames_unpaired,
        report.pairing.actions_unpaired,
    );
    for (reason, n) in &report.rejected {
        eprintln!("  rejected: {n} x {reason}");
    }
    if let Some(r) = report.rmse_pct {
        eprintln!(
            "RMSE % of range against {} ({} estimates): x {:.2}  x_dot {:.2}  theta {:.2}  theta_dot {:.2}",
            report.state_topic.as_deref().unwrap_or("-"),
            report.scored,
            r[0],
            r[1],
            r[2],
            r[3]
        );
    }
    if let Some(r) = report.rmse_pct_in_view.filter(|_| report.out_of_view > 0) {
        eprintln!(
            "  {} with the cart partly outside the image; the other {}: x {:.2}  x_dot {:.2}  theta {:.2}  theta_dot {:.2}",
            report.out_of_view,
            report.scored - report.out_of_view,
            r[0],
            r[1],
            r[2],
            r[3]
        );
    }
    if let Some(path) = &args.json {
        crate::atomic_file::write(path, serde_json::to_string_pretty(&report)? + "\n")?;
    }
    Ok(())
}

/// One JSON line per estimate, as perception gives it for frames of one episode: the state of
/// step `step` (k + 1 after action k for a model of the paper's target, k, frame k's own, for
/// one of the current target, which does not use the action after the newest frame), with the
/// filtered state and its covariance under `--filter ekf`.
pub fn estimate(args: &EstimateArgs) -> Result<()> {
    use std::io::Write;
    if let Some(bag) = &args.bag {
        return estimate_from_bag(args, bag);
    }
    let actions = args.actions.as_deref().unwrap_or_default();
    anyhow::ensure!(
        actions.len() == args.frames.len(),
        "{} actions for {} frames: give the action applied after each frame",
        actions.len(),
        args.frames.len()
    );
    let model = resolve(args.model.as_deref(), Shipped::Estimator);
    let mut perception =
        crate::perception::load(&model, args.filter, args.filter_noise.as_deref())?;
    let mut front = camera_front(args)?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut frame = [0u8; crate::vision::FRAME_BYTES];
    for (k, (path, &a)) in args.frames.iter().zip(actions).enumerate() {
        let img = crate::vision::RgbImage::load_png(path)?;
        front
            .to_frame64_into(&img, &mut frame)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let key = StepKey::new(0, k as u64);
        let due = [perception.frame(key, &frame), perception.action(key, a)];
        for e in due.into_iter().flatten() {
            let line = estimate_line(&e, serde_json::json!({"window_end": k}));
            writeln!(out, "{line}")?;
        }
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct EvaluateEstimatorArgs {
    /// Estimator model directory; default: the shipped one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Random-action episodes per kind of start.
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Directory for the true-vs-estimate PNGs.
    #[arg(long, default_value = "runs/evaluate_estimator")]
    pub plots: PathBuf,
    /// Also report the EKF over the estimate.
    #[arg(long, value_enum, default_value = "none")]
    pub filter: crate::filter::FilterKind,
    /// The EKF's noise model; default: `filter.json` beside the estimator.
    #[arg(long)]
    pub filter_noise: Option<PathBuf>,
    #[command(flatten)]
    pub corruption: crate::sim::corruption::CorruptionArgs,
    /// Look through this camera (`docs/cameras.md`): pose, background, light, blur, noise,
    /// JPEG. Frames are rendered at 600x400 through it and area-resized.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// With `--camera`: the wall behind the cart is learnt from the first 10 s of frames and
    /// replaced by the white wall the estimator reads best, as the estimator node does
    /// (docs/cameras.md); false keeps it as the camera sees it.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub flatten_wall: bool,
}

pub fn evaluate_estimator(args: &EvaluateEstimatorArgs) -> Result<()> {
    use crate::eval::estimator_eval::{StartKind, random_action_episodes};
    use crate::perception::closed_loop::Observer;
    args.corruption.validate()?;
    let model = resolve(args.model.as_deref(), Shipped::Estimator);
    let est = crate::perception::load_estimator(&model)?;
    let noise = match args.filter {
        crate::filter::FilterKind::None => None,
        crate::filter::FilterKind::Ekf => Some(crate::filter::noise::load(&resolve_filter_noise(
            args.filter_noise.as_deref(),
            &model,
        ))?),
    };
    let corruption = (!args.corruption.is_clean())
        .then(|| crate::sim::corruption::FrameCorruption::new(args.corruption, args.seed));
    let (camera, window) =
        crate::perception::calibration::simulated_camera(args.camera.as_deref())?.unzip();
    let window = window.flatten();
    if let Some(path) = &args.camera {
        let calibrated = if window.is_some() {
            ", through its calibrated window"
        } else {
            ""
        };
        println!("camera: {}{calibrated}", path.display());
    }
    let mut observer = Observer::estimated(est)
        .with_corruption(corruption)
        .with_camera(camera.clone(), window, args.flatten_wall, args.seed);
    if !args.corruption.is_clean() {
        println!(
            "camera: {:.0} % of frames dropped, pixel noise sigma {} levels",
            100.0 * args.corruption.drop_frames,
            args.corruption.pixel_noise
        );
    }
    let mut results = Vec::new();
    std::fs::create_dir_all(&args.plots)?;
    println!(
        "{:<44} {:>8} {:>8} {:>8} {:>9}",
        "RMSE % of range, random actions", "x", "x_dot", "theta", "theta_dot"
    );
    for start in [StartKind::Default, StartKind::Targeted] {
        let (eval, ts, back) = random_action_episodes(observer, start, args.seed, args.episodes);
        observer = back;
        let r = eval.rmse_pct;
        println!(
            "{:<44} {:>8.2} {:>8.2} {:>8.2} {:>9.2}",
            format!(
                "{start:?} resets ({} episodes, {} steps)",
                eval.episodes, eval.steps
            ),
            r.x,
            r.x_dot,
            r.theta,
            r.theta_dot
        );
        let mut filtered_json = serde_json::Value::Null;
        if let Some(n) = &noise {
            let (acc, nees) = crate::filter::fit::replay_figures(&ts, n);
            let f = acc.rmse_pct();
            println!(
                "{:<44} {:>8.2} {:>8.2} {:>8.2} {:>9.2}   (mean NEES {nees:.2})",
                "  + EKF", f[0], f[1], f[2], f[3]
            );
            filtered_json =
                serde_json::json!({"rmse_pct": f, "steps": acc.count(), "mean_nees": nees});
        }
        if let Some(t) = ts.iter().max_by_key(|t| t.length()) {
            let path = args
                .plots
                .join(format!("{start:?}_episode.png").to_lowercase());
            crate::eval::report::plot_trajectory(
                &path,
                t,
                &format!("Estimator on a random-action episode ({start:?} reset)"),
            )?;
        }
        results.push(serde_json::json!({"estimator": eval, "ekf": filtered_json}));
    }
    println!("plots in {}", args.plots.display());
    if let Some(path) = &args.json {
        crate::atomic_file::write(
            path,
            serde_json::to_string_pretty(&serde_json::json!({
                "random_action": results,
                "corruption": args.corruption,
                "camera": camera,
            }))? + "\n",
        )?;
    }
    Ok(())
}
