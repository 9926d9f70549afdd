//! The models in `models/` load and control: what the README's main job runs.

use cartpole::control::policy::GreedyPolicy;
use cartpole::eval::report::{estimator_report, evaluate_agent};
use cartpole::model_io::Shipped;
use cartpole::perception::closed_loop::Observer;

#[test]
fn shipped_agents_balance_and_the_estimator_tracks() {
    let full =
        GreedyPolicy::load(&Shipped::FullStateAgent.dir()).expect("shipped full-state agent");
    let estimated = GreedyPolicy::load(&Shipped::EstimatedStateAgent.dir())
        .expect("shipped estimated-state agent");
    let est = cartpole::perception::load_estimator(&cartpole::model_io::Shipped::Estimator.dir())
        .expect("shipped estimator");
    let (full_report, _) = evaluate_agent(&full, Observer::TrueState, 11, 3);
    assert_eq!(full_report.success_rate, 1.0, "{full_report:?}");
    let (est_report, ts) = evaluate_agent(&estimated, Observer::estimated(est), 11, 3);
    // A random policy lasts ~20 steps; the shipped agent far longer (see its model card).
    assert!(est_report.mean_length > 100.0, "{est_report:?}");
    let rmse = estimator_report(&ts).rmse_pct.to_array();
    assert!(
        rmse.iter().all(|&v| v < 10.0),
        "closed-loop RMSE % {rmse:?}"
    );
}

#[derive(serde::Deserialize)]
struct GymEpisode {
    frames: Vec<String>,
    actions: Vec<u8>,
    states: Vec<[f64; 4]>,
}

/// `cartpole estimate` on frames gymnasium's own renderer drew (600x400 PNGs).
#[test]
fn estimate_tracks_a_gymnasium_rendered_episode() {
    let dir = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/episode"
    ));
    let ep: GymEpisode =
        serde_json::from_str(&std::fs::read_to_string(dir.join("episode.json")).unwrap()).unwrap();
    let actions: Vec<String> = ep.actions.iter().map(|a| a.to_string()).collect();
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_cartpole"));
    cmd.arg("estimate").arg("--actions").arg(actions.join(","));
    ep.frames.iter().for_each(|f| {
        cmd.arg(dir.join(f));
    });
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut rmse = cartpole::metrics::RmseAccumulator::default();
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), ep.frames.len() - 3, "one line per full window");
    for l in &lines {
        let step = l["step"].as_u64().unwrap() as usize;
        let s: Vec<f64> = l["state"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        rmse.add(&ep.states[step], &[s[0], s[1], s[2], s[3]]);
    }
    let pct = rmse.rmse_pct();
    eprintln!("RMSE % on gymnasium's frames: {pct:?}");
    assert!(pct.iter().all(|&v| v < 6.0), "RMSE % {pct:?}");
}

/// The shipped EKF noise model. Where it was calibrated (closed loop with the agent on the raw
/// estimate, held-out episodes here) it is consistent, mean NEES near 4. In the loop it serves
/// (the agent trained on the filtered estimate, acting on it) the filtered estimate beats the
/// learned one on every state, several times on the velocities, and its covariance is within a
/// factor of two of the errors' (that loop holds the pole tighter, where the estimator errs less
/// than its fitted noise, so the filter is on the cautious side there).
#[test]
fn the_shipped_filter_cuts_the_velocity_error_and_is_consistent() {
    use cartpole::filter::{Ekf, fit, noise};
    let n = noise::load(&noise::shipped_path()).expect("shipped filter.json");
    let estimator = || {
        cartpole::perception::load_estimator(&cartpole::model_io::Shipped::Estimator.dir()).unwrap()
    };

    let raw_agent = GreedyPolicy::load(&Shipped::EstimatedStateAgent.dir()).unwrap();
    let (_, calibration_loop) = evaluate_agent(&raw_agent, Observer::estimated(estimator()), 21, 5);
    let (_, nees) = fit::replay_figures(&calibration_loop, &n);
    eprintln!("mean NEES where the filter was calibrated: {nees}");
    assert!((3.0..5.5).contains(&nees), "mean NEES {nees}");

    let agent = GreedyPolicy::load(&Shipped::FilteredStateAgent.dir()).unwrap();
    let observer = Observer::estimated(estimator()).with_filter(Some(Ekf::new(&n)));
    let (report, ts) = evaluate_agent(&agent, observer, 21, 3);
    assert_eq!(report.success_rate, 1.0, "{report:?}");
    // Replayed over the learned estimates the loop recorded, the filter gives what it gave
    // online, and its figures.
    let (replayed, _) = fit::replay(&ts[0], &n);
    assert_eq!(ts[0].observations[4..], replayed[4..]);
    let (filtered, nees) = fit::replay_figures(&ts, &n);
    let raw = estimator_report(&ts).rmse_pct.to_array();
    let f = filtered.rmse_pct();
    assert!(
        f[1] < raw[1] / 3.0 && f[3] < raw[3] / 3.0,
        "EKF {f:?} vs estimator {raw:?}"
    );
    assert!(
        f.iter().zip(&raw).all(|(a, b)| a < b),
        "EKF {f:?} vs estimator {raw:?}"
    );
    eprintln!("EKF {f:?} vs estimator {raw:?}, mean NEES {nees}");
    // The noise is calibrated along the raw agent's episodes (NEES 4 there). The filtered agent
    // balances tighter, where the estimator errs less, so here the covariance may be
    // conservative (NEES 1.8 with the estimator of 2026-12-17, 1.4 with the one before); it
    // must not be overconfident, nor looser than 2x in standard deviation.
    assert!((1.0..8.0).contains(&nees), "mean NEES {nees}");
}

