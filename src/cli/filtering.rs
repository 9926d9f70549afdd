//! `cartpole fit-filter`: the EKF's noise model from held-out episodes, and the filtered
//! figures shared by `evaluate-estimator --filter ekf`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::control::policy::GreedyPolicy;
use crate::eval::estimator_eval::{StartKind, random_action_episodes};
use crate::eval::report::evaluate_agent;
use crate::filter::fit;
use crate::filter::noise::{self, FilterNoise};
use crate::metrics::RmseAccumulator;
use crate::model_io::{Shipped, resolve, resolve_filter_noise};
use crate::perception::closed_loop::Observer;

#[derive(Args, Debug)]
pub struct FitFilterArgs {
    /// Estimator model directory; default: the shipped one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Held-out random-action episodes per kind of start (gymnasium's and targeted).
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Closed-loop episodes of `--agent`, added to the fit.
    #[arg(long, default_value_t = 20)]
    pub closed_loop_episodes: usize,
    /// The agent that plays the closed-loop episodes (on the unfiltered estimate); default: the
    /// shipped estimated-state agent, the one the shipped `filter.json` was fitted with.
    #[arg(long)]
    pub agent: Option<std::path::PathBuf>,
    /// Held out from `evaluate-estimator` (seed 1) and `evaluate` (seed 0).
    #[arg(long, default_value_t = 2)]
    pub seed: u64,
    /// Fit the correlation of the estimator's errors across the states too (a full R) instead
    /// of treating them as uncorrelated: the same as `--correlation-weight 1`.
    #[arg(long, conflicts_with = "correlation_weight")]
    pub correlated: bool,
    /// How much of the measured error correlation R takes, in [0, 1]: its off-diagonals scaled
    /// by this (0, the default: a diagonal R; 1: the same as `--correlated`). The shipped
    /// `filter.json` takes 0.8, picked with the agent on the filtered estimate on validation
    /// episodes (its model card).
    #[arg(long, default_value_t = 0.0, value_parser = unit_interval)]
    pub correlation_weight: f64,
    /// Where to write the noise model; default: `filter.json` in the model directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Fit through this simulated camera (`docs/cameras.md`; cut through its calibrated window
    /// where it has one): the noise of the estimator as that camera makes it.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// With `--camera`: the wall behind the cart is learnt from the first 10 s of frames and
    /// replaced by the white wall the estimator reads best, as the estimator node does
    /// (docs/cameras.md); false keeps it as the camera sees it.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub flatten_wall: bool,
}

fn unit_interval(s: &str) -> Result<f64, String> {
    let w: f64 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if (0.0..=1.0).contains(&w) {
        Ok(w)
    } else {
        Err(format!("{w} is not in [0, 1]"))
    }
}

impl FitFilterArgs {
    /// The weight of the measured correlation in R (`--correlated` is weight 1).
    fn correlation_weight(&self) -> f64 {
        if self.correlated {
            1.0
        } else {
            self.correlation_weight
        }
    }

    /// The flags that set the correlation, as the model file records its command.
    fn correlation_flag(&self) -> String {
        match self.correlation_weight() {
            0.0 => String::new(),
            1.0 => " --correlated".to_string(),
            w => format!(" --correlation-weight {w}"),
        }
    }
}

