//! Where the estimate's theta error comes from, with the errors kept out of the loop: our
//! full-state agent balances on the true state while the shipped estimator, the same estimator
//! on mirrored frames, and the EKF run alongside.
//!
//! - Mirrored frames (left-right, actions swapped, the estimate negated back) are a second look
//!   at the same scene. Averaging the two estimates (test-time mirroring) could only help if
//!   their errors differed; they are ~0.97 correlated. (The pole's pixel steps fall at the same
//!   angles either way, so this does not test the ~6 mrad steps of `theta_resolution`.)
//! - The EKF averages the white part of the error away, but a bias that persists over an
//!   episode ends up amplified on the pole's unstable mode (theta_dot = omega theta): the filter
//!   must keep pulling that mode back against its growth.
//!
//! `cargo run --release --example error_structure [EPISODES]` (default 20, episodes of seed 1000)

use std::path::Path;

use cartpole::control::closed_loop::{ClosedLoop, Observer};
use cartpole::control::policy::GreedyPolicy;
use cartpole::estimator::collect::{FrameMaker, RenderPath};
use cartpole::estimator::stream::StreamingEstimator;
use cartpole::eval::metrics::RmseAccumulator;
use cartpole::eval::rollout::episode_seed;
use cartpole::sim::dynamics::{GRAVITY, HALF_POLE_LENGTH, MASS_POLE, TOTAL_MASS};
use cartpole::sim::{Action, CartPoleEnv, State};
use cartpole::vision::{FRAME_BYTES, FRAME_SIDE};

/// The estimate of the mirrored scene, mirrored back.
struct MirroredEstimator {
    estimator: StreamingEstimator,
    frames: FrameMaker,
    frame: Vec<u8>,
    mirrored: Vec<u8>,
}

impl MirroredEstimator {
    /// Frame of `s` and the action applied after it, as the closed loop feeds its estimator.
    fn push(&mut self, s: &State, a: Action) -> Option<[f64; 4]> {
        self.frames.make_into(s, &mut self.frame);
        let row = FRAME_SIDE * 3;
        for (dst, src) in self.mirrored.chunks_mut(row).zip(self.frame.chunks(row)) {
            for (d, p) in dst.chunks_mut(3).zip(src.chunks(3).rev()) {
                d.copy_from_slice(p);
            }
        }
        let swapped = match a {
            Action::PushLeft => Action::PushRight,
            Action::PushRight => Action::PushLeft,
        };
        let frame: &[u8; FRAME_BYTES] = self.mirrored.as_slice().try_into().expect("64x64x3");
        self.estimator.push(frame, swapped).map(|e| e.map(|v| -v))
    }
}

/// Per-step errors (estimate - truth) of one source over one episode.
type Errors = Vec<[f64; 4]>;

fn rms_pct(errors: &[Errors]) -> [f64; 4] {
    let mut acc = RmseAccumulator::default();
    errors.iter().flatten().for_each(|e| acc.add(&[0.0; 4], e));
    acc.rmse_pct()
}

fn correlation(a: &[Errors], b: &[Errors], d: usize) -> f64 {
    let pairs = || a.iter().flatten().zip(b.iter().flatten());
    let (ab, aa, bb) = pairs().fold((0.0, 0.0, 0.0), |(ab, aa, bb), (x, y)| {
        (ab + x[d] * y[d], aa + x[d] * x[d], bb + y[d] * y[d])
    });
    ab / (aa * bb).sqrt()
}

fn episode_means(errors: &[Errors]) -> Vec<[f64; 4]> {
    errors
        .iter()
        .map(|e| std::array::from_fn(|d| e.iter().map(|v| v[d]).sum::<f64>() / e.len() as f64))
        .collect()
}

/// Least-squares slope of y on x through the origin.
fn slope(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>() / x.iter().map(|a| a * a).sum::<f64>()
}

