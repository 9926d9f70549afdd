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
    /// Play the episodes with this DQN agent (a model directory) on the true state instead of
    /// random actions: windows from where a balancing controller keeps the pole.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// With --policy: probability that an action is uniformly random instead of the agent's.
    #[arg(long, default_value_t = 0.2, requires = "policy")]
    pub epsilon: f64,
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
    let hist = crate::eval::training_plots::target_histograms(&ds, 25);
    let png = args.out.join("state_histogram.png");
    crate::plot::histograms_png(
        &png,
        &format!("Target states of {} windows", ds.len()),
        &hist,
        2,
    )?;
    let bytes: u64 = std::fs::read_dir(&args.out)?
        .filter_map(|e| e.ok()?.metadata().ok())
        .map(|m| m.len())
        .sum();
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
