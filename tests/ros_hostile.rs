//! Hostile peers over DDS, without DDS Security: a plain rclpy participant on the loop's domain
//! (`tests/interop/rogue_peer.py`) commands the cart, and sends frames, applied actions and
//! estimates stamped at the end of time, for step 2^63, with x = 1e39. The loop must not notice:
//! the same episodes, balanced, with the same tracking as without it, every rogue message
//! refused and counted. Two launches on one domain each keep their own loop, and SIGTERM stops
//! a launch as Ctrl-C does. Runs inside a loopback-only namespace; the rogue needs the ROS 2
//! venv (`scripts/test` builds it and runs it).

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{PythonPeer, cartpole_bin, lockstep_launch, read_json, repo, rerun_in_netns, run_ok};

const NOT_IN_RIG: &str = "publisher outside this launch";

fn launch(dir: &Path, name: &str) -> serde_json::Value {
    let json = dir.join(name);
    run_ok(lockstep_launch(&json));
    read_json(&json)
}

/// The attacked loop: six lockstep episodes (~6 s here), so the rogue has time to meet it.
const ATTACKED_EPISODES: &str = "6";

fn long_launch(dir: &Path, name: &str) -> serde_json::Value {
    let json = dir.join(name);
    let mut c = lockstep_launch(&json);
    c.args(["--episodes", ATTACKED_EPISODES]);
    run_ok(c);
    read_json(&json)
}

/// The readers of ours each rogue publisher must match: commands (the camera sim and the
/// launch's monitor), frames and applied actions (the estimator), estimates (the controller
/// and the monitor).
const OUR_READERS: [(&str, u64); 4] = [
    ("commands", 2),
    ("frames", 1),
    ("applied_actions", 1),
    ("estimates", 2),
];

/// Whether discovery between the rogue and the launch was complete by the middle of the run,
/// from the rogue's own match counts at each of its ticks. Discovery between RustDDS and Fast
/// DDS participants usually completes within the first tick, but in 2 of 21 runs here (and
/// once in CI) a node of ours had nothing to refuse; where the counts were printed, the rogue
/// had never matched that node's reader in the whole run. Such a run proves nothing about that
/// node. The other direction too: once every reader of ours had matched, the rogue's own
/// reader of the true state had not matched the sim's writer (it heard 0 states and so sent no
/// command), a run that proves nothing about the sim.
fn discovery_complete(sent: &serde_json::Value) -> bool {
    let readers_matched = OUR_READERS.iter().all(|(key, want)| {
        let ticks = sent["readers"][key].as_array().cloned().unwrap_or_default();
        ticks
            .get(ticks.len() / 2)
            .and_then(|v| v.as_u64())
            .is_some_and(|n| n >= *want)
    });
    readers_matched && sent["states_heard"].as_u64().unwrap_or(0) > 100
}

/// One attacked run: starts the rogue, runs the launch beside it, stops the rogue; returns
/// what the launch reported and what the rogue sent, or `None` when the launch's nodes never
/// found each other. That is RustDDS's discovery deadlock (`src/cli/nodes.rs`, `block_on`),
/// seen once in a launch started beside the rogue; the launch exits with its discovery error
/// instead of hanging, and the run is repeated like one whose discovery was incomplete.
fn attacked_run(dir: &Path, attempt: usize) -> Option<(serde_json::Value, serde_json::Value)> {
    let rogue = PythonPeer::start(dir, &format!("rogue{attempt}"), "rogue_peer.py");
    let json = dir.join(format!("attacked{attempt}.json"));
    let mut c = lockstep_launch(&json);
    c.args(["--episodes", ATTACKED_EPISODES]);
    let out = c.output().expect("spawn the launch");
    let sent = rogue.stop();
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() && stderr.contains("did not discover its peers") {
        eprintln!(
            "attempt {attempt}: the launch's nodes never found each other:\n{}",
            common::tail(&stderr, 5)
        );
        return None;
    }
    assert!(
        out.status.success(),
        "the attacked launch failed:\n{}",
        common::tail(&stderr, 40)
    );
    Some((read_json(&json), sent))
}

fn refused(report: &serde_json::Value, node: &str) -> u64 {
    report[node]["rejected"][NOT_IN_RIG].as_u64().unwrap_or(0)
}

