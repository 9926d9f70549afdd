//! The agent on the EKF-filtered estimate as an ensemble: the greedy policy on the mean Q-values
//! of several trained agents, played on seeded episodes with the shipped estimator and filter.
//!
//! `cargo run --release --example ensemble_probe EPISODES SEED AGENT_DIR...` (`FILTER_NOISE=F`:
//! another noise model than the shipped `filter.json`; `TRUE_STATE=1`: the agent sees the
//! simulator's state instead)

use std::path::PathBuf;

use cartpole::control::policy::GreedyPolicy;
use cartpole::eval::report::evaluate_agent;
use cartpole::filter::FilterKind;
use cartpole::perception::closed_loop::Observer;
use cartpole::perception::{load_estimator, load_filter as make_filter};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(
        args.len() >= 3,
        "usage: ensemble_probe EPISODES SEED AGENT_DIR..."
    );
    let episodes: usize = args[0].parse()?;
    let seed: u64 = args[1].parse()?;
    let members = args[2..]
        .iter()
        .map(|d| GreedyPolicy::load(&PathBuf::from(d)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let policy = GreedyPolicy::ensemble(members);
    let est_dir = cartpole::model_io::Shipped::Estimator.dir();
    let observer = if std::env::var_os("TRUE_STATE").is_some() {
        Observer::TrueState
    } else {
        let noise = std::env::var_os("FILTER_NOISE").map(PathBuf::from);
        let ekf = make_filter(FilterKind::Ekf, noise.as_deref(), &est_dir)?;
        Observer::estimated(load_estimator(&est_dir)?).with_filter(ekf)
    };
    let (r, _) = evaluate_agent(&policy, observer, seed, episodes);
    let m = r.mae_pct;
    println!(
        "{} members, {episodes} eps seed {seed}: MAE % {:.3} / {:.3} / {:.3} / {:.3}, success {:.4}",
        args.len() - 2,
        m.x,
        m.x_dot,
        m.theta,
        m.theta_dot,
        r.success_rate
    );
    Ok(())
}
