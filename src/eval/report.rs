//! `cartpole evaluate`: both agents over the same seeded episodes, the paper's two tables beside
//! ours, a JSON report and trajectory plots.

use std::path::Path;

use anyhow::Result;
use serde::Serialize;

use super::rollout::play_episodes;
use crate::control::policy::GreedyPolicy;
use crate::metrics::{MaeAccumulator, PerState, RmseAccumulator, mean_std};
use crate::perception::closed_loop::Observer;
use crate::sim::dynamics::{THETA_THRESHOLD_RADIANS, X_THRESHOLD};
use crate::sim::episode::EpisodeRecord;

/// The paper's Table 1 (RMSE %) and Table 2 (MAE %).
pub use crate::metrics::{PAPER_MAE_ESTIMATED_PCT, PAPER_MAE_FULL_PCT, PAPER_RMSE_PCT};

#[derive(Debug, Clone, Serialize)]
pub struct AgentReport {
    pub observation: String,
    pub episodes: usize,
    /// MAE % over all evaluated steps of all episodes.
    pub mae_pct: PerState,
    /// Spread of the per-episode MAE % (sample standard deviation).
    pub mae_pct_std: PerState,
    /// Share of episodes that reached 500 steps.
    pub success_rate: f64,
    pub mean_length: f64,
    pub mean_switches: f64,
    /// Error of what the agent observed, over the steps it observed (closed loop).
    pub observation_rmse_pct: Option<PerState>,
}

