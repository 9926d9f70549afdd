//! `cartpole collect`: the balanced estimator dataset.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::Args;

use crate::estimator::collect::AgentBehaviour;
use crate::estimator::{Binning, CollectConfig, collect};
use crate::sim::ResetRanges;
use crate::sim::camera::RenderPath;

#[derive(Args, Debug)]
pub struct CollectArgs {
    /// Windows to collect.
    #[arg(long, default_value_t = 200_000)]
    pub samples: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Bins per state dimension.
    #[arg(long, default_value_t = 5)]
    pub bins: usize,
    /// Most windows per cell.
    #[arg(long, default_value_t = 4000)]
    pub bin_cap: usize,
    /// Bin range of x, as LO,HI.
    #[arg(long, default_value = "-2.4,2.4", value_parser = parse_range, allow_hyphen_values = true)]
    pub x_range: (f64, f64),
    #[arg(long, default_value = "-3,3", value_parser = parse_range, allow_hyphen_values = true)]
    pub x_dot_range: (f64, f64),
    #[arg(long, default_value = "-0.209,0.209", value_parser = parse_range, allow_hyphen_values = true)]
    pub theta_range: (f64, f64),
    #[arg(long, default_value = "-3,3", value_parser = parse_range, allow_hyphen_values = true)]
    pub theta_dot_range: (f64, f64),
    /// Share of episodes started from a targeted reset.
    #[arg(long, default_value_t = 0.4)]
    pub targeted_fraction: f64,
    /// Targeted reset ranges X_LO,X_HI,XD_LO,XD_HI,TH_LO,TH_HI,THD_LO,THD_HI.
    #[arg(long, default_value = "-1.5,1.5,-3,3,-0.18,0.18,-2.5,2.5", value_parser = parse_reset, allow_hyphen_values = true)]
    pub targeted_ranges: ResetRanges,
    /// How 64x64 frames are made.
    #[arg(long, value_enum, default_value = "direct64")]
    pub render: RenderPath,
    /// Draw a camera per episode from these ranges (TOML, e.g. docs/cameras/randomize.toml):
    /// pose, background, light, blur, noise, JPEG. Frames then render at 600x400 through it.
    #[arg(long)]
    pub camera_randomize: Option<PathBuf>,
    /// With --camera-randomize: the share of episodes seen through their camera's calibrated
    /// window (the track where our renderer shows it, up to a calibration's error), so x and
    /// x_dot can be learnt from them; the others keep their drawn pose and teach only theta
    /// and theta_dot (docs/cameras.md).
    #[arg(long, default_value_t = 0.5, requires = "camera_randomize")]
    pub calibrated_share: f64,
    /// Play the episodes with this DQN agent (a model directory) on the true state instead of
    /// random actions: windows from where a balancing controller keeps the pole.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// With --policy: probability that an action is uniformly random instead of the agent's.
    #[arg(long, default_value_t = 0.2, requires = "policy")]
    pub epsilon: f64,
    /// Build the dataset from a recording of a rig instead (`cartpole record`): its frames, the
    /// actions applied after them and the measured states (docs/own_camera.md). The simulation
    /// flags above do not apply.
    #[arg(long, value_name = "BAG")]
    pub from_bag: Option<PathBuf>,
    /// With --from-bag: the image topic (raw or compressed); default: the bag's only one.
    #[arg(long, requires = "from_bag")]
    pub image_topic: Option<String>,
    /// With --from-bag: the applied-action topic; default: the bag's only one.
    #[arg(long, requires = "from_bag")]
    pub action_topic: Option<String>,
    /// With --from-bag: the measured-state topic; default: the bag's only one (or *true_state).
    #[arg(long, requires = "from_bag")]
    pub state_topic: Option<String>,
    /// With --from-bag: a calibrated camera file (`cartpole calibrate`); frames are cut through
    /// its window, as the estimator node cuts them with the same flag.
    #[arg(long, requires = "from_bag")]
    pub camera: Option<PathBuf>,
    /// With --from-bag: how far (ms) the measured states around a frame's stamp may be for
    /// their interpolation to stand for it.
    #[arg(long, default_value_t = 20.0)]
    pub state_tolerance_ms: f64,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let [lo, hi] = crate::flag_values::parse::<f64, 2>(s)?;
    Ok((lo, hi))
}

fn parse_reset(s: &str) -> Result<ResetRanges, String> {
    let v = crate::flag_values::parse::<f64, 8>(s)?;
    Ok(ResetRanges {
        x: (v[0], v[1]),
        x_dot: (v[2], v[3]),
        theta: (v[4], v[5]),
        theta_dot: (v[6], v[7]),
    })
}

