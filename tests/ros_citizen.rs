//! Our nodes as ROS 2 citizens, checked from rclpy (`tests/interop/citizen_probe.py`): a node
//! started with rcl's `--ros-args` (namespace, node name, a remap, `-p`, `--params-file`) shows
//! up under that name with those topics; its parameters answer `ros2 param`'s services with
//! descriptors, and a change made from rclpy is seen on the wire, one out of range and one
//! read-only are refused with a reason; two launches in their own namespaces keep their own
//! loops; a lockstep launch with `use_sim_time` publishes `/clock`, stamps with it, and rclpy
//! follows it. Runs inside a loopback-only namespace; needs the ROS 2 venv (`scripts/test` builds
//! it and runs this).

mod common;

use std::process::{Command, Stdio};

use common::{NodeProcess, cartpole_bin, lockstep_launch, repo, rerun_in_netns, tail, venv_python};

fn probe(args: &[&str]) -> Command {
    let mut c = Command::new(venv_python());
    c.arg(repo().join("tests/interop/citizen_probe.py"))
        .args(args)
        .current_dir(repo());
    c
}

fn probe_result(out: &std::process::Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .next_back()
        .unwrap_or_else(|| {
            panic!(
                "the probe printed no result:\n{stdout}\n{}",
                tail(&String::from_utf8_lossy(&out.stderr), 40)
            )
        })
}

/// Runs `attempt` (one short run with the probe beside it, returning the probe's verdict) until
/// the verdict is not "starved" (too little of the run reached the probe), three times at most.
/// Discovery between the probe's Fast DDS participant and ours sometimes leaves an endpoint
/// unmatched for a whole short run (measured with the rogue's match counts,
/// `tests/ros_hostile.rs`); a wrong value fails at once.
fn with_discovery_retries(mut attempt: impl FnMut() -> serde_json::Value) -> serde_json::Value {
    for n in 1..=3 {
        let verdict = attempt();
        if !verdict["starved"].as_bool().unwrap_or(false) || n == 3 {
            return verdict;
        }
        eprintln!("attempt {n}: the probe heard too little: {verdict}");
    }
    unreachable!("the third attempt returns")
}

#[test]
#[ignore = "needs the ROS 2 venv from scripts/setup_ros_venv.sh; scripts/test builds it and runs this"]
fn ros_args_parameters_and_names_work_from_rclpy() {
    if rerun_in_netns("ros_args_parameters_and_names_work_from_rclpy") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // The file's `/**` rate is overridden by `-p`; its section for this node sets the rest.
    let params = dir.path().join("params.yaml");
    std::fs::write(
        &params,
        "/**:\n  ros__parameters:\n    rate: 15.0\n/rig7/cam:\n  ros__parameters:\n    \
         missing_command: push-right\n    seed: 5\n",
    )
    .unwrap();
    let sim = NodeProcess::start(
        dir.path(),
        "sim",
        &[
            "node",
            "camera-sim",
            "--width",
            "128",
            "--height",
            "128",
            "--wait-for-peers",
            "0",
            "--ros-args",
            "-r",
            "__ns:=/rig7",
            "-r",
            "__node:=cam",
            "-r",
            "true_state:=/rig7/truth",
            "--params-file",
            params.to_str().unwrap(),
            "-p",
            "rate:=20.0",
        ],
    );
    let out = probe(&["params", "--node", "/rig7/cam"]).output().unwrap();
    let result = probe_result(&out);
    let log_file = sim.stderr.clone();
    let report = sim.stop();
    let log = std::fs::read_to_string(log_file).unwrap();
    eprintln!("{result}");
    assert_eq!(result["ok"], true, "{result}\n{}", tail(&log, 30));
    // The sim played on after the change.
    assert!(
        report["frames_published"].as_u64().unwrap() > 60,
        "{report}"
    );
    // ...and stopped cleanly: every endpoint (its parameter services' too) closed before its
    // participant, so RustDDS had nothing to complain about.
    let errors: Vec<&str> = log.lines().filter(|l| l.contains(" ERROR ")).collect();
    assert!(
        errors.is_empty(),
        "errors in the sim's log:\n{}",
        errors.join("\n")
    );
}

