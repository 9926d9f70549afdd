//! `cartpole bench estimator`: per-frame latency of the streaming estimator (median, p99) and of
//! the greedy policy, one frame at a time as the node runs them (on the calling thread).
//!
//! Back to back, frames find the estimator's 4.6 MB of weights in the caches. A node at 30 Hz
//! does not: between two frames the other processes (RustDDS moving 720 kB frames, the sim)
//! push them out. `--cold-caches` writes a buffer larger than the caches before each frame, so
//! the weights come from memory as they do in a node.

use std::time::Instant;

use anyhow::Result;

use crate::control::qnet::QNetConfig;
use crate::sim::camera::{FrameMaker, RenderPath};
use crate::sim::{Action, State};
use crate::vision::FRAME_BYTES;

use crate::metrics::percentile;

/// Bytes written between frames with cold caches: four times this machine's 8 MB L3, enough
/// for most servers' share of one.
const EVICT_BYTES: usize = 32 << 20;

#[derive(clap::Args, Debug, Clone)]
pub struct BenchEstimatorArgs {
    /// Estimator model directory; default: the shipped one.
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// Frames measured (after 50 of warm-up).
    #[arg(long, default_value_t = 2_000)]
    pub frames: usize,
    /// Push the caches out before each frame (32 MB written), as a node's other work does
    /// between frames at 30 Hz.
    #[arg(long)]
    pub cold_caches: bool,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
}

pub fn run(args: &BenchEstimatorArgs) -> Result<()> {
    let model =
        &crate::model_io::resolve(args.model.as_deref(), crate::model_io::Shipped::Estimator);
    let frames = args.frames.max(1);
    let mut evict = vec![0u8; if args.cold_caches { EVICT_BYTES } else { 0 }];
    let mut est = crate::perception::load_estimator(model)?;
    let mut maker = FrameMaker::new(RenderPath::Direct64);
    let mut frame = [0u8; FRAME_BYTES];
    let mut times = Vec::with_capacity(frames);
    let policy = QNetConfig::new()
        .init(&burn::prelude::Device::flex())
        .to_host();
    let mut policy_times = Vec::with_capacity(frames);
    let mut ekf = crate::filter::Ekf::new(&crate::filter::FilterNoise::default());
    let mut filter_times = Vec::with_capacity(frames);
    for k in 0..frames + 50 {
        let s = State::new(
            0.5 * (k as f64 * 0.01).sin(),
            0.0,
            0.1 * (k as f64 * 0.05).cos(),
            0.0,
        );
        maker.make_into(&s, &mut frame);
        push_out_caches(&mut evict, k);
        let t = Instant::now();
        let out = est.push(
            &frame,
            if k % 2 == 0 {
                Action::PushLeft
            } else {
                Action::PushRight
            },
        );
        let dt = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        std::hint::black_box(policy.greedy(&out.unwrap_or_default().map(|v| v as f32)));
        let dp = t.elapsed().as_secs_f64() * 1e6;
        let a = if k % 2 == 0 {
            Action::PushLeft
        } else {
            Action::PushRight
        };
        let t = Instant::now();
        std::hint::black_box(ekf.step(a, out));
        let df = t.elapsed().as_secs_f64() * 1e6;
        if k >= 50 {
            times.push(dt);
            policy_times.push(dp);
            filter_times.push(df);
        }
    }
    let push = Figures::of(times);
    let policy = Figures::of(policy_times);
    let filter = Figures::of(filter_times);
    println!(
        "{:<44} {:>10} {:>10} {:>10}",
        "per frame, one at a time", "median", "p99", "max"
    );
    println!(
        "{:<44} {:>7.3} ms {:>7.3} ms {:>7.3} ms",
        "estimator push (host path, calling thread)", push.p50, push.p99, push.max
    );
    println!(
        "{:<44} {:>7.2} us {:>7.2} us {:>7.2} us",
        "greedy policy (host MLP)", policy.p50, policy.p99, policy.max
    );
    println!(
        "{:<44} {:>7.2} us {:>7.2} us {:>7.2} us",
        "EKF step (predict + update)", filter.p50, filter.p99, filter.max
    );
    if let Some(path) = &args.json {
        let json = serde_json::json!({
            "frames": frames,
            "cold_caches": args.cold_caches,
            "estimator_push_ms": push,
            "greedy_policy_us": policy,
            "ekf_step_us": filter,
        });
        crate::atomic_file::write(path, serde_json::to_string_pretty(&json)? + "\n")?;
    }
    Ok(())
}

/// One series' median, p99 and maximum, as printed and as written.
#[derive(serde::Serialize)]
struct Figures {
    p50: f64,
    p99: f64,
    max: f64,
}

impl Figures {
    /// Of at least one sample.
    fn of(mut samples: Vec<f64>) -> Self {
        samples.sort_by(f64::total_cmp);
        Self {
            p50: percentile(&samples, 0.5),
            p99: percentile(&samples, 0.99),
            max: samples[samples.len() - 1],
        }
    }
}

/// Writes every cache line of `buffer` (nothing when it is empty), a new value each frame so
/// that no write can be skipped.
fn push_out_caches(buffer: &mut [u8], frame: usize) {
    for line in buffer.chunks_mut(64) {
        line[0] = frame as u8;
    }
    std::hint::black_box(&buffer);
}
