//! Where the estimate's theta error comes from, with the errors kept out of the loop: our
//! full-state agent balances on the true state while the shipped estimator, the same estimator
//! on mirrored frames, and the EKF run alongside.
//!
//! - Mirrored frames (left-right, actions swapped, the estimate negated back) are a second look
//!   at the same scene. Averaging the two estimates (test-time mirroring) could only help if
//!   their errors differed; they are ~0.97 correlated. (The pole's pixel steps fall at the same
//!   angles either way, so this does not test the ~6 mrad steps of `theta_resolution`.)
//! - The estimate's theta error is fast; the EKF averages the fast part away and keeps the slow
//!   part. A bias that persists over an episode ends up amplified on the pole's unstable mode
//!   (theta_dot = omega theta): the filter must keep pulling that mode back against its growth.
//!
//! `cargo run --release --example error_structure [EPISODES [ESTIMATOR_DIR]]` (default 20 episodes
//! of seed 1000; a second estimator, if given, is compared with the shipped one like the mirror)

use std::path::Path;

use cartpole::control::policy::GreedyPolicy;
use cartpole::estimator::model::EstimateTarget;
use cartpole::estimator::stream::StreamingEstimator;
use cartpole::metrics::RmseAccumulator;
use cartpole::perception::closed_loop::{ClosedLoop, Observer};
use cartpole::sim::camera::{FrameMaker, RenderPath};
use cartpole::sim::dynamics;
use cartpole::sim::episode::episode_seed;
use cartpole::sim::{Action, CartPoleEnv, State};
use cartpole::vision::{FRAME_BYTES, FRAME_SIDE};

/// A second estimate of the same scene: another estimator on the same frames, or the same one
/// on the mirrored scene (its estimate mirrored back).
struct SecondLook {
    name: String,
    mirror: bool,
    estimator: StreamingEstimator,
    frames: FrameMaker,
    frame: Vec<u8>,
    mirrored: Vec<u8>,
}

impl SecondLook {
    fn new(name: &str, dir: &Path, mirror: bool) -> anyhow::Result<Self> {
        Ok(Self {
            name: name.to_string(),
            mirror,
            estimator: cartpole::perception::load_estimator(dir)?,
            frames: FrameMaker::new(RenderPath::Direct64),
            frame: vec![0; FRAME_BYTES],
            mirrored: vec![0; FRAME_BYTES],
        })
    }

    /// The frame of `s` as this look sees it (mirrored or not).
    fn view(&mut self, s: &State) -> [u8; FRAME_BYTES] {
        self.frames.make_into(s, &mut self.frame);
        if !self.mirror {
            return self.frame.as_slice().try_into().expect("64x64x3");
        }
        let row = FRAME_SIDE * 3;
        for (dst, src) in self.mirrored.chunks_mut(row).zip(self.frame.chunks(row)) {
            for (d, p) in dst.chunks_mut(3).zip(src.chunks(3).rev()) {
                d.copy_from_slice(p);
            }
        }
        self.mirrored.as_slice().try_into().expect("64x64x3")
    }

    /// The step from `s` under `a` to `next`, fed as the closed loop feeds its estimator; the
    /// estimate of `next`.
    fn push(&mut self, s: &State, a: Action, next: &State) -> Option<[f64; 4]> {
        let a = match (self.mirror, a) {
            (false, a) => a,
            (true, Action::PushLeft) => Action::PushRight,
            (true, Action::PushRight) => Action::PushLeft,
        };
        let estimate = match self.estimator.target() {
            EstimateTarget::Next => {
                let frame = self.view(s);
                self.estimator.push(&frame, a)
            }
            EstimateTarget::Current => {
                // The frame of `s` is held from the step before, except at an episode's start.
                if !self.estimator.holds_frame() {
                    let frame = self.view(s);
                    self.estimator.observe(&frame);
                }
                self.estimator.apply(a);
                let newest = self.view(next);
                self.estimator.observe(&newest)
            }
        };
        estimate.map(|e| if self.mirror { e.map(|v| -v) } else { e })
    }
}