pub fn run(args: &CollectArgs) -> Result<()> {
    if let Some(bag) = &args.from_bag {
        return from_bag(args, bag);
    }
    let ranges = [
        args.x_range,
        args.x_dot_range,
        args.theta_range,
        args.theta_dot_range,
    ];
    let cfg = CollectConfig {
        samples: args.samples,
        seed: args.seed,
        binning: Binning {
            lo: ranges.map(|r| r.0),
            hi: ranges.map(|r| r.1),
            bins: args.bins,
            cap: args.bin_cap,
        },
        targeted_fraction: args.targeted_fraction,
        targeted_ranges: args.targeted_ranges,
        render: args.render,
        camera_ranges: args
            .camera_randomize
            .as_deref()
            .map(crate::sim::CameraRanges::load)
            .transpose()?,
        calibrated_share: args.calibrated_share,
        agent: args.policy.as_ref().map(|policy| AgentBehaviour {
            policy: policy.clone(),
            epsilon: args.epsilon,
        }),
    };
    let t0 = Instant::now();
    let agent = args
        .policy
        .as_deref()
        .map(crate::control::policy::GreedyPolicy::load)
        .transpose()?;
    let ds = collect(
        &cfg,
        agent.as_ref().map(|a| a as &dyn crate::sim::Policy),
        !args.quiet,
    )?;
    let t_collect = t0.elapsed().as_secs_f64();
    ds.save(&args.out)?;
    let png = write_histogram(&ds, args)?;
    let bytes = dir_bytes(&args.out)?;
    let filled = ds.manifest.bin_counts.iter().filter(|&&c| c > 0).count();
    let full = ds
        .manifest
        .bin_counts
        .iter()
        .filter(|&&c| c >= cfg.binning.cap)
        .count();
    tracing::info!(
        samples = ds.len(),
        frames = ds.manifest.frames,
        episodes = ds.manifest.episodes,
        "dataset written to {}",
        args.out.display()
    );
    println!(
        "{} windows from {} episodes, {} frames ({:.2} frames/window); {filled} of {} cells used, {full} full; \
         collected in {t_collect:.1} s, {:.1} s with writing; {:.2} GB on disk; histogram {}",
        ds.len(),
        ds.manifest.episodes,
        ds.manifest.frames,
        ds.manifest.frames as f64 / ds.len() as f64,
        cfg.binning.cells(),
        t0.elapsed().as_secs_f64(),
        bytes as f64 / 1e9,
        png.display()
    );
    Ok(())
}

fn write_histogram(ds: &crate::estimator::Dataset, args: &CollectArgs) -> Result<PathBuf> {
    let hist = crate::eval::training_plots::target_histograms(ds, 25);
    let png = args.out.join("state_histogram.png");
    crate::plot::histograms_png(
        &png,
        &format!("Target states of {} windows", ds.len()),
        &hist,
        2,
    )?;
    Ok(png)
}

fn dir_bytes(dir: &std::path::Path) -> Result<u64> {
    Ok(std::fs::read_dir(dir)?
        .filter_map(|e| e.ok()?.metadata().ok())
        .map(|m| m.len())
        .sum())
}

/// `collect --from-bag`: a recording of a rig as a dataset.
fn from_bag(args: &CollectArgs, bag: &std::path::Path) -> Result<()> {
    use crate::ros::bag_dataset::{BagDatasetConfig, dataset_from_bag};
    let t0 = Instant::now();
    let window = crate::perception::calibration::window_of(args.camera.as_deref())?;
    let pre = crate::vision::Preprocessor::new(None).with_window(window);
    let cfg = BagDatasetConfig {
        topics: crate::ros::bag_estimate::BagTopics {
            image: args.image_topic.clone(),
            action: args.action_topic.clone(),
            state: args.state_topic.clone(),
        },
        state_tolerance_ms: args.state_tolerance_ms,
        binning: Binning {
            bins: args.bins,
            cap: args.bin_cap,
            ..Binning::default()
        },
        camera: args.camera.clone(),
    };
    let (ds, report) = dataset_from_bag(bag, &cfg, pre)?;
    ds.save(&args.out)?;
    let png = write_histogram(&ds, args)?;
    crate::atomic_file::write(
        args.out.join("bag_report.json"),
        serde_json::to_string_pretty(&report)? + "\n",
    )?;
    let source = ds
        .manifest
        .source
        .as_ref()
        .expect("a bag dataset names its source");
    println!(
        "{} windows from {} runs of consecutive steps, {} frames, from {} ({} frames on {}, {} \
         actions on {}, {} states on {}); {} pairs, {} frames without a measured state, {} \
         states interpolated, {} runs under 5 frames left out, {} refused; {:.1} s; \
         histogram {}, report {}",
        ds.len(),
        ds.manifest.episodes,
        ds.manifest.frames,
        bag.display(),
        report.frames,
        source.image_topic,
        report.actions,
        source.action_topic,
        report.states,
        source.state_topic,
        report.pairing.pairs,
        report.frames_without_state,
        report.states_interpolated,
        report.runs_too_short,
        report.rejected.values().sum::<u64>(),
        t0.elapsed().as_secs_f64(),
        png.display(),
        args.out.join("bag_report.json").display()
    );
    Ok(())
}
