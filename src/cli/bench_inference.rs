//! `cartpole bench estimator`: per-frame latency of the streaming estimator (median, p99) and of
//! the greedy policy, one frame at a time as the node runs them (on the calling thread).

use std::path::Path;
use std::time::Instant;

use anyhow::Result;

use crate::control::qnet::QNetConfig;
use crate::sim::camera::{FrameMaker, RenderPath};
use crate::sim::{Action, State};
use crate::vision::FRAME_BYTES;

use crate::metrics::percentile;

pub fn run(model: &Path, frames: usize) -> Result<()> {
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
    times.sort_by(f64::total_cmp);
    policy_times.sort_by(f64::total_cmp);
    filter_times.sort_by(f64::total_cmp);
    println!(
        "{:<44} {:>10} {:>10} {:>10}",
        "per frame, one at a time", "median", "p99", "max"
    );
    println!(
        "{:<44} {:>7.3} ms {:>7.3} ms {:>7.3} ms",
        "estimator push (host path, calling thread)",
        percentile(&times, 0.5),
        percentile(&times, 0.99),
        times[times.len() - 1]
    );
    println!(
        "{:<44} {:>7.2} us {:>7.2} us {:>7.2} us",
        "greedy policy (host MLP)",
        percentile(&policy_times, 0.5),
        percentile(&policy_times, 0.99),
        policy_times[policy_times.len() - 1]
    );
    println!(
        "{:<44} {:>7.2} us {:>7.2} us {:>7.2} us",
        "EKF step (predict + update)",
        percentile(&filter_times, 0.5),
        percentile(&filter_times, 0.99),
        filter_times[filter_times.len() - 1]
    );
    Ok(())
}
