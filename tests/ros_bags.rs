//! Bags, end to end. `cartpole launch --record` writes an MCAP bag that two readers we did not
//! write (Python's mcap + mcap-ros2-support, and rosbags) read back with the run's counts and
//! values; `cartpole estimate --bag` reads a bag that rosbags wrote (other topics, a driver's
//! stamps) and gives the estimates the live node gave; `cartpole node replay` feeds the
//! recording to the estimator and controller nodes, which answer as they did live. Needs the
//! venv of `scripts/setup_ros_venv.sh` (ignored by a plain `cargo test`; `scripts/test` runs it).

mod common;

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use cartpole::ros::bag::read_messages;
use cartpole::ros::msgs::{CartPoleAction, CartPoleState};
use common::{
    NodeProcess, cartpole_bin, lockstep_launch, repo, rerun_in_netns, run_ok, tail, venv_python,
};

/// (episode, step) -> state, of one topic of a bag.
fn states(bag: &Path, topic: &str) -> HashMap<(u32, u64), CartPoleState> {
    read_messages(bag, &[topic.to_string()])
        .unwrap()
        .iter()
        .map(|m| {
            let s: CartPoleState = m.decode().unwrap();
            ((s.episode, s.step), s)
        })
        .collect()
}

fn actions(bag: &Path, topic: &str) -> HashMap<(u32, u64), u8> {
    read_messages(bag, &[topic.to_string()])
        .unwrap()
        .iter()
        .map(|m| {
            let a: CartPoleAction = m.decode().unwrap();
            ((a.episode, a.step), a.action)
        })
        .collect()
}

