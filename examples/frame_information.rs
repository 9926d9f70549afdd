//! How much the frames themselves say about the current theta, for windows of 1 to 16 frames:
//! the error an ideal estimator would have, one that knows the renderer, the dynamics and the
//! actions exactly.
//!
//! Along our full-state agent's balancing episodes, take the true state at the end of a window.
//! Every state whose window of frames (the dynamics run backwards from it with the actions
//! actually applied, each state rendered) is pixel for pixel the true one is one no estimator of
//! any kind can tell from the truth. A random walk inside that set (Metropolis with a symmetric
//! proposal and the set's indicator as target, so it samples the set uniformly) measures how far
//! it reaches in theta. Its standard deviation is the RMS error of the ideal estimator with a
//! flat prior over the set; a walk that mixes poorly sees less of the set, so the figures are, if
//! anything, too small. The pole's unstable mode (theta + theta_dot / omega) is reported too: it
//! is where the EKF's leftover error sits (`examples/error_structure.rs`). So is theta one step
//! after the last frame, under the action applied next: the estimator's target is the state after
//! the 4th action, one step beyond its newest frame, so that column is the one to hold its error
//! against.
//!
//! `cargo run --release --example frame_information [EPISODES [STEPS]]` (default 4 episodes of
//! seed 1000, windows ending every 40 steps from step 60, 20,000 walk steps per window end)

use std::path::Path;

use cartpole::control::policy::GreedyPolicy;
use cartpole::estimator::model::STATE_RANGES;
use cartpole::sim::camera::{FrameMaker, RenderPath};
use cartpole::sim::dynamics;
use cartpole::sim::episode::episode_seed;
use cartpole::sim::{Action, CartPoleEnv, State};
use cartpole::vision::FRAME_BYTES;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

const WINDOWS: [usize; 5] = [1, 2, 4, 8, 16];
const MAX_WINDOW: usize = WINDOWS[WINDOWS.len() - 1];
/// Velocities are unconstrained by a single frame: the walk stays within this box around the
/// true end state [m, m/s, rad, rad/s].
const BOX: [f64; 4] = [0.05, 0.5, 0.05, 1.0];

/// The state one step before `next`, given the action applied in between: gymnasium's explicit
/// Euler step is I + tau f, so s <- s + (next - step(s)) converges in a few iterations.
fn step_back(next: State, action: Action) -> State {
    let target = next.to_array();
    let mut s = next;
    for _ in 0..50 {
        let predicted = dynamics::step(s, action).to_array();
        let mut a = s.to_array();
        let mut change = 0.0f64;
        for d in 0..4 {
            let c = target[d] - predicted[d];
            a[d] += c;
            change = change.max(c.abs());
        }
        s = State::from_array(a);
        if change < 1e-15 {
            break;
        }
    }
    s
}

/// One window end: the true states of the last `MAX_WINDOW` steps (newest last) and the action
/// that led into each of them.
struct WindowEnd {
    states: Vec<State>,
    actions: Vec<Action>,
    /// The action applied after the last state.
    next: Action,
}

/// Renders states and compares them with a window end's true frames.
struct FrameCheck<'a> {
    window: &'a WindowEnd,
    frames: FrameMaker,
    truth: Vec<Vec<u8>>,
    buf: Vec<u8>,
}

impl<'a> FrameCheck<'a> {
    fn new(window: &'a WindowEnd) -> Self {
        let mut frames = FrameMaker::new(RenderPath::Direct64);
        // Newest first, as `matches` walks back.
        let truth = window
            .states
            .iter()
            .rev()
            .map(|s| {
                let mut f = vec![0u8; FRAME_BYTES];
                frames.make_into(s, &mut f);
                f
            })
            .collect();
        Self {
            window,
            frames,
            truth,
            buf: vec![0u8; FRAME_BYTES],
        }
    }

    /// Whether the `n` frames that end in `end` are the true ones.
    fn matches(&mut self, end: State, n: usize) -> bool {
        let mut s = end;
        for k in 0..n {
            self.frames.make_into(&s, &mut self.buf);
            if self.buf != self.truth[k] {
                return false;
            }
            if k + 1 < n {
                s = step_back(s, self.window.actions[MAX_WINDOW - 1 - k]);
            }
        }
        true
    }
}

/// Standard deviations over the walk of the end theta and of the unstable mode, and the
/// acceptance rate.
struct Spread {
    theta: f64,
    unstable: f64,
    /// Theta one step after the last frame, under `WindowEnd::next`.
    theta_next: f64,
    accepted: f64,
}