/// The shipped estimator gives the same states through burn's `Conv2d` and through the im2col
/// convolution it runs by default, on windows of rendered frames.
#[test]
fn both_convolutions_give_the_shipped_estimators_output() {
    use burn::prelude::*;
    use cartpole::estimator::model::ConvImpl;
    use cartpole::sim::State;
    use cartpole::sim::camera::{FrameMaker, RenderPath};
    use cartpole::vision::{FRAME_BYTES, to_chw_f32};

    let device = Device::flex();
    let model = cartpole::estimator::model_dir::load_estimator(
        &cartpole::model_io::Shipped::Estimator.dir(),
        &device,
    )
    .unwrap();
    let mut maker = FrameMaker::new(RenderPath::Direct64);
    let (windows, mut pixels) = (6, Vec::new());
    let mut frame = vec![0u8; FRAME_BYTES];
    for k in 0..windows * 4 {
        let s = State::new(-1.5 + 0.12 * k as f64, 0.3, 0.15 - 0.013 * k as f64, -0.4);
        maker.make_into(&s, &mut frame);
        to_chw_f32(&frame, &mut pixels);
    }
    let frames = Tensor::<5>::from_data(TensorData::new(pixels, [windows, 4, 3, 64, 64]), &device);
    let actions: Vec<f32> = (0..windows * 4)
        .map(|k| (k % 3 == 0) as u8 as f32)
        .collect();
    let actions = Tensor::<2>::from_data(TensorData::new(actions, [windows, 4]), &device);
    let burn = model.forward_with(frames.clone(), actions.clone(), ConvImpl::Burn);
    let im2col = model.forward_with(frames, actions, ConvImpl::Im2col);
    let diff = (burn.clone() - im2col).abs().max().into_scalar::<f32>();
    let scale = burn.abs().max().into_scalar::<f32>();
    assert!(scale > 0.01, "a non-trivial output");
    assert!(diff < 1e-5, "normalised outputs differ by {diff}");
}

/// Theta RMSE % (steps-weighted over both kinds of start) of `cartpole evaluate-estimator` with
/// `model` through `camera` on a few held-out episodes, the wall flattened or as seen.
fn theta_rmse_through(model: &str, camera: &str, flatten_wall: bool) -> f64 {
    let root = env!("CARGO_MANIFEST_DIR");
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("r.json");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cartpole"))
        .args([
            "--log",
            "warn",
            "evaluate-estimator",
            "--episodes",
            "6",
            "--seed",
            "1",
        ])
        .arg("--model")
        .arg(format!("{root}/{model}"))
        .arg("--camera")
        .arg(format!("{root}/{camera}"))
        .args([
            "--flatten-wall",
            if flatten_wall { "true" } else { "false" },
        ])
        .arg("--plots")
        .arg(dir.path().join("plots"))
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let (mut sq, mut n) = (0.0, 0.0);
    for part in r["random_action"].as_array().unwrap() {
        let e = &part["estimator"];
        let steps = e["steps"].as_f64().unwrap();
        sq += e["rmse_pct"]["theta"].as_f64().unwrap().powi(2) * steps;
        n += steps;
    }
    (sq / n).sqrt()
}

/// The shipped estimator, trained on randomised cameras, reads theta through a camera the
/// clean-camera model was never shown (a checker wall), where that one is about as good as
/// guessing (docs/cameras.md); and with the wall learnt and flattened, the clean-camera model
/// reads it far better too.
#[test]
fn the_shipped_estimator_sees_through_a_foreign_wall() {
    let camera = "docs/cameras/textured_background.toml";
    let clean = theta_rmse_through("models/estimator_clean_camera", camera, false);
    let shipped = theta_rmse_through("models/estimator", camera, false);
    let flattened = theta_rmse_through("models/estimator_clean_camera", camera, true);
    eprintln!(
        "theta RMSE % through {camera}: clean-camera model {clean:.2}, shipped {shipped:.2}, \
         clean-camera model with the wall flattened {flattened:.2}"
    );
    assert!(
        shipped < 4.0 && shipped < clean / 3.0,
        "shipped {shipped}, clean-camera model {clean}"
    );
    assert!(flattened < 0.6 * clean, "{clean} -> {flattened}");
}