#[test]
#[ignore = "needs the ROS 2 venv from scripts/setup_ros_venv.sh; scripts/test builds it and runs this"]
fn two_launches_in_their_own_namespaces_keep_their_own_loops() {
    if rerun_in_netns("two_launches_in_their_own_namespaces_keep_their_own_loops") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // Each attempt writes the launches' reports over the last one's.
    let json = |rig: &str| {
        dir.path()
            .join(format!("{}.json", rig.trim_start_matches('/')))
    };
    let seen = with_discovery_retries(|| {
        let watcher = probe(&["rigs", "--rigs", "/rig1", "/rig2"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let launch = |rig: &str| {
            lockstep_launch(&json(rig))
                .args(["--ros-args", "-r", &format!("__ns:={rig}")])
                .spawn()
                .unwrap()
        };
        let (mut a, mut b) = (launch("/rig1"), launch("/rig2"));
        assert!(a.wait().unwrap().success(), "the /rig1 launch failed");
        assert!(b.wait().unwrap().success(), "the /rig2 launch failed");
        probe_result(&watcher.wait_with_output().unwrap())
    });
    eprintln!("{seen}");
    assert_eq!(seen["ok"], true, "{seen}");
    for rig in ["/rig1", "/rig2"] {
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(json(rig)).unwrap()).unwrap();
        assert_eq!(r["episodes_balanced_to_500"], 2, "{r}");
        // In one namespace each would refuse the other's traffic (ros_hostile's test); apart,
        // neither hears the other at all.
        for node in ["camera_sim", "estimator", "controller"] {
            assert_eq!(
                r[node]["rejected"],
                serde_json::json!({}),
                "{node}: {}",
                r[node]
            );
        }
    }
    // A node run the plain way is still under /cartpole (checked by ros_interop); `launch`
    // with a bad namespace is refused before anything starts.
    let out = Command::new(cartpole_bin())
        .args(["launch", "--ros-args", "-r", "__ns:=rig3"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("absolute"));
}

#[test]
#[ignore = "needs the ROS 2 venv from scripts/setup_ros_venv.sh; scripts/test builds it and runs this"]
fn lockstep_publishes_a_simulated_clock_that_rclpy_follows() {
    if rerun_in_netns("lockstep_publishes_a_simulated_clock_that_rclpy_follows") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (wall, sim) = (dir.path().join("wall.json"), dir.path().join("sim.json"));
    let one_episode = |json: &std::path::Path| {
        let mut c = lockstep_launch(json);
        c.args(["--episodes", "1"]);
        c
    };
    assert!(one_episode(&wall).status().unwrap().success());
    let seen = with_discovery_retries(|| {
        let watcher = probe(&["clock"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut c = one_episode(&sim);
        c.args(["--ros-args", "-p", "use_sim_time:=true"]);
        assert!(c.status().unwrap().success(), "the sim-time launch failed");
        probe_result(&watcher.wait_with_output().unwrap())
    });
    eprintln!("{seen}");
    assert_eq!(seen["ok"], true, "{seen}");
    // The clock changes the stamps, not the loop: the same episode, step for step.
    let read = |p: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let (wall, sim) = (read(&wall), read(&sim));
    assert_eq!(sim["episodes_balanced_to_500"], 1, "{sim}");
    assert_eq!(sim["tracking_mae_pct"], wall["tracking_mae_pct"]);
    assert_eq!(sim["estimate_rmse_pct"], wall["estimate_rmse_pct"]);
    for node in ["camera_sim", "estimator", "controller"] {
        assert_eq!(
            sim[node]["rejected"],
            serde_json::json!({}),
            "{node}: {}",
            sim[node]
        );
    }
}