fn walk(window: &WindowEnd, n: usize, steps: usize, seed: u64, omega: f64) -> Spread {
    let mut check = FrameCheck::new(window);
    let truth = window.states.last().expect("non-empty window").to_array();
    let theta_next = |s: [f64; 4]| dynamics::step(State::from_array(s), window.next).theta;
    let truth_next = theta_next(truth);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Proposal scale per state, tuned in the first quarter towards ~30 % acceptance, then fixed
    // so that the rest samples the set uniformly.
    let mut scale = [2e-3, 0.02, 1e-3, 0.03];
    let mut now = truth;
    let (mut sum, mut sum_sq, mut accepted) = ([0.0f64; 3], [0.0f64; 3], 0usize);
    let burn_in = steps / 4;
    for i in 0..steps {
        let proposal: [f64; 4] =
            std::array::from_fn(|d| now[d] + scale[d] * rng.random_range(-1.0..1.0));
        let inside = (0..4).all(|d| (proposal[d] - truth[d]).abs() <= BOX[d]);
        let ok = inside && check.matches(State::from_array(proposal), n);
        if ok {
            now = proposal;
        }
        if i < burn_in {
            let factor = if ok { 1.02 } else { 0.99 };
            scale.iter_mut().for_each(|s| *s *= factor);
            continue;
        }
        accepted += usize::from(ok);
        let coords = [
            now[2] - truth[2],
            (now[2] - truth[2]) + (now[3] - truth[3]) / omega,
            theta_next(now) - truth_next,
        ];
        for j in 0..3 {
            sum[j] += coords[j];
            sum_sq[j] += coords[j] * coords[j];
        }
    }
    let kept = (steps - burn_in) as f64;
    let std = |j: usize| (sum_sq[j] / kept - (sum[j] / kept).powi(2)).max(0.0).sqrt();
    Spread {
        theta: std(0),
        unstable: std(1),
        theta_next: std(2),
        accepted: accepted as f64 / kept,
    }
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let episodes: usize = args.next().map_or(Ok(4), |s| s.parse())?;
    let steps: usize = args.next().map_or(Ok(20_000), |s| s.parse())?;
    let policy = GreedyPolicy::load(Path::new("models/dqn_full_state"))?;
    let mut ends = Vec::new();
    for ep in 0..episodes {
        let mut env = CartPoleEnv::new(episode_seed(1000, ep));
        let mut s = env.reset();
        let (mut states, mut actions) = (vec![s], vec![Action::PushLeft]);
        for t in 1..=460 {
            let a = policy.act(&s.to_array());
            let out = env.step(a);
            s = out.state;
            states.push(s);
            actions.push(a);
            if out.terminated || out.truncated {
                break;
            }
            if t >= 60 && (t - 60) % 40 == 0 {
                ends.push(WindowEnd {
                    states: states[t + 1 - MAX_WINDOW..=t].to_vec(),
                    actions: actions[t + 1 - MAX_WINDOW..=t].to_vec(),
                    next: policy.act(&s.to_array()),
                });
            }
        }
    }
    let omega = dynamics::upright_growth_rate();
    println!(
        "{} window ends (full-state agent, seed 1000, {episodes} episodes), 64x64 frames, \
         {steps} walk steps each",
        ends.len()
    );
    println!(
        "{:>8} {:>22} {:>26} {:>22} {:>11}",
        "frames",
        "theta, RMS of the std",
        "unstable mode, same",
        "theta a step on, same",
        "acceptance"
    );
    let pct = |rad: f64| 100.0 * rad / STATE_RANGES[2];
    for n in WINDOWS {
        let spreads: Vec<Spread> = ends
            .par_iter()
            .enumerate()
            .map(|(i, w)| walk(w, n, steps, i as u64, omega))
            .collect();
        let rms = |f: &dyn Fn(&Spread) -> f64| {
            (spreads.iter().map(|s| f(s).powi(2)).sum::<f64>() / spreads.len() as f64).sqrt()
        };
        let (theta, unstable) = (rms(&|s| s.theta), rms(&|s| s.unstable));
        let theta_next = rms(&|s| s.theta_next);
        let accepted = spreads.iter().map(|s| s.accepted).sum::<f64>() / spreads.len() as f64;
        println!(
            "{n:>8} {:>13.2} mrad ({:.2} %) {:>17.2} mrad ({:.2} %) {:>13.2} mrad ({:.2} %) {:>10.0} %",
            1e3 * theta,
            pct(theta),
            1e3 * unstable,
            pct(unstable),
            1e3 * theta_next,
            pct(theta_next),
            100.0 * accepted
        );
    }
    Ok(())
}