pub fn fit_filter(args: &FitFilterArgs) -> Result<()> {
    let model = resolve(args.model.as_deref(), Shipped::Estimator);
    let est = crate::perception::load_estimator(&model)?;
    let (camera, window) =
        crate::perception::calibration::simulated_camera(args.camera.as_deref())?.unzip();
    let observer = Observer::estimated(est).with_camera(
        camera,
        window.flatten(),
        args.flatten_wall,
        args.seed,
    );
    let (_, mut ts, observer) =
        random_action_episodes(observer, StartKind::Default, args.seed, args.episodes);
    let (_, targeted, observer) =
        random_action_episodes(observer, StartKind::Targeted, args.seed, args.episodes);
    ts.extend(targeted);
    let agent = resolve(args.agent.as_deref(), Shipped::EstimatedStateAgent);
    let policy = GreedyPolicy::load(&agent)?;
    let (_, closed) = evaluate_agent(
        &policy,
        observer,
        args.seed + 1000,
        args.closed_loop_episodes,
    );
    let random_nees_of = |n: &FilterNoise| fit::replay_figures(&ts, n).1;
    // R's shape from every residual; the Q:R ratio and the joint scale where the filter is used:
    // long closed-loop episodes (in the short random-action ones it hardly leaves its start-up
    // transient).
    let mut all = ts.clone();
    all.extend(closed.iter().cloned());
    let steps: usize = all.iter().map(|t| t.estimate_error().count()).sum();
    let r = fit::measurement_std(&all);
    // Measured either way (it is printed); the fit uses the part the weight asks for.
    let measured_correlation = fit::measurement_correlation(&all);
    let correlation = fit::weighted_correlation(measured_correlation, args.correlation_weight());
    let (mut fitted, tried) = fit::fit_process_noise(&closed, r, correlation);
    let random_nees = random_nees_of(&fitted);
    let ts = all;
    let (filtered, nees) = fit::replay_figures(&ts, &fitted);
    let (_, closed_nees) = fit::replay_figures(&closed, &fitted);
    let raw = ts.iter().fold(RmseAccumulator::default(), |mut a, t| {
        a.merge(&t.estimate_error());
        a
    });
    fitted.fit = serde_json::json!({
        "command": format!("cartpole fit-filter --episodes {} --closed-loop-episodes {} --seed {}{}{}", args.episodes, args.closed_loop_episodes, args.seed, args.correlation_flag(), args.camera.as_ref().map(|c| format!(" --camera {}", c.display())).unwrap_or_default()),
        "agent": agent.display().to_string(),
        "estimator": model.display().to_string(),
        "trajectories": ts.len(),
        "estimated_steps": steps,
        "selection": "the process scale (x measurement std) with the smallest mean squared closed-loop RMSE %, then Q and R scaled together to a closed-loop mean NEES of 4",
        "measurement_residual_std": r,
        "process_scale_tried_vs_mean_nees": tried,
        "mean_nees": nees,
        "mean_nees_closed_loop": closed_nees,
        "mean_nees_random_action": random_nees,
        "raw_rmse_pct": raw.rmse_pct(),
        "filtered_rmse_pct": filtered.rmse_pct(),
    });
    let out = resolve_filter_noise(args.out.as_deref(), &model);
    noise::save(&fitted, &out)?;
    println!(
        "fitted on {} trajectories, {steps} estimated steps",
        ts.len()
    );
    println!(
        "{:<28} {:>10} {:>10} {:>10} {:>10}",
        "", "x", "x_dot", "theta", "theta_dot"
    );
    let row = |name: &str, v: [f64; 4], prec: usize| {
        println!(
            "{name:<28} {:>10.prec$e} {:>10.prec$e} {:>10.prec$e} {:>10.prec$e}",
            v[0], v[1], v[2], v[3]
        )
    };
    row("estimator residual std (SI)", r, 2);
    row("measurement std (SI)", fitted.measurement_std, 2);
    row("process std per step (SI)", fitted.process_std, 2);
    let pct = |name: &str, v: [f64; 4]| {
        println!(
            "{name:<28} {:>10.2} {:>10.2} {:>10.2} {:>10.2}",
            v[0], v[1], v[2], v[3]
        )
    };
    for (name, c) in ["x", "x_dot", "theta", "theta_dot"]
        .iter()
        .zip(measured_correlation)
    {
        pct(&format!("error correlation, {name}"), c);
    }
    let weight = args.correlation_weight();
    if weight == 0.0 {
        println!("(the fit leaves that correlation out: R is diagonal; --correlated uses it)");
    } else {
        println!("(R takes {weight} of each off-diagonal)");
    }
    pct("RMSE %, estimator", raw.rmse_pct());
    pct("RMSE %, EKF", filtered.rmse_pct());
    println!(
        "mean NEES {nees:.2} (4 when consistent): closed loop {closed_nees:.2}, random actions {random_nees:.2}; written to {}",
        out.display()
    );
    println!(
        "\nprocess noise scale (x measurement std) vs mean NEES and RMSE % in closed loop, before\n\
         the joint scaling (the fit takes the smallest RMSE, then scales Q and R to NEES 4):"
    );
    for (scale, nees, rmse) in &tried {
        println!(
            "  {scale:>9.2e}  NEES {nees:>9.2}  RMSE % {:.2} / {:.2} / {:.2} / {:.2}",
            rmse[0], rmse[1], rmse[2], rmse[3]
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::unit_interval;

    #[test]
    fn the_correlation_weight_must_be_a_number_in_the_unit_interval() {
        assert_eq!(unit_interval("0.8"), Ok(0.8));
        assert_eq!(unit_interval("1"), Ok(1.0));
        assert!(unit_interval("1.5").unwrap_err().contains("not in [0, 1]"));
        assert!(unit_interval("NaN").unwrap_err().contains("not in [0, 1]"));
        assert!(unit_interval("lots").unwrap_err().contains("not a number"));
    }
}