/// Waits for a node that ends on its own; its JSON report.
fn finished(mut node: NodeProcess, within: Duration) -> serde_json::Value {
    let deadline = Instant::now() + within;
    while node.alive() {
        assert!(
            Instant::now() < deadline,
            "did not finish:\n{}",
            tail(&node.log(), 30)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        node.child.wait().unwrap().success(),
        "{}",
        tail(&node.log(), 30)
    );
    serde_json::from_str(&std::fs::read_to_string(&node.stdout).unwrap()).unwrap()
}

/// RMSE % of `estimate --bag BAG --state-topic /cartpole/true_state EXTRA...` (its `--json`
/// written to `json`).
fn bag_rmse(bag: &Path, json: &Path, extra: &[&str]) -> Vec<f64> {
    let (bag, json_arg) = (bag.to_str().unwrap(), json.to_str().unwrap());
    let mut args = vec![
        "estimate",
        "--bag",
        bag,
        "--state-topic",
        "/cartpole/true_state",
        "--json",
        json_arg,
    ];
    args.extend_from_slice(extra);
    run_ok(cartpole(&args));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    serde_json::from_value(r["rmse_pct"].clone()).unwrap()
}

fn cartpole(args: &[&str]) -> Command {
    let mut c = Command::new(cartpole_bin());
    c.args(args).current_dir(repo());
    c
}

#[test]
#[ignore = "needs the ROS 2 venv from scripts/setup_ros_venv.sh; scripts/test builds it and runs this"]
fn a_recorded_run_reads_back_estimates_offline_and_replays() {
    if rerun_in_netns("a_recorded_run_reads_back_estimates_offline_and_replays") {
        return;
    }
    let python = venv_python();
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_string();

    // 1. Record the default loop, two episodes in lockstep.
    let mut record = lockstep_launch(&dir.path().join("launch.json"));
    record.args(["--trajectories", "--record", &d("run")]);
    run_ok(record);
    let launch: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("launch.json")).unwrap()).unwrap();
    let frames = launch["frames_published"].as_u64().unwrap();
    assert!(frames >= 200, "{launch}");
    assert_eq!(
        launch["recorder"]["topics"]["/cartpole/image_raw"]["messages"],
        frames
    );

    // 2. Two foreign readers check it; rosbags writes a bag of its own.
    let out = run_ok({
        let mut c = Command::new(&python);
        c.arg(repo().join("tests/interop/bag_check.py"))
            .args([d("run"), d("launch.json")])
            .arg(repo().join("msgs/msg"))
            .arg(d("rosbags_bag"));
        c
    });
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    eprintln!("foreign readers: {summary}");
    assert_eq!(summary["rosbags_bag_frames"], frames);

    // 3. Offline estimation of the rosbags bag gives what the node gave live.
    let out = run_ok(cartpole(&[
        "estimate",
        "--bag",
        &d("rosbags_bag"),
        "--image-topic",
        "/camera/image_raw",
        "--action-topic",
        "/rig/applied_action",
        "--state-topic",
        "/rig/encoders",
        "--filter",
        "ekf",
        "--json",
        &d("estimate.json"),
    ]));
    let live = states(&dir.path().join("run"), "/cartpole/estimated_state");
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut same = 0;
    for l in &lines {
        let key = (
            l["episode"].as_u64().unwrap() as u32,
            l["step"].as_u64().unwrap(),
        );
        let filtered: Vec<f64> = serde_json::from_value(l["filtered"].clone()).unwrap();
        if let Some(s) = live.get(&key) {
            let diff = filtered
                .iter()
                .zip(s.to_array())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(
                diff < 1e-9,
                "step {key:?}: offline {filtered:?} vs live {:?}",
                s.to_array()
            );
            same += 1;
        }
    }
    assert!(
        same as f64 >= 0.99 * live.len() as f64,
        "{same} of {} live estimates matched",
        live.len()
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("estimate.json")).unwrap()).unwrap();
    let rmse: Vec<f64> = serde_json::from_value(report["rmse_pct"].clone()).unwrap();
    eprintln!("estimate --bag: {} estimates, RMSE % {rmse:?}", lines.len());
    assert!(
        rmse.iter()
            .zip([1.0, 5.0, 3.0, 5.0])
            .all(|(r, max)| *r < max),
        "{report}"
    );

    // 4. Replay drives the estimator and controller nodes; they answer as they did live.
    let est = NodeProcess::start(
        dir.path(),
        "estimator",
        &["node", "estimator", "--image-reliability", "reliable"],
    );
    // The recording's stamps are from when it was made: no age limit.
    let ctl = NodeProcess::start(
        dir.path(),
        "controller",
        &["node", "controller", "--max-state-age-ms", "0"],
    );
    let rec = NodeProcess::start(
        dir.path(),
        "recorder",
        &[
            "record",
            "--out",
            &d("replayed.mcap"),
            "--topics",
            "/cartpole/estimated_state,/cartpole/action",
        ],
    );
    let replay = NodeProcess::start(
        dir.path(),
        "replay",
        &["node", "replay", "--bag", &d("run"), "--rate", "0"],
    );
    let replay_report = finished(replay, Duration::from_secs(120));
    std::thread::sleep(Duration::from_millis(500));
    let est_report = est.stop();
    ctl.stop();
    rec.stop();
    eprintln!("replay: {replay_report}\nestimator: {est_report}");
    assert_eq!(replay_report["frames"], frames);
    let replayed = dir.path().join("replayed.mcap");
    let again = states(&replayed, "/cartpole/estimated_state");
    let mut same = 0;
    for (key, s) in &again {
        if let Some(l) = live.get(key) {
            assert_eq!(s.to_array(), l.to_array(), "estimate of {key:?}");
            same += 1;
        }
    }
    assert!(
        same as f64 >= 0.99 * live.len() as f64,
        "{same} of {} live estimates replayed",
        live.len()
    );
    let live_cmds = actions(&dir.path().join("run"), "/cartpole/action");
    let cmds = actions(&replayed, "/cartpole/action");
    let agree = cmds
        .iter()
        .filter(|(k, a)| live_cmds.get(k) == Some(a))
        .count();
    assert!(
        agree as f64 >= 0.99 * live_cmds.len() as f64,
        "{agree} of {} commands agree",
        live_cmds.len()
    );
}

