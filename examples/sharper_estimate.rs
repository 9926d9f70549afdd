//! What a more accurate estimator would buy the agent on the filtered estimate: the shipped
//! estimator's own errors, scaled by k, fed to the EKF (its noise model scaled by k too, so its
//! gain stays the one the agent was trained with), the shipped filtered agent acting on the
//! result in closed loop. k = 1 is the shipped pipeline (`cartpole evaluate --filter ekf`); k =
//! 0.7 is about an ideal estimator of the same target, the state one step past the newest frame
//! (0.90 % against our 1.30 % on theta, `examples/frame_information.rs`).
//!
//! `cargo run --release --example sharper_estimate [EPISODES [K...]]` (default 30 validation
//! episodes of seed 1000, k = 1, 0.75, 0.5)

use std::path::Path;

use cartpole::control::policy::GreedyPolicy;
use cartpole::filter::Ekf;
use cartpole::metrics::{MaeAccumulator, RmseAccumulator};
use cartpole::perception::closed_loop::{ClosedLoop, LoopStep, Observer};
use cartpole::sim::episode::{EpisodeRecord, episode_seed};
use cartpole::sim::{Action, CartPoleEnv, MAX_EPISODE_STEPS};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let episodes: usize = args.next().map_or(Ok(30), |s| s.parse())?;
    let mut factors: Vec<f64> = args.map(|s| s.parse()).collect::<Result<_, _>>()?;
    if factors.is_empty() {
        factors = vec![1.0, 0.75, 0.5];
    }
    let estimator_dir = Path::new("models/estimator");
    let policy = GreedyPolicy::load(Path::new("models/dqn_filtered_state"))?;
    let noise = cartpole::filter::noise::load(&estimator_dir.join("filter.json"))?;
    println!(
        "{episodes} episodes (seed 1000), the filtered agent on the EKF over truth + k (estimate - \
         truth)"
    );
    println!(
        "{:>5} {:>36} {:>36} {:>9}",
        "k", "agent's MAE %", "what it saw, RMSE %", "reach 500"
    );
    let mut observer = Observer::estimated(cartpole::perception::load_estimator(estimator_dir)?);
    for k in factors {
        let mut scaled = noise.clone();
        scaled.measurement_std.iter_mut().for_each(|v| *v *= k);
        scaled.process_std.iter_mut().for_each(|v| *v *= k);
        let mut ekf = Ekf::new(&scaled);
        let (mut mae, mut seen_error, mut balanced) =
            (MaeAccumulator::default(), RmseAccumulator::default(), 0);
        for ep in 0..episodes {
            let seed = episode_seed(1000, ep);
            let mut lp = ClosedLoop::new(CartPoleEnv::new(seed), observer);
            let start = lp.env.reset();
            let mut t = EpisodeRecord::new(seed, start);
            ekf.reset();
            // What the agent sees after each action: the EKF over the sharper measurement.
            let mut record = |t: &mut EpisodeRecord, a: Action, step: LoopStep| {
                let truth = step.state.to_array();
                let z = step
                    .estimate
                    .map(|e| std::array::from_fn(|d| truth[d] + k * (e[d] - truth[d])));
                let seen = LoopStep {
                    observation: ekf.step(a, z),
                    ..step
                };
                t.record(a, &seen);
                seen
            };
            let mut last = None;
            for (a, step) in lp.begin_episode(start) {
                last = Some(record(&mut t, a, step));
            }
            // As `run_episode` plays it, with the observation replaced.
            while let Some(s) = last.filter(|s| {
                !(s.terminated || s.truncated) && t.length() < MAX_EPISODE_STEPS as usize
            }) {
                let a = policy.act(&s.observation.expect("the filter starts in the warm-up"));
                let next = lp.step(a);
                last = Some(record(&mut t, a, next));
            }
            mae.merge(&t.mae());
            seen_error.merge(&t.observation_error());
            balanced += usize::from(t.length() >= MAX_EPISODE_STEPS as usize);
            observer = lp.observer;
        }
        let cells = |v: [f64; 4]| v.iter().map(|x| format!("{x:>9.2}")).collect::<String>();
        println!(
            "{k:>5.2} {} {} {:>8.0} %",
            cells(mae.mae_pct()),
            cells(seen_error.rmse_pct()),
            100.0 * balanced as f64 / episodes as f64
        );
    }
    Ok(())
}