fn main() -> anyhow::Result<()> {
    let episodes: usize = std::env::args().nth(1).map_or(Ok(20), |s| s.parse())?;
    let estimator_dir = Path::new("models/estimator");
    let policy = GreedyPolicy::load(Path::new("models/dqn_full_state"))?;
    let noise = cartpole::filter::noise::load(&estimator_dir.join("filter.json"))?;
    let estimator = cartpole::cli::control_cmds::streaming_estimator(estimator_dir)?;
    let mut observer =
        Observer::estimated(estimator).with_filter(Some(cartpole::filter::Ekf::new(&noise)));
    let mut mirror = MirroredEstimator {
        estimator: cartpole::cli::control_cmds::streaming_estimator(estimator_dir)?,
        frames: FrameMaker::new(RenderPath::Direct64),
        frame: vec![0; FRAME_BYTES],
        mirrored: vec![0; FRAME_BYTES],
    };
    // The first steps after the warm-up are the filter's start-up transient.
    const SKIP: usize = 20;
    let (mut raw, mut mirrored, mut filtered) = (Vec::new(), Vec::new(), Vec::new());
    for ep in 0..episodes {
        let mut lp = ClosedLoop::new(CartPoleEnv::new(episode_seed(1000, ep)), observer);
        let start = lp.env.reset();
        mirror.estimator.reset();
        let (mut s, mut m) = (start, None);
        for (a, step) in lp.begin_episode(start) {
            m = mirror.push(&s, a);
            s = step.state;
        }
        let (mut r, mut mi, mut f) = (Errors::new(), Errors::new(), Errors::new());
        for k in 0..500 {
            let a = policy.act(&s.to_array());
            m = mirror.push(&s, a).or(m);
            let step = lp.step(a);
            s = step.state;
            let t = s.to_array();
            let err = |e: [f64; 4]| std::array::from_fn(|d| e[d] - t[d]);
            if let (true, Some(e), Some(o), Some(mm)) =
                (k >= SKIP, step.estimate, step.observation, m)
            {
                r.push(err(e));
                f.push(err(o));
                mi.push(err(mm));
            }
            if step.terminated || step.truncated {
                break;
            }
        }
        raw.push(r);
        mirrored.push(mi);
        filtered.push(f);
        observer = lp.observer;
    }
    let steps: usize = raw.iter().map(Vec::len).sum();
    println!(
        "{episodes} episodes (seed 1000) of the full-state agent on the true state, {steps} steps"
    );
    let row = |name: &str, v: [f64; 4]| {
        let cells: String = v.iter().map(|x| format!("{x:>10.2}")).collect();
        println!("{name:<36}{cells}");
    };
    let header: String = ["x", "x_dot", "theta", "theta_dot"]
        .iter()
        .map(|h| format!("{h:>10}"))
        .collect();
    println!("{:<36}{header}", "");
    row("RMSE %, estimate", rms_pct(&raw));
    row("RMSE %, estimate of mirrored frames", rms_pct(&mirrored));
    let corr = std::array::from_fn(|d| correlation(&raw, &mirrored, d));
    row("correlation of the two errors", corr);
    row("RMSE %, EKF", rms_pct(&filtered));
    let (raw_means, ekf_means) = (episode_means(&raw), episode_means(&filtered));
    let rms_mrad = |m: &[[f64; 4]], d: usize| {
        1e3 * (m.iter().map(|v| v[d] * v[d]).sum::<f64>() / m.len() as f64).sqrt()
    };
    let theta = |m: &[[f64; 4]]| m.iter().map(|v| v[2]).collect::<Vec<_>>();
    let theta_dot = |m: &[[f64; 4]]| m.iter().map(|v| v[3]).collect::<Vec<_>>();
    println!(
        "per-episode mean theta error, RMS over episodes: estimate {:.2} mrad, EKF {:.2} mrad \
         (slope EKF on estimate {:.2})",
        rms_mrad(&raw_means, 2),
        rms_mrad(&ekf_means, 2),
        slope(&theta(&raw_means), &theta(&ekf_means))
    );
    let omega = (GRAVITY / (HALF_POLE_LENGTH * (4.0 / 3.0 - MASS_POLE / TOTAL_MASS))).sqrt();
    println!(
        "EKF's per-episode mean errors: theta_dot / theta = {:.2} /s; the pole's unstable mode \
         has theta_dot / theta = omega = {omega:.2} /s",
        slope(&theta(&ekf_means), &theta_dot(&ekf_means))
    );
    Ok(())
}
