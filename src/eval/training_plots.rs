//! Pictures and tables of training runs: the DQN's returns and validations, the estimator's
//! loss curve, the dataset's target histograms, and the CSV logs beside them. Training returns
//! data; this is where it becomes files.

use std::path::Path;

use anyhow::{Context, Result};

use crate::control::checkpoint::ValidationScore;
use crate::control::dqn::EpisodeLog;
use crate::estimator::Dataset;
use crate::estimator::train::EvalPoint;

/// Returns and lengths per episode; with validation, a third panel of its success rate and
/// worst MAE ratio.
pub fn plot_returns(
    path: &Path,
    episodes: &[EpisodeLog],
    validation: &[ValidationScore],
    title: &str,
) -> Result<()> {
    use crate::plot::{Panel, panels_png};
    use plotters::style::{BLUE, GREEN, RED};
    let ret: Vec<(f64, f64)> = episodes
        .iter()
        .map(|e| (e.total_steps as f64, e.shaped_return))
        .collect();
    // Moving average over 20 episodes.
    let smooth: Vec<(f64, f64)> = (0..ret.len())
        .map(|i| {
            let lo = i.saturating_sub(19);
            let m = ret[lo..=i].iter().map(|p| p.1).sum::<f64>() / (i + 1 - lo) as f64;
            (ret[i].0, m)
        })
        .collect();
    let len: Vec<(f64, f64)> = episodes
        .iter()
        .map(|e| (e.total_steps as f64, e.length as f64))
        .collect();
    let p1 = Panel::new("shaped return per episode", "environment steps", "return")
        .series("episode", ret, BLUE.lighten(0.5))
        .series("mean of 20", smooth, RED);
    let p2 = Panel::new("episode length", "environment steps", "steps")
        .series("", len, BLUE)
        .hline(500.0, RED);
    let mut panels = vec![p1, p2];
    if !validation.is_empty() {
        let at = |f: fn(&ValidationScore) -> f64| -> Vec<(f64, f64)> {
            validation.iter().map(|v| (v.step as f64, f(v))).collect()
        };
        panels.push(
            Panel::new(
                "validation (greedy)",
                "environment steps",
                "success rate / worst MAE ratio",
            )
            .series("success rate", at(|v| v.success_rate), GREEN)
            .series(
                "worst MAE % / paper's full-state",
                at(|v| v.worst_mae_ratio.min(5.0)),
                RED,
            )
            .hline(1.0, BLUE),
        );
    }
    let cols = panels.len();
    panels_png(path, title, &panels, cols, (600, 420))
}

trait Lighten {
    fn lighten(self, f: f64) -> plotters::style::RGBColor;
}

impl Lighten for plotters::style::RGBColor {
    /// Blends toward white.
    fn lighten(self, f: f64) -> plotters::style::RGBColor {
        let m = |c: u8| (c as f64 + (255.0 - c as f64) * f) as u8;
        plotters::style::RGBColor(m(self.0), m(self.1), m(self.2))
    }
}

/// The estimator's training and validation loss and validation RMSE % per evaluation.
pub fn plot_estimator_history(path: &Path, history: &[EvalPoint]) -> Result<()> {
    use crate::plot::{Panel, panels_png};
    use plotters::style::{BLUE, RED, RGBColor};
    let x = |p: &EvalPoint| p.windows as f64;
    let loss = Panel::new("MSE on normalised targets", "training windows", "loss")
        .series(
            "train",
            history.iter().map(|p| (x(p), p.train_loss)).collect(),
            BLUE,
        )
        .series(
            "validation",
            history.iter().map(|p| (x(p), p.val_loss)).collect(),
            RED,
        )
        .log_y();
    let colors = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
    ];
    let names = ["x", "x_dot", "theta", "theta_dot"];
    let mut rmse = Panel::new("validation RMSE % of range", "training windows", "RMSE %").log_y();
    for d in 0..4 {
        rmse = rmse.series(
            names[d],
            history.iter().map(|p| (x(p), p.val_rmse_pct[d])).collect(),
            colors[d],
        );
    }
    panels_png(path, "Estimator training", &[loss, rmse], 2, (600, 420))
}

/// Histograms of the target states, one per dimension, for the dataset PNG.
pub fn target_histograms(ds: &Dataset, bins_per_dim: usize) -> Vec<crate::plot::Histogram> {
    const NAMES: [&str; 4] = ["x [m]", "x_dot [m/s]", "theta [rad]", "theta_dot [rad/s]"];
    let b = &ds.manifest.binning;
    (0..4)
        .map(|d| {
            let mut counts = vec![0u64; bins_per_dim];
            for t in &ds.targets {
                let u = ((t[d] - b.lo[d]) / (b.hi[d] - b.lo[d]) * bins_per_dim as f64).floor();
                counts[(u.max(0.0) as usize).min(bins_per_dim - 1)] += 1;
            }
            crate::plot::Histogram {
                title: NAMES[d].to_string(),
                lo: b.lo[d],
                hi: b.hi[d],
                counts,
            }
        })
        .collect()
}

/// A CSV file: the header line, then one line per row.
fn write_csv(path: &Path, header: &str, rows: impl Iterator<Item = String>) -> Result<()> {
    let mut out = format!("{header}\n");
    for row in rows {
        out += &row;
        out.push('\n');
    }
    crate::atomic_file::write(path, out).with_context(|| format!("cannot write {}", path.display()))
}

/// The DQN's episodes, one row each.
pub fn write_episodes_csv(path: &Path, episodes: &[EpisodeLog]) -> Result<()> {
    let header = "episode,total_steps,shaped_return,length,epsilon,mean_loss,mean_q,steps_per_s";
    let rows = episodes.iter().map(|e| {
        format!(
            "{},{},{:.4},{},{:.4},{:.6},{:.4},{:.1}",
            e.episode,
            e.total_steps,
            e.shaped_return,
            e.length,
            e.epsilon,
            e.mean_loss,
            e.mean_q,
            e.steps_per_s
        )
    });
    write_csv(path, header, rows)
}

/// Every validation of a DQN run, one row each.
pub fn write_validation_csv(path: &Path, scores: &[ValidationScore]) -> Result<()> {
    let header = "step,episodes,success_rate,mean_length,mae_x_pct,mae_x_dot_pct,mae_theta_pct,mae_theta_dot_pct,worst_mae_ratio";
    let rows = scores.iter().map(|s| {
        format!(
            "{},{},{:.4},{:.1},{:.4},{:.4},{:.4},{:.4},{:.4}",
            s.step,
            s.episodes,
            s.success_rate,
            s.mean_length,
            s.mae_pct[0],
            s.mae_pct[1],
            s.mae_pct[2],
            s.mae_pct[3],
            s.worst_mae_ratio
        )
    });
    write_csv(path, header, rows)
}