#[derive(Debug, Clone, Serialize)]
pub struct EstimatorReport {
    pub rmse_pct: PerState,
    pub rmse_pct_std: PerState,
    pub steps: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct Agents {
    pub full_state: AgentReport,
    pub estimated_state: AgentReport,
    /// The agent trained on EKF-filtered estimates, acting on them (when one is available).
    pub filtered_state: Option<AgentReport>,
}

#[derive(Debug, Clone, Serialize)]
pub struct EvaluationReport {
    pub seed: u64,
    pub episodes: usize,
    /// The filter between the estimator and the estimated-state agent.
    pub filter: crate::filter::FilterKind,
    pub corruption: crate::sim::corruption::CorruptionArgs,
    /// The camera file the sim looked through (`--camera`), if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera: Option<std::path::PathBuf>,
    /// The learned estimator's own error along the estimated-state agent's episodes.
    pub estimator: EstimatorReport,
    pub agents: Agents,
    pub paper: serde_json::Value,
}

/// Runs `episodes` seeded episodes for one agent.
pub fn evaluate_agent(
    policy: &GreedyPolicy,
    observer: Observer,
    seed: u64,
    episodes: usize,
) -> (AgentReport, Vec<EpisodeRecord>) {
    let name = observer.name().to_string();
    let (trajectories, _) = play_episodes(policy, observer, seed, episodes);
    (summarise(&name, &trajectories), trajectories)
}

pub fn summarise(observation: &str, ts: &[EpisodeRecord]) -> AgentReport {
    let mut mae = MaeAccumulator::default();
    let mut rmse = RmseAccumulator::default();
    let mut per_episode: Vec<[f64; 4]> = Vec::new();
    for t in ts {
        let m = t.mae();
        mae.merge(&m);
        per_episode.push(m.mae_pct());
        rmse.merge(&t.observation_error());
    }
    let std =
        std::array::from_fn(|d| mean_std(&per_episode.iter().map(|p| p[d]).collect::<Vec<_>>()).1);
    let n = ts.len().max(1) as f64;
    AgentReport {
        observation: observation.to_string(),
        episodes: ts.len(),
        mae_pct: PerState::from_array(mae.mae_pct()),
        mae_pct_std: PerState::from_array(std),
        success_rate: ts.iter().filter(|t| t.length() >= 500).count() as f64 / n,
        mean_length: ts.iter().map(|t| t.length() as f64).sum::<f64>() / n,
        mean_switches: ts.iter().map(|t| t.switches() as f64).sum::<f64>() / n,
        observation_rmse_pct: (observation != "true")
            .then(|| PerState::from_array(rmse.rmse_pct())),
    }
}

/// The estimator's closed-loop error along the estimated-state agent's episodes.
pub fn estimator_report(ts: &[EpisodeRecord]) -> EstimatorReport {
    let mut all = RmseAccumulator::default();
    let mut per: Vec<[f64; 4]> = Vec::new();
    for t in ts {
        let e = t.estimate_error();
        all.merge(&e);
        per.push(e.rmse_pct());
    }
    let std = std::array::from_fn(|d| mean_std(&per.iter().map(|p| p[d]).collect::<Vec<_>>()).1);
    EstimatorReport {
        rmse_pct: PerState::from_array(all.rmse_pct()),
        rmse_pct_std: PerState::from_array(std),
        steps: all.count(),
    }
}

pub fn paper_json() -> serde_json::Value {
    let ps = |a: [f64; 4]| serde_json::to_value(PerState::from_array(a)).expect("plain struct");
    serde_json::json!({
        "estimator": {"rmse_pct": ps(PAPER_RMSE_PCT)},
        "agents": {"full_state": {"mae_pct": ps(PAPER_MAE_FULL_PCT)}, "estimated_state": {"mae_pct": ps(PAPER_MAE_ESTIMATED_PCT)}},
    })
}

/// The human table: ours beside the paper's.
pub fn table(r: &EvaluationReport) -> String {
    let row = |name: &str, v: [f64; 4]| {
        format!(
            "{name:<46} {:>8.2} {:>8.2} {:>8.2} {:>9.2}\n",
            v[0], v[1], v[2], v[3]
        )
    };
    let mut s = String::new();
    s += &format!(
        "Closed-loop evaluation: {} seeded episodes (seed {}), up to 500 steps\n\n",
        r.episodes, r.seed
    );
    s += &format!(
        "{:<46} {:>8} {:>8} {:>8} {:>9}\n",
        "Table 1: estimator RMSE %", "x", "x_dot", "theta", "theta_dot"
    );
    s += &row("paper", PAPER_RMSE_PCT);
    s += &row(
        &format!("ours, learned estimate ({} steps)", r.estimator.steps),
        r.estimator.rmse_pct.to_array(),
    );
    if r.filter != crate::filter::FilterKind::None
        && let Some(o) = &r.agents.estimated_state.observation_rmse_pct
    {
        s += &row("ours, + EKF (what the agent saw)", o.to_array());
    }
    if let Some(camera) = &r.camera {
        s += &format!("(through the camera {})\n", camera.display());
    }
    if !r.corruption.is_clean() {
        s += &format!(
            "(camera: {:.0} % of frames dropped, pixel noise sigma {} levels)\n",
            100.0 * r.corruption.drop_frames,
            r.corruption.pixel_noise
        );
    }
    s += &format!(
        "\n{:<46} {:>8} {:>8} {:>8} {:>9}\n",
        "Table 2: tracking MAE %", "x", "x_dot", "theta", "theta_dot"
    );
    s += &row("paper, full-state agent", PAPER_MAE_FULL_PCT);
    s += &row(
        "ours, full-state agent",
        r.agents.full_state.mae_pct.to_array(),
    );
    s += &row("paper, estimated-state agent", PAPER_MAE_ESTIMATED_PCT);
    s += &row(
        if r.filter == crate::filter::FilterKind::None {
            "ours, estimated-state agent (paper's loop)"
        } else {
            "ours, estimated-state agent + EKF"
        },
        r.agents.estimated_state.mae_pct.to_array(),
    );
    if let Some(f) = &r.agents.filtered_state {
        s += &row(
            "ours, agent on EKF estimate (default loop)",
            f.mae_pct.to_array(),
        );
        if let Some(o) = &f.observation_rmse_pct {
            s += &row("  (its EKF estimate's RMSE %)", o.to_array());
        }
    }
    s += "\n";
    for a in [&r.agents.full_state, &r.agents.estimated_state]
        .into_iter()
        .chain(r.agents.filtered_state.as_ref())
    {
        s += &format!(
            "{:<10} agent: {:>5.1} % of episodes reach 500 steps, mean length {:.1}, mean action switches {:.1}\n",
            a.observation,
            100.0 * a.success_rate,
            a.mean_length,
            a.mean_switches
        );
    }
    s
}

/// True (and observed) state over one episode, with the termination bounds.
pub fn plot_trajectory(path: &Path, t: &EpisodeRecord, title: &str) -> Result<()> {
    use crate::plot::{Panel, panels_png};
    use plotters::style::{BLACK, BLUE, RED};
    let names = ["x [m]", "x_dot [m/s]", "theta [rad]", "theta_dot [rad/s]"];
    let bounds = [Some(X_THRESHOLD), None, Some(THETA_THRESHOLD_RADIANS), None];
    let panels: Vec<Panel> = (0..4)
        .map(|d| {
            let truth: Vec<(f64, f64)> = t
                .states
                .iter()
                .enumerate()
                .map(|(k, s)| (k as f64, s[d]))
                .collect();
            let est: Vec<(f64, f64)> = t
                .observations
                .iter()
                .enumerate()
                .filter_map(|(k, o)| o.map(|o| (k as f64, o[d])))
                .collect();
            let mut p = Panel::new(names[d], "step", names[d]).series("true", truth, BLUE);
            if t.observations
                .iter()
                .flatten()
                .zip(&t.states)
                .any(|(o, s)| o != s)
            {
                p = p.series("estimate", est, RED);
            }
            if let Some(b) = bounds[d] {
                p = p.hline(b, BLACK).hline(-b, BLACK);
            }
            p
        })
        .collect();
    panels_png(path, title, &panels, 2, (560, 360))
}
