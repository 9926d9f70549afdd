//! `cartpole bench pipeline` over real DDS: the three nodes as three processes, their
//! timelines joined by stamp into the per-stage breakdown, and clean shutdowns. What is checked
//! is behaviour (every frame is joined into a whole path, the stages add up to it, nothing is
//! lost, no node logs an ERROR), not speed: the figures belong in docs/benchmarks.md.

mod common;

use common::{cartpole_bin, in_netns, read_json, run_ok};

#[test]
fn the_pipeline_bench_names_where_each_frame_spends_its_time() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("pipeline.json");
    let bin = cartpole_bin();
    let out = run_ok(in_netns(
        bin.to_str().unwrap(),
        &[
            "--log",
            "warn",
            "bench",
            "pipeline",
            "--seconds",
            "4",
            "--warmup",
            "2",
            "--sizes",
            "128x128",
            "--lockstep-episodes",
            "1",
            "--json",
            json.to_str().unwrap(),
        ],
    ));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stdout}");
    let r = read_json(&json);
    let size = &r["at_30_hz"][0];
    assert_eq!(size["frames_lost"], 0, "{size}");
    let b = &size["stages"];
    let frames = b["frames"].as_u64().unwrap();
    // 4 s at 30 Hz after the warm-up: nearly every frame has all 13 marks of its path.
    assert!(frames >= 100, "only {frames} frames joined: {b}");
    let stages = b["stages"].as_array().unwrap();
    let names: Vec<&str> = stages
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "render",
            "publish image",
            "image transport",
            "decode and resize",
            "CNN",
            "GRU and head",
            "EKF",
            "publish state",
            "state transport",
            "DQN",
            "publish command",
            "command transport"
        ]
    );
    // The tail column is a mean over the slowest frames' own stages, so it adds up to their
    // mean whole path exactly (each frame's stages telescope to its total).
    let tail_sum: f64 = stages
        .iter()
        .map(|s| s["slowest_mean_ms"].as_f64().unwrap())
        .sum();
    let tail_total = b["total"]["slowest_mean_ms"].as_f64().unwrap();
    assert!(
        (tail_sum - tail_total).abs() < 1e-6,
        "{tail_sum} vs {tail_total}"
    );
    // Real work took real time: the CNN and the transport are never free.
    for stage in ["CNN", "image transport"] {
        let s = stages.iter().find(|s| s["stage"] == stage).unwrap();
        assert!(s["p50_ms"].as_f64().unwrap() > 0.0, "{s}");
    }
    assert!(stdout.contains("where a frame's time goes"), "{stdout}");
    // Lockstep in one process and in three plays the same episode step for step (the frames,
    // the estimator and the agent are deterministic), every step with its command.
    let lockstep = &r["lockstep"][0];
    let three = &lockstep["three_processes"];
    assert!(lockstep["steps"].as_u64().unwrap() > 0, "{lockstep}");
    assert_eq!(three["steps"], lockstep["steps"], "{lockstep}");
    assert_eq!(three["commands_missing"], 0, "{lockstep}");
    assert!(three["steps_per_s"].as_f64().unwrap() > 0.0, "{lockstep}");
    // Every node and the lockstep launcher stopped without an ERROR (RustDDS logs one when
    // endpoints are removed faster than its event loop takes them).
    let errors: Vec<&str> = stderr.lines().filter(|l| l.contains(" ERROR ")).collect();
    assert!(errors.is_empty(), "errors:\n{}", errors.join("\n"));
}