/// The compressed transport end to end: the camera sends JPEG (`image_raw/compressed`), the
/// estimator decodes it, the loop balances; the bag holds the JPEGs, which `estimate --bag`
/// and a replay into an estimator on the compressed transport both estimate.
#[test]
fn a_compressed_camera_runs_records_and_replays() {
    if rerun_in_netns("a_compressed_camera_runs_records_and_replays") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    run_ok(cartpole(&[
        "launch",
        "--lockstep",
        "--episodes",
        "1",
        "--width",
        "160",
        "--height",
        "120",
        "--quiet",
        "--image-transport",
        "compressed",
        "--jpeg-quality",
        "75",
        "--json",
        &d("launch.json"),
        "--record",
        &d("jpeg.mcap"),
    ]));
    let launch: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("launch.json")).unwrap()).unwrap();
    assert_eq!(launch["episodes_balanced_to_500"], 1, "{launch}");
    let rmse: Vec<f64> = serde_json::from_value(launch["estimate_rmse_pct"].clone()).unwrap();
    assert!(
        rmse.iter().all(|r| *r < 5.0),
        "estimate RMSE % on JPEG q75 frames: {rmse:?}"
    );
    let bag = dir.path().join("jpeg.mcap");
    let jpegs = read_messages(&bag, &["/cartpole/image_raw/compressed".into()]).unwrap();
    assert_eq!(
        jpegs.len() as u64,
        launch["frames_published"].as_u64().unwrap()
    );
    let first: cartpole::ros::msgs::CompressedImage = jpegs[0].decode().unwrap();
    assert_eq!(first.format, "rgb8; jpeg compressed bgr8");
    assert_eq!(&first.data[..2], &[0xFF, 0xD8], "a JPEG starts with SOI");
    assert!(
        read_messages(&bag, &["/cartpole/image_raw".into()])
            .unwrap()
            .is_empty()
    );

    let out = run_ok(cartpole(&[
        "estimate",
        "--bag",
        &d("jpeg.mcap"),
        "--state-topic",
        "/cartpole/true_state",
        "--filter",
        "ekf",
        "--json",
        &d("estimate.json"),
    ]));
    let offline = String::from_utf8_lossy(&out.stdout).lines().count();
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("estimate.json")).unwrap()).unwrap();
    assert_eq!(report["image_topic"], "/cartpole/image_raw/compressed");
    assert_eq!(
        offline as u64,
        launch["estimator"]["states_published"].as_u64().unwrap()
    );

    let est = NodeProcess::start(
        dir.path(),
        "estimator",
        &[
            "node",
            "estimator",
            "--image-transport",
            "compressed",
            "--image-reliability",
            "reliable",
        ],
    );
    let replay = NodeProcess::start(
        dir.path(),
        "replay",
        &["node", "replay", "--bag", &d("jpeg.mcap"), "--rate", "0"],
    );
    let once = finished(replay, Duration::from_secs(60));
    std::thread::sleep(Duration::from_millis(300));
    let est_report = est.stop();
    let per_pass = launch["estimator"]["states_published"].as_u64().unwrap();
    assert_eq!(est_report["states_published"], per_pass, "{est_report}");
    assert_eq!(est_report["rejected"], serde_json::json!({}));

    // --loop: every pass is stamped after the one before, so the estimator takes them all.
    let est = NodeProcess::start(
        dir.path(),
        "estimator_loop",
        &[
            "node",
            "estimator",
            "--image-transport",
            "compressed",
            "--image-reliability",
            "reliable",
        ],
    );
    let looping = NodeProcess::start(
        dir.path(),
        "replay_loop",
        &[
            "node",
            "replay",
            "--bag",
            &d("jpeg.mcap"),
            "--rate",
            "0",
            "--loop",
        ],
    );
    std::thread::sleep(Duration::from_secs_f64(
        2.0 + 3.5 * once["seconds"].as_f64().unwrap(),
    ));
    let looped = looping.stop();
    std::thread::sleep(Duration::from_millis(300));
    let est_report = est.stop();
    assert!(looped["passes"].as_u64().unwrap() >= 2, "{looped}");
    assert_eq!(est_report["pairing"]["frames_stale"], 0, "{est_report}");
    assert!(
        est_report["states_published"].as_u64().unwrap() >= 2 * per_pass,
        "{est_report}"
    );

    // --rate R keeps the recorded timing, R times faster.
    let recorded_s = launch["seconds"].as_f64().unwrap();
    let paced = NodeProcess::start(
        dir.path(),
        "replay_paced",
        &[
            "node",
            "replay",
            "--bag",
            &d("jpeg.mcap"),
            "--rate",
            "4",
            "--wait-for-peers",
            "0",
        ],
    );
    let paced = finished(paced, Duration::from_secs(60));
    // Both reports time the playing alone (no linger or shutdown after it).
    let took = paced["seconds"].as_f64().unwrap();
    assert!(
        (took - recorded_s / 4.0).abs() < 0.15 * recorded_s / 4.0 + 0.1,
        "a {recorded_s:.2} s recording at rate 4 took {took:.2} s"
    );
}

