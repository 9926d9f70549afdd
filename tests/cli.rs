//! The command-line contracts scripting users rely on, run through the real binary.

use std::process::Command;

fn cartpole(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cartpole"))
        .args(args)
        .output()
        .expect("binary runs")
}

#[test]
fn rollout_prints_one_parseable_json_line_per_step_and_stops_at_termination() {
    let actions = vec!["1"; 60].join(",");
    let out = cartpole(&["rollout", "--state", "0,0,0.1,0", "--actions", &actions]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(
        lines.len() < 60,
        "pushing right from a right-leaning pole terminates early"
    );
    let last = lines.last().unwrap();
    assert_eq!(last["terminated"], true);
    assert!(
        lines[..lines.len() - 1]
            .iter()
            .all(|l| l["terminated"] == false && l["reward"] == 1.0)
    );
    assert_eq!(lines[0]["step"], 1);
    // Floats round-trip: the printed state steps on to the next printed state exactly.
    let s0: Vec<f64> = lines[0]["state"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let s1: Vec<f64> = lines[1]["state"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let next = cartpole::sim::dynamics::step(
        cartpole::sim::State::from_array([s0[0], s0[1], s0[2], s0[3]]),
        cartpole::sim::Action::PushRight,
    );
    assert_eq!(next.to_array().to_vec(), s1);

    let out = cartpole(&[
        "rollout",
        "--state",
        "0,0,0.1,0",
        "--actions",
        &actions,
        "--ignore-termination",
    ]);
    let n = String::from_utf8(out.stdout).unwrap().lines().count();
    assert_eq!(n, 60);
}

#[test]
fn render_writes_a_png_of_the_asked_size() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.png");
    let out = cartpole(&[
        "render",
        "--state",
        "-1,0,-0.1,0",
        "--width",
        "128",
        "--height",
        "96",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let img = cartpole::vision::RgbImage::load_png(&path).unwrap();
    assert_eq!((img.width, img.height), (128, 96));
}

#[test]
fn bench_train_step_writes_its_figures_as_json() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("step.json");
    let out = cartpole(&[
        "--log",
        "warn",
        "bench",
        "train-step",
        "--batch",
        "4",
        "--repeats",
        "1",
        "--no-blocks",
        "--shards",
        "2",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["batch"], 4);
    assert_eq!(v["sharded"]["shards"], 2);
    assert!(v["sharded"]["windows_per_s"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(v["default_conv"], "Im2col");
    assert!(v["windows_per_s"].as_f64().unwrap() > 0.0, "{v}");
    // Both convolutions timed, unsharded.
    let steps = v["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 2);
    let im2col = steps.iter().find(|s| s["conv"] == "Im2col").unwrap();
    assert!(im2col["windows_per_s"].as_f64().unwrap() > 0.0, "{v}");
    // The headline is the step as train-estimator runs it by default: the host backward pass,
    // in 2 shards (timed beside 1).
    let host = v["host_backprop"].as_array().unwrap();
    assert_eq!(host.len(), 2, "{v}");
    assert_eq!(host[0]["shards"], 1);
    assert_eq!(host[1]["shards"], 2);
    assert!(host[1]["gradients_ms"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(host[1]["windows_per_s"], v["windows_per_s"]);
}

#[test]
fn bad_arguments_fail_with_a_message_not_a_panic() {
    for args in [
        vec!["rollout", "--state", "1,2,3", "--actions", "0"],
        vec!["rollout", "--state", "0,0,0,0", "--actions", "0,7"],
        vec![
            "render",
            "--state",
            "0,0,0,0",
            "--width",
            "0",
            "--out",
            "/tmp/x.png",
        ],
        vec![
            "estimate",
            "--model",
            "/nonexistent/model",
            "--actions",
            "0",
            "/nonexistent.png",
        ],
        vec!["train-estimator", "--dataset", "/nonexistent/ds"],
    ] {
        let out = cartpole(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
        assert!(err.contains("error"), "{args:?}: {err}");
    }
}

#[test]
fn collect_is_deterministic_and_respects_the_bin_cap() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, seed: &str| {
        let p = dir.path().join(name);
        let out = cartpole(&[
            "collect",
            "--samples",
            "1500",
            "--bin-cap",
            "30",
            "--seed",
            seed,
            "--quiet",
            "--out",
            p.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        p
    };
    let (a, b, c) = (run("a", "4"), run("b", "4"), run("c", "5"));
    for f in [
        "frames.npz",
        "windows.npy",
        "actions.npy",
        "targets.npy",
        "frame_states.npy",
        "manifest.json",
    ] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs for the same seed"
        );
    }
    assert_ne!(
        std::fs::read(a.join("targets.npy")).unwrap(),
        std::fs::read(c.join("targets.npy")).unwrap()
    );
    let ds = cartpole::estimator::Dataset::load(&a).unwrap();
    assert_eq!(ds.len(), 1500);
    assert!(ds.manifest.bin_counts.iter().all(|&n| n <= 30));
    assert!(a.join("state_histogram.png").exists());
}

#[test]
fn train_estimator_installs_its_model_in_its_own_run_directory() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, run) = (dir.path().join("ds"), dir.path().join("run"));
    let p = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let collect = cartpole(&["collect", "--samples", "200", "--quiet", "--out", &p(&ds)]);
    assert!(
        collect.status.success(),
        "{}",
        String::from_utf8_lossy(&collect.stderr)
    );
    let train = cartpole(&[
        "--log",
        "warn",
        "train-estimator",
        "--dataset",
        &p(&ds),
        "--run-dir",
        &p(&run),
        "--max-windows",
        "64",
        "--eval-every",
        "32",
        "--val-windows",
        "16",
        "--quiet",
    ]);
    assert!(
        train.status.success(),
        "{}",
        String::from_utf8_lossy(&train.stderr)
    );
    // Without --out the model goes under --run-dir, not into a fixed default shared by all runs.
    let model = run.join("model");
    let dev = burn::prelude::Device::flex();
    cartpole::estimator::model_dir::load_estimator(&model, &dev).expect("a loadable model");
    assert!(model.join("training_report.json").exists());
    assert!(String::from_utf8_lossy(&train.stdout).contains(&p(&model)));
}

/// A copy of a shipped model directory (weights and config only).
fn model_copy(dir: &std::path::Path, shipped: &str, name: &str) -> std::path::PathBuf {
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(shipped);
    let dst = dir.join(name);
    std::fs::create_dir_all(&dst).unwrap();
    for f in ["model.bpk", "model_config.json"] {
        std::fs::copy(src.join(f), dst.join(f)).unwrap();
    }
    dst
}

#[test]
fn bad_files_fail_with_a_message_naming_them_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Models: truncated weights, an agent's weights where the estimator's belong (wrong
    // architecture), a config of another version, a missing directory.
    let truncated = model_copy(d, "estimator", "truncated");
    let bytes = std::fs::read(truncated.join("model.bpk")).unwrap();
    std::fs::write(truncated.join("model.bpk"), &bytes[..bytes.len() / 3]).unwrap();
    let wrong_arch = model_copy(d, "estimator", "wrong_arch");
    std::fs::copy(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/dqn_full_state/model.bpk"),
        wrong_arch.join("model.bpk"),
    )
    .unwrap();
    let wrong_version = model_copy(d, "dqn_estimated_state", "wrong_version");
    std::fs::write(
        wrong_version.join("model_config.json"),
        r#"{"version": 99}"#,
    )
    .unwrap();
    // A dataset with a corrupt manifest, and one with truncated frames.
    let ds = d.join("ds");
    let out = cartpole(&[
        "collect",
        "--samples",
        "300",
        "--quiet",
        "--out",
        ds.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let bad_manifest = d.join("bad_manifest");
    std::fs::create_dir_all(&bad_manifest).unwrap();
    for e in std::fs::read_dir(&ds).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), bad_manifest.join(e.file_name())).unwrap();
    }
    std::fs::write(bad_manifest.join("manifest.json"), "{ truncated").unwrap();
    // A dataset whose targets.npy header claims 10^12 rows (8 TB): refused before allocation.
    let huge_claim = d.join("huge_claim");
    std::fs::create_dir_all(&huge_claim).unwrap();
    for e in std::fs::read_dir(&ds).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), huge_claim.join(e.file_name())).unwrap();
    }
    let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000, 4), }\n";
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    npy.extend((header.len() as u16).to_le_bytes());
    npy.extend(header.as_bytes());
    npy.extend([0u8; 64]);
    std::fs::write(huge_claim.join("targets.npy"), npy).unwrap();
    // An agent whose config asks for 3 actions (it used to panic at the first state).
    let three_actions = model_copy(d, "dqn_full_state", "three_actions");
    std::fs::write(
        three_actions.join("model_config.json"),
        r#"{"observation": 4, "hidden": 64, "actions": 3}"#,
    )
    .unwrap();
    let frames = ds.join("frames.npz");
    let fb = std::fs::read(&frames).unwrap();
    std::fs::write(&frames, &fb[..fb.len() / 2]).unwrap();
    let bad_toml = d.join("bad.toml");
    std::fs::write(&bad_toml, "[launch\nepisodes = ").unwrap();
    let p = |x: &std::path::Path| x.to_str().unwrap().to_string();

    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![
                "node".into(),
                "estimator".into(),
                "--model".into(),
                p(&truncated),
            ],
            "model.bpk",
        ),
        (
            vec!["launch".into(), "--estimator".into(), p(&wrong_arch)],
            "model.bpk",
        ),
        (
            vec![
                "node".into(),
                "controller".into(),
                "--agent".into(),
                p(&wrong_version),
            ],
            "model_config.json",
        ),
        (
            vec![
                "node".into(),
                "controller".into(),
                "--agent".into(),
                p(&d.join("missing")),
            ],
            "missing",
        ),
        (
            vec![
                "train-estimator".into(),
                "--dataset".into(),
                p(&bad_manifest),
                "--run-dir".into(),
                p(&d.join("r1")),
            ],
            "manifest.json",
        ),
        (
            vec![
                "train-estimator".into(),
                "--dataset".into(),
                p(&ds),
                "--run-dir".into(),
                p(&d.join("r2")),
            ],
            "frames.npz",
        ),
        (
            vec!["--config".into(), p(&bad_toml), "launch".into()],
            "bad.toml",
        ),
        (
            vec![
                "train-estimator".into(),
                "--dataset".into(),
                p(&huge_claim),
                "--run-dir".into(),
                p(&d.join("r3")),
            ],
            "targets.npy",
        ),
        (
            vec![
                "node".into(),
                "controller".into(),
                "--agent".into(),
                p(&three_actions),
            ],
            "invalid: actions = 3",
        ),
    ];
    for (args, names) in cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = cartpole(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
        assert!(
            err.contains("rror") && err.contains(names),
            "{args:?} should name {names}: {err}"
        );
    }
}