/// Feeds every second look; each keeps its latest estimate (none until its first window).
fn push_all(
    looks: &mut [SecondLook],
    latest: &mut [Option<[f64; 4]>],
    s: &State,
    a: Action,
    next: &State,
) {
    for (look, estimate) in looks.iter_mut().zip(latest.iter_mut()) {
        *estimate = look.push(s, a, next).or(*estimate);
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
    let mut args = std::env::args().skip(1);
    let episodes: usize = args.next().map_or(Ok(20), |s| s.parse())?;
    let estimator_dir = Path::new("models/estimator");
    let policy = GreedyPolicy::load(Path::new("models/dqn_full_state"))?;
    let noise = cartpole::filter::noise::load(&estimator_dir.join("filter.json"))?;
    let estimator = cartpole::perception::load_estimator(estimator_dir)?;
    let mut observer =
        Observer::estimated(estimator).with_filter(Some(cartpole::filter::Ekf::new(&noise)));
    let mut looks = vec![SecondLook::new("mirrored frames", estimator_dir, true)?];
    if let Some(other) = args.next() {
        looks.push(SecondLook::new(&other, Path::new(&other), false)?);
    }
    // The first steps after the warm-up are the filter's start-up transient.
    const SKIP: usize = 20;
    let (mut raw, mut filtered) = (Vec::new(), Vec::new());
    let mut second: Vec<Vec<Errors>> = looks.iter().map(|_| Vec::new()).collect();
    for ep in 0..episodes {
        let mut lp = ClosedLoop::new(CartPoleEnv::new(episode_seed(1000, ep)), observer);
        let start = lp.env.reset();
        looks.iter_mut().for_each(|l| l.estimator.reset());
        let mut s = start;
        let mut latest: Vec<Option<[f64; 4]>> = looks.iter().map(|_| None).collect();
        for (a, step) in lp.begin_episode(start) {
            push_all(&mut looks, &mut latest, &s, a, &step.state);
            s = step.state;
        }
        let (mut r, mut f) = (Errors::new(), Errors::new());
        let mut sec: Vec<Errors> = looks.iter().map(|_| Errors::new()).collect();
        for k in 0..500 {
            let a = policy.act(&s.to_array());
            let step = lp.step(a);
            push_all(&mut looks, &mut latest, &s, a, &step.state);
            s = step.state;
            let t = s.to_array();
            let err = |e: [f64; 4]| std::array::from_fn(|d| e[d] - t[d]);
            if let (true, Some(e), Some(o), true) = (
                k >= SKIP,
                step.estimate,
                step.observation,
                latest.iter().all(Option::is_some),
            ) {
                r.push(err(e));
                f.push(err(o));
                for (errors, m) in sec.iter_mut().zip(&latest) {
                    errors.push(err(m.expect("checked")));
                }
            }
            if step.terminated || step.truncated {
                break;
            }
        }
        raw.push(r);
        filtered.push(f);
        for (all, ep_errors) in second.iter_mut().zip(sec) {
            all.push(ep_errors);
        }
        observer = lp.observer;
    }
    let steps: usize = raw.iter().map(Vec::len).sum();
    println!(
        "{episodes} episodes (seed 1000) of the full-state agent on the true state, {steps} steps"
    );
    let row = |name: &str, v: [f64; 4]| {
        let cells: String = v.iter().map(|x| format!("{x:>10.2}")).collect();
        println!("{name:<44}{cells}");
    };
    let header: String = ["x", "x_dot", "theta", "theta_dot"]
        .iter()
        .map(|h| format!("{h:>10}"))
        .collect();
    println!("{:<44}{header}", "");
    row("RMSE %, estimate", rms_pct(&raw));
    for (look, errors) in looks.iter().zip(&second) {
        row(&format!("RMSE %, {}", look.name), rms_pct(errors));
        let corr = std::array::from_fn(|d| correlation(&raw, errors, d));
        row("  correlation of its error with the estimate's", corr);
        let mean: Vec<Errors> = raw
            .iter()
            .zip(errors)
            .map(|(a, b)| {
                a.iter()
                    .zip(b)
                    .map(|(x, y)| std::array::from_fn(|d| 0.5 * (x[d] + y[d])))
                    .collect()
            })
            .collect();
        row("  RMSE %, the two averaged", rms_pct(&mean));
    }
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
    // How much of the error's mean square the per-episode means carry (each episode weighted
    // by its steps, as in the RMSE).
    let bias_share = |errors: &[Errors], means: &[[f64; 4]], d: usize| {
        let total: f64 = errors.iter().flatten().map(|e| e[d] * e[d]).sum();
        let of_means: f64 = errors
            .iter()
            .zip(means)
            .map(|(e, m)| e.len() as f64 * m[d] * m[d])
            .sum();
        of_means / total
    };
    println!(
        "share of the theta error's mean square in the per-episode means: estimate {:.0} %, \
         EKF {:.0} %",
        100.0 * bias_share(&raw, &raw_means, 2),
        100.0 * bias_share(&filtered, &ekf_means, 2)
    );
    // The theta error's correlation with itself `lag` steps later, within episodes.
    let autocorrelation = |errors: &[Errors], lag: usize| {
        let (mut ab, mut aa) = (0.0, 0.0);
        for e in errors {
            for (now, later) in e.iter().zip(e.iter().skip(lag)) {
                ab += now[2] * later[2];
                aa += now[2] * now[2];
            }
        }
        ab / aa
    };
    for (name, errors) in [("estimate", &raw), ("EKF", &filtered)] {
        let lags: String = [1, 3, 10, 30, 100]
            .iter()
            .map(|&lag| format!(" {lag}: {:.2}", autocorrelation(errors, lag)))
            .collect();
        println!("theta error's autocorrelation, {name}, at lags (steps){lags}");
    }
    let omega = dynamics::upright_growth_rate();
    println!(
        "EKF's per-episode mean errors: theta_dot / theta = {:.2} /s; the pole's unstable mode \
         has theta_dot / theta = omega = {omega:.2} /s",
        slope(&theta(&ekf_means), &theta_dot(&ekf_means))
    );
    Ok(())
}