/// Calibration from a recording: a loop through a moved, zoomed camera is recorded with its
/// true states; `cartpole calibrate` finds the track's centre and scale from 5 s of it;
/// `estimate --bag --camera` through the calibrated window is far better than without for the
/// clean-camera model, and the shipped estimator meets the calibrated targets through it.
#[test]
fn a_moved_camera_is_calibrated_from_a_recording() {
    if rerun_in_netns("a_moved_camera_is_calibrated_from_a_recording") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    // Zoomed out 8 %, 20 px right, 12 px down (600x400 canvas pixels), seen at 300x200.
    std::fs::write(
        d("cam.toml"),
        "[pose]\noffset_x_px = 20\noffset_y_px = 12\nzoom = 0.92\n",
    )
    .unwrap();
    // The true-state agent balances whatever the camera: the recording's states are real.
    run_ok(cartpole(&[
        "launch",
        "--lockstep",
        "--episodes",
        "1",
        "--width",
        "300",
        "--height",
        "200",
        "--quiet",
        "--camera",
        &d("cam.toml"),
        "--record",
        &d("moved.mcap"),
        "--json",
        &d("launch.json"),
    ]));
    // The estimator node had no calibration to go by (the camera file has none yet): it
    // learnt the camera's scale and level from the frames it received over DDS.
    let launch: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("launch.json")).unwrap()).unwrap();
    let learnt = &launch["estimator"]["self_calibration"];
    let learnt_scale = learnt["px_per_m"].as_f64().unwrap() / (62.5 * 0.92);
    assert!(
        (learnt_scale - 1.0).abs() < 0.02 && learnt["roll_deg"].as_f64().unwrap().abs() < 0.1,
        "the node's self-calibration: {learnt}"
    );
    assert!(learnt["frames"].as_u64().unwrap() >= 100, "{learnt}");
    // And it learnt the wall behind the cart (white here, so whether it flattens is the
    // tolerance's call; the unit tests pin both cases).
    let wall = &launch["estimator"]["wall"];
    assert!(wall["frames"].as_u64().unwrap() >= 16, "{wall}");
    assert!(wall["known_share"].as_f64().unwrap() > 0.5, "{wall}");
    let out = run_ok(cartpole(&[
        "calibrate",
        "--bag",
        &d("moved.mcap"),
        "--state-topic",
        "/cartpole/true_state",
        "--seconds",
        "5",
        "--camera",
        &d("cam.toml"),
    ]));
    eprintln!("{}", String::from_utf8_lossy(&out.stdout));
    let cal = cartpole::perception::calibration::load(&dir.path().join("cam.toml"))
        .unwrap()
        .unwrap();
    // 300x200 is half the canvas: 62.5 px per metre, zoomed; x = 0 at 150 + 10 px.
    let (scale, centre) = (
        cal.track.px_per_m / (62.5 * 0.92),
        cal.track.centre_px - 160.0,
    );
    assert!(
        (scale - 1.0).abs() < 0.01,
        "scale off by {:.2} %",
        100.0 * (scale - 1.0)
    );
    assert!(centre.abs() < 0.5, "centre off by {centre:.2} px");

    // What the calibration gains shows on the clean-camera model, which was never shown a
    // moved camera (the shipped one, trained on drawn poses, reads this one at theta 1.64 % as
    // it is); the shipped one is held to the calibrated targets below.
    let rmse = |label: &str, extra: &[&str]| -> Vec<f64> {
        let mut args = vec!["--model", "models/estimator_clean_camera"];
        args.extend_from_slice(extra);
        bag_rmse(
            &dir.path().join("moved.mcap"),
            &dir.path().join(format!("est_{label}.json")),
            &args,
        )
    };
    let before = rmse(
        "raw",
        &["--self-calibrate", "false", "--flatten-wall", "false"],
    );
    let camera = d("cam.toml");
    let after = rmse("states", &["--camera", &camera]);
    eprintln!("RMSE % through the moved camera: {before:?}; calibrated: {after:?}");
    let shipped = bag_rmse(
        &dir.path().join("moved.mcap"),
        &dir.path().join("est_shipped.json"),
        &["--camera", &camera],
    );
    eprintln!("RMSE % of the shipped estimator, calibrated: {shipped:?}");
    assert!(
        shipped[0] < 0.5 && shipped[2] < 2.5,
        "shipped, calibrated RMSE % {shipped:?}"
    );
    assert!(
        after[0] < 0.5 && after[2] < 2.5,
        "calibrated RMSE % {after:?}"
    );
    assert!(after[0] < before[0] / 3.0, "{before:?} -> {after:?}");

    // Without the states: the scale and the row from the frames alone (x = 0 is taken at the
    // image's centre, 10 px left of the truth here, so x stays off but theta need not).
    let frames_cam = d("frames.toml");
    let out = run_ok(cartpole(&[
        "calibrate",
        "--bag",
        &d("moved.mcap"),
        "--seconds",
        "5",
        "--camera",
        &frames_cam,
    ]));
    eprintln!("{}", String::from_utf8_lossy(&out.stdout));
    let cal = cartpole::perception::calibration::load(&dir.path().join("frames.toml"))
        .unwrap()
        .unwrap();
    let scale = cal.track.px_per_m / (62.5 * 0.92);
    assert!(cal.track.from_frames, "{cal:?}");
    assert!(
        (scale - 1.0).abs() < 0.02 && cal.track.roll_deg.abs() < 0.1,
        "from frames: scale off by {:.2} %, roll {:.2} deg",
        100.0 * (scale - 1.0),
        cal.track.roll_deg
    );
    let through_frames = rmse("frames", &["--camera", &frames_cam]);
    eprintln!("RMSE % calibrated from frames alone: {through_frames:?}");
    assert!(
        through_frames[2] < 0.6 * before[2] && through_frames[3] < before[3],
        "{before:?} -> {through_frames:?}"
    );
    // With no camera file the estimator learns the same geometry from the bag's first frames
    // (one episode, no resets: x = 0 at the image's centre, as above).
    let learnt = rmse("self", &[]);
    eprintln!("RMSE % self-calibrated: {learnt:?}");
    assert!(
        learnt[2] < 0.6 * before[2] && learnt[3] < before[3],
        "{before:?} -> {learnt:?}"
    );
}