#[test]
#[ignore = "needs the ROS 2 venv from scripts/setup_ros_venv.sh; scripts/test builds it and runs this"]
fn a_rogue_participant_changes_nothing_in_a_launch() {
    if rerun_in_netns("a_rogue_participant_changes_nothing_in_a_launch") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let alone = long_launch(dir.path(), "alone.json");

    let mut attempt = 0;
    let (attacked, sent) = loop {
        attempt += 1;
        let Some((attacked, sent)) = attacked_run(dir.path(), attempt) else {
            assert!(
                attempt < 3,
                "three attacked launches in a row failed discovery"
            );
            continue;
        };
        eprintln!(
            "attempt {attempt}: rogue sent {sent}; refused: camera_sim {}, estimator {}, \
             controller {}; commands missing {}",
            refused(&attacked, "camera_sim"),
            refused(&attacked, "estimator"),
            refused(&attacked, "controller"),
            attacked["commands_missing"]
        );
        // Whatever discovery did, the rogue changed nothing.
        assert_eq!(attacked["tracking_mae_pct"], alone["tracking_mae_pct"]);
        assert_eq!(attacked["estimate_rmse_pct"], alone["estimate_rmse_pct"]);
        if discovery_complete(&sent) {
            break (attacked, sent);
        }
        assert!(
            attempt < 3,
            "three runs in a row without the rogue matching all our readers and hearing our \
             states: {sent}"
        );
    };

    // The rogue was there: it heard our states and each node refused what it sent.
    assert!(sent["states_heard"].as_u64().unwrap() > 100, "{sent}");
    for node in ["camera_sim", "estimator", "controller"] {
        assert!(refused(&attacked, node) > 0, "{node}: {}", attacked[node]);
    }
    // ...and changed nothing: the same episodes, step for step, every command in time.
    assert_eq!(
        attacked["episodes_balanced_to_500"], alone["episodes_balanced_to_500"],
        "{attacked}"
    );
    assert_eq!(attacked["tracking_mae_pct"], alone["tracking_mae_pct"]);
    assert_eq!(attacked["estimate_rmse_pct"], alone["estimate_rmse_pct"]);
    assert_eq!(attacked["commands_missing"], 0);
}

#[test]
fn two_launches_on_one_domain_each_keep_their_own_loop() {
    if rerun_in_netns("two_launches_on_one_domain_each_keep_their_own_loop") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let alone = launch(dir.path(), "alone.json");
    let (a, b) = (dir.path().join("a.json"), dir.path().join("b.json"));
    let first = lockstep_launch(&a).spawn().unwrap();
    let second = lockstep_launch(&b).spawn().unwrap();
    for (mut child, name) in [(first, "first"), (second, "second")] {
        assert!(child.wait().unwrap().success(), "the {name} launch failed");
    }
    let (a, b) = (read_json(&a), read_json(&b));
    eprintln!(
        "refused from the other launch: a {}/{}/{}, b {}/{}/{}",
        refused(&a, "camera_sim"),
        refused(&a, "estimator"),
        refused(&a, "controller"),
        refused(&b, "camera_sim"),
        refused(&b, "estimator"),
        refused(&b, "controller")
    );
    for r in [&a, &b] {
        assert_eq!(r["episodes_balanced_to_500"], 2, "{r}");
        // Each heard the other (both were running) and took nothing from it.
        assert!(refused(r, "estimator") > 0, "{}", r["estimator"]);
        // Every frame of its own camera reached its estimator: the other launch's frames share
        // the participant's image cache, and before the estimator drained it on a thread of its
        // own (`ros::inbox`) they pushed one out now and then on a busy machine.
        assert_eq!(r["frames_lost"], 0, "{}", r["estimator"]);
        assert_eq!(r["tracking_mae_pct"], alone["tracking_mae_pct"]);
        // The monitor paired every step (in CI once it missed some, with the tracking equal,
        // before it read through deep caches).
        assert_eq!(r["estimate_steps"], alone["estimate_steps"]);
        assert_eq!(r["estimate_rmse_pct"], alone["estimate_rmse_pct"]);
    }
}

#[test]
fn sigterm_stops_a_launch_as_ctrl_c_does() {
    if rerun_in_netns("sigterm_stops_a_launch_as_ctrl_c_does") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("run.json");
    // Until stopped (`--episodes 0`), at 30 Hz.
    let mut child = Command::new(cartpole_bin())
        .args([
            "--log",
            "info",
            "launch",
            "--episodes",
            "0",
            "--width",
            "128",
            "--height",
            "128",
            "--quiet",
            "--json",
        ])
        .arg(&json)
        .current_dir(repo())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(8));
    assert!(
        child.try_wait().unwrap().is_none(),
        "the launch ended by itself"
    );
    let t = Instant::now();
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{}", common::tail(&log, 30));
    assert!(
        log.contains("SIGTERM: stopping"),
        "{}",
        common::tail(&log, 30)
    );
    eprintln!("stopped {:.1} s after SIGTERM", t.elapsed().as_secs_f64());
    let report = read_json(&json);
    assert!(
        report["frames_published"].as_u64().unwrap() > 30,
        "{report}"
    );
    assert_eq!(report["frames_lost"], 0, "{report}");
}
