//! `cartpole launch --lockstep` over real DDS (three participants, loopback-only namespace)
//! plays exactly the trajectories of the in-process evaluation loop, bit for bit: same starts,
//! same warm-up actions, same frames, same estimates, same commands. Both loops are checked: the
//! default one (EKF-filtered estimate, the agent trained on it) and the paper's (`--paper`: the
//! raw estimate, its agent). The shipped estimator runs as it was trained, and once more told
//! that it estimates the other target, so both ways perception times a window are checked.

mod common;

use cartpole::control::policy::GreedyPolicy;
use cartpole::eval::rollout::run_episode;
use cartpole::filter::FilterKind;
use cartpole::model_io::Shipped;
use cartpole::perception::closed_loop::Observer;
use cartpole::perception::{load, shipped_agent_for};
use cartpole::sim::camera::RenderPath;
use cartpole::sim::episode::episode_seed;
use common::{cartpole_bin, in_netns, run_ok};

use std::path::Path;

fn estimator_dir() -> std::path::PathBuf {
    Shipped::Estimator.dir()
}

fn launch_lockstep(
    width: usize,
    height: usize,
    episodes: usize,
    seed: u64,
    estimator: &Path,
    filter: FilterKind,
) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("launch.json");
    let bin = cartpole_bin();
    let (w, h, n, s) = (
        width.to_string(),
        height.to_string(),
        episodes.to_string(),
        seed.to_string(),
    );
    let args = [
        "launch",
        "--lockstep",
        "--quiet",
        "--trajectories",
        "--episodes",
        &n,
        "--seed",
        &s,
        "--width",
        &w,
        "--height",
        &h,
        "--json",
        json.to_str().unwrap(),
        "--estimator",
        estimator.to_str().unwrap(),
        // Discovery once stalled ~30 s here (three launches at once), before the nodes polled
        // their match counts (`context::until_matched`); this test is about the trajectories,
        // not discovery time, so it keeps a wide margin.
        "--discovery-timeout",
        "120",
    ];
    let mut args = args.to_vec();
    if filter == FilterKind::None {
        args.push("--paper");
    }
    run_ok(in_netns(bin.to_str().unwrap(), &args));
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
}

fn assert_same_as_evaluate(
    report: &serde_json::Value,
    path: RenderPath,
    seed: u64,
    estimator: &Path,
    filter: FilterKind,
) {
    let policy = GreedyPolicy::load(&shipped_agent_for(filter).dir()).unwrap();
    let episodes = report["camera_sim"]["episodes"].as_array().unwrap();
    assert!(!episodes.is_empty());
    assert_eq!(report["camera_sim"]["commands_missing"], 0, "{report:#}");
    for (i, ep) in episodes.iter().enumerate() {
        let perception = load(estimator, filter, None).unwrap();
        let (want, _) = run_episode(
            &policy,
            Observer::perceiving(perception, path),
            episode_seed(seed, i),
        );
        let got_states: Vec<[f64; 4]> = serde_json::from_value(ep["states"].clone()).unwrap();
        let got_actions: Vec<u8> = serde_json::from_value(ep["actions"].clone()).unwrap();
        assert_eq!(got_actions, want.actions, "episode {i}: actions differ");
        assert_eq!(
            got_states.len(),
            want.states.len(),
            "episode {i}: lengths differ"
        );
        for (k, (g, w)) in got_states.iter().zip(&want.states).enumerate() {
            let bits = |s: &[f64; 4]| s.map(f64::to_bits);
            assert_eq!(bits(g), bits(w), "episode {i} step {k}: {g:?} vs {w:?}");
        }
    }
}

#[test]
fn lockstep_64x64_reproduces_the_evaluation_loop() {
    for filter in [FilterKind::Ekf, FilterKind::None] {
        let report = launch_lockstep(64, 64, 2, 0, &estimator_dir(), filter);
        assert_same_as_evaluate(&report, RenderPath::Direct64, 0, &estimator_dir(), filter);
        assert_eq!(report["frames_lost"], 0);
    }
}

#[test]
fn lockstep_600x400_reproduces_the_camera_path() {
    let report = launch_lockstep(600, 400, 1, 7, &estimator_dir(), FilterKind::Ekf);
    assert_same_as_evaluate(
        &report,
        RenderPath::Resize600x400,
        7,
        &estimator_dir(),
        FilterKind::Ekf,
    );
}

/// The shipped estimator's weights, told they estimate the other target.
fn other_target_copy(dir: &Path) -> std::path::PathBuf {
    let out = dir.join("estimator");
    std::fs::create_dir(&out).unwrap();
    for f in ["model.bpk", "filter.json"] {
        std::fs::copy(estimator_dir().join(f), out.join(f)).unwrap();
    }
    let config = std::fs::read_to_string(estimator_dir().join("model_config.json")).unwrap();
    let mut config: serde_json::Value = serde_json::from_str(&config).unwrap();
    let other = match config["target"].as_str() {
        Some("current") => "next",
        _ => "current",
    };
    config["target"] = other.into();
    std::fs::write(out.join("model_config.json"), config.to_string()).unwrap();
    out
}

#[test]
fn lockstep_reproduces_the_evaluation_loop_for_the_other_target() {
    let dir = tempfile::tempdir().unwrap();
    let estimator = other_target_copy(dir.path());
    for filter in [FilterKind::Ekf, FilterKind::None] {
        let report = launch_lockstep(64, 64, 2, 3, &estimator, filter);
        assert_same_as_evaluate(&report, RenderPath::Direct64, 3, &estimator, filter);
        let states = report["estimator"]["states_published"].as_u64().unwrap();
        assert!(states > 0, "{report:#}");
    }
}