/// Fine-tuning from a recording (docs/own_camera.md), at a small scale: a camera outside the
/// randomisation ranges (zoomed out 20 %, 40 px right, a textured wall) is recorded while the
/// controller drives from the true state (a rig's encoders), calibrated, turned into a dataset
/// by `collect --from-bag`, and a short fine-tune from the shipped model lowers the error on a
/// second recording it never saw. Both are recorded in lockstep: at a fixed rate the steps
/// whose command came late, and so both trajectories, followed the machine's load (inside the
/// full suite one run's mean RMSE fell only to 0.87x, where runs on their own gave 0.67-0.71x).
/// In lockstep every run gives the same figures: mean 2.00 -> 1.59 % (0.795x), theta 5.04 ->
/// 2.87 %.
#[test]
fn a_short_fine_tune_from_a_recording_lowers_the_error_on_an_unseen_camera() {
    if rerun_in_netns("a_short_fine_tune_from_a_recording_lowers_the_error_on_an_unseen_camera") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    std::fs::write(
        d("cam.toml"),
        "[pose]\noffset_x_px = 40\noffset_y_px = 10\nzoom = 0.8\n\
         [background]\nkind = \"texture\"\na = [230, 210, 170]\nb = [170, 200, 230]\ncell_px = 32\n",
    )
    .unwrap();
    let record = |bag: &str, seed: &str| {
        let out = run_ok(cartpole(&[
            "launch",
            "--episodes",
            "1",
            "--seed",
            seed,
            "--rate",
            "60",
            "--width",
            "300",
            "--height",
            "200",
            "--quiet",
            "--camera",
            &d("cam.toml"),
            "--drive-on-true-state",
            "--lockstep",
            "--record",
            &d(bag),
        ]));
        eprintln!("{}", tail(&String::from_utf8_lossy(&out.stdout), 3));
    };
    record("train.mcap", "100");
    record("test.mcap", "200");
    run_ok(cartpole(&[
        "calibrate",
        "--bag",
        &d("train.mcap"),
        "--state-topic",
        "/cartpole/true_state",
        "--seconds",
        "5",
        "--camera",
        &d("cam.toml"),
    ]));
    let out = run_ok(cartpole(&[
        "collect",
        "--from-bag",
        &d("train.mcap"),
        "--state-topic",
        "/cartpole/true_state",
        "--camera",
        &d("cam.toml"),
        "--out",
        &d("ds"),
    ]));
    eprintln!("{}", String::from_utf8_lossy(&out.stdout));
    let ds = cartpole::estimator::Dataset::load(&dir.path().join("ds")).unwrap();
    assert_eq!(ds.manifest.render, "bag");
    assert!(ds.len() >= 300, "{} windows", ds.len());
    // Every window's frames are consecutive steps, each with its measured state.
    let truth = states(&dir.path().join("train.mcap"), "/cartpole/true_state");
    let near = ds
        .frame_states
        .iter()
        .filter(|s| truth.values().any(|t| t.to_array() == **s));
    assert_eq!(
        near.count(),
        ds.frame_states.len(),
        "frame states are the recorded ones"
    );
    run_ok(cartpole(&[
        "train-estimator",
        "--dataset",
        &d("ds"),
        "--init-from",
        "models/estimator",
        "--target",
        "current",
        "--lr",
        "3e-4",
        "--max-windows",
        "1600",
        "--eval-every",
        "800",
        "--val-windows",
        "64",
        "--run-dir",
        &d("run"),
        "--out",
        &d("tuned"),
        "--quiet",
    ]));
    let rmse = |model: &str| -> Vec<f64> {
        let camera = d("cam.toml");
        bag_rmse(
            &dir.path().join("test.mcap"),
            &dir.path().join(format!("{}.json", model.replace('/', "_"))),
            &["--camera", &camera, "--model", model],
        )
    };
    let shipped = rmse("models/estimator");
    let tuned = rmse(&d("tuned"));
    eprintln!("held-out recording, RMSE %: shipped {shipped:?}; fine-tuned {tuned:?}");
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(
        mean(&tuned) < 0.8 * mean(&shipped),
        "{shipped:?} -> {tuned:?}"
    );
    assert!(tuned[2] < shipped[2], "theta: {shipped:?} -> {tuned:?}");
}
