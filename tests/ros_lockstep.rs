//! `cartpole launch --lockstep` over real DDS (three participants, loopback-only namespace)
//! plays exactly the trajectories of the in-process evaluation loop, bit for bit: same starts,
//! same warm-up actions, same frames, same estimates, same commands. The shipped estimator runs
//! as it was trained, and once more told that it estimates the other target, so both ways of
//! feeding the node's ring are checked.

mod common;

use cartpole::cli::control_cmds::streaming_estimator;
use cartpole::control::closed_loop::Observer;
use cartpole::control::policy::{GreedyPolicy, shipped_dir};
use cartpole::estimator::RenderPath;
use cartpole::estimator::bundle::shipped_dir as estimator_dir;
use cartpole::eval::rollout::{episode_seed, run_episode};
use common::{cartpole_bin, in_netns, run_ok};

use std::path::Path;

fn launch_lockstep(
    width: usize,
    height: usize,
    episodes: usize,
    seed: u64,
    estimator: &Path,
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
    run_ok(in_netns(bin.to_str().unwrap(), &args));
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
}

fn assert_same_as_evaluate(
    report: &serde_json::Value,
    path: RenderPath,
    seed: u64,
    estimator: &Path,
) {
    let policy = GreedyPolicy::load(&shipped_dir("estimated")).unwrap();
    let episodes = report["camera_sim"]["episodes"].as_array().unwrap();
    assert!(!episodes.is_empty());
    assert_eq!(report["camera_sim"]["commands_missing"], 0, "{report:#}");
    for (i, ep) in episodes.iter().enumerate() {
        let est = streaming_estimator(estimator).unwrap();
        let (want, _) = run_episode(
            &policy,
            Observer::estimated_via(est, path),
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
    let report = launch_lockstep(64, 64, 2, 0, &estimator_dir());
    assert_same_as_evaluate(&report, RenderPath::Direct64, 0, &estimator_dir());
    assert_eq!(report["frames_lost"], 0);
}

#[test]
fn lockstep_600x400_reproduces_the_camera_path() {
    let report = launch_lockstep(600, 400, 1, 7, &estimator_dir());
    assert_same_as_evaluate(&report, RenderPath::Resize600x400, 7, &estimator_dir());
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
    let report = launch_lockstep(64, 64, 2, 3, &estimator);
    assert_same_as_evaluate(&report, RenderPath::Direct64, 3, &estimator);
    let states = report["estimator"]["states_published"].as_u64().unwrap();
    assert!(states > 0, "{report:#}");
}
