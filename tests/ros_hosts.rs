//! The nodes across hosts: camera_sim, estimator and controller each in its own network
//! namespace, joined by a virtual bridge (veth pairs, an address each, multicast on the LAN:
//! `launch_scripts/three_hosts.sh`), standing for three machines on one switch. The closed loop
//! must run at 600x400 and 30 Hz with every frame reaching the estimator and most steps
//! commanded in time. All of it inside a loopback-only sandbox namespace, so nothing leaves
//! this machine.
//!
//! The DDS loop runs on a jumbo-frame LAN (MTU 9000, as camera networks are set up). At MTU
//! 1500 RustDDS sends a 720 kB frame as ~570 datagrams, multicast to every participant on the
//! LAN, and the sim's RustDDS thread alone spends ~19 ms of every 33 ms frame on them. With all
//! three "hosts" on this machine's two cores, how many commands then missed the sim's 30 ms
//! wait followed the machine's load, from 10 to 299 of 600 in runs on their own the same
//! evening (docs/ros.md, "Across hosts"). At MTU 9000 the same script gave p50 10.2 ms and 24
//! of 598 late in one of the slow stretches. The same loop runs over Zenoh through a router,
//! with multicast off on every host (docs/ros.md, "Over Zenoh").

mod common;

use common::{cartpole_bin, in_netns, repo, rerun_in_netns, run_ok};

const SECONDS: f64 = 20.0;

/// What `three_hosts.sh` left: each node's report, the hosts' addresses, the output folder.
struct Run {
    sim: serde_json::Value,
    est: serde_json::Value,
    ctl: serde_json::Value,
    hosts: String,
    out: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

/// One loop of three hosts at a time (each test reruns itself in a sandbox, held meanwhile):
/// two at once would share the 2 cores CI has.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn my_turn() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs the loop on three hosts for `SECONDS` at 600x400 (`env`: the script's settings).
fn three_hosts(env: &[(&str, &str)]) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("hosts");
    let script = repo().join("launch_scripts/three_hosts.sh");
    // Already inside the sandbox: the script makes its hosts here.
    let mut c = in_netns(
        script.to_str().unwrap(),
        &[
            cartpole_bin().to_str().unwrap(),
            out.to_str().unwrap(),
            &SECONDS.to_string(),
            "--width",
            "600",
            "--height",
            "400",
            "--command-wait-ms",
            "30",
        ],
    );
    c.env("CARTPOLE_IN_NETNS", "1").envs(env.iter().copied());
    run_ok(c);
    let read = |name: &str| -> serde_json::Value {
        let text = std::fs::read_to_string(out.join(format!("{name}.json"))).unwrap();
        serde_json::from_str(&text).unwrap_or_else(|e| {
            let log = std::fs::read_to_string(out.join(format!("{name}.log"))).unwrap();
            panic!(
                "{name}'s report is not JSON ({e}): {text}\n{}",
                common::tail(&log, 30)
            )
        })
    };
    Run {
        sim: read("sim"),
        est: read("estimator"),
        ctl: read("controller"),
        hosts: std::fs::read_to_string(out.join("hosts.txt")).unwrap(),
        out,
        _dir: dir,
    }
}

/// The closed loop ran across the hosts: 30 Hz, all but `frames_may_drop` of the frames received
/// (a fraction), most steps commanded in time (all but `steps_may_miss`, a fraction).
fn assert_loop_closed(run: &Run, frames_may_drop: f64, steps_may_miss: f64) {
    let (sim, est, ctl, hosts) = (&run.sim, &run.est, &run.ctl, &run.hosts);
    let published = sim["frames_published"].as_u64().unwrap();
    let applied = sim["commands_applied"].as_u64().unwrap();
    let latency = &sim["image_to_action"];
    eprintln!(
        "{hosts}frames {published} published, {} received; commands {applied} applied, {} \
         missing; image to action p50 {} ms, p99 {} ms, max {} ms",
        est["frames_received"],
        sim["commands_missing"],
        latency["p50_ms"],
        latency["p99_ms"],
        latency["max_ms"]
    );
    assert_eq!(hosts.lines().count(), 3, "{hosts}");
    // 30 Hz for the whole run.
    assert!(
        published as f64 >= 0.95 * 30.0 * SECONDS,
        "{published} frames in {SECONDS} s"
    );
    // The frames crossed the bridge to the estimator's host...
    let received = est["frames_received"].as_u64().unwrap();
    if frames_may_drop == 0.0 {
        assert_eq!(received, published, "{est}");
    } else {
        assert!(
            received as f64 >= (1.0 - frames_may_drop) * published as f64,
            "{received} of {published} frames received: {est}"
        );
    }
    // Nothing refused but, at worst, a ring restart where a step went uncommanded.
    let refused: Vec<&String> = est["rejected"]
        .as_object()
        .unwrap()
        .keys()
        .filter(|k| *k != "step gap")
        .collect();
    assert!(refused.is_empty(), "{est}");
    // ...and the controller's host commanded most steps in time (the three "hosts" share two
    // cores, so this follows the machine's load: see the top of this file).
    let missing = sim["commands_missing"].as_u64().unwrap();
    assert!(
        missing as f64 <= steps_may_miss * published as f64,
        "{missing} of {published} steps without a command in time: {sim}"
    );
    assert!(ctl["actions_published"].as_u64().unwrap() >= applied);
}

#[test]
fn the_loop_closes_across_three_hosts_on_a_bridge() {
    let _turn = my_turn();
    if rerun_in_netns("the_loop_closes_across_three_hosts_on_a_bridge") {
        return;
    }
    assert_loop_closed(&three_hosts(&[("MTU", "9000")]), 0.0, 0.25);
}

/// The same loop over Zenoh, on a LAN that carries no multicast: a Zenoh router on host 1
/// (PyPI's eclipse-zenoh), the nodes its clients, and a peer we did not write (Python
/// eclipse-zenoh) on host 3 decoding the estimated state's and the images' CDR with rosbags and
/// calling the sim's get_parameters service.
#[cfg(feature = "zenoh")]
#[test]
fn the_loop_closes_through_a_zenoh_router_without_multicast() {
    let _turn = my_turn();
    if rerun_in_netns("the_loop_closes_through_a_zenoh_router_without_multicast") {
        return;
    }
    let python = common::venv_python();
    let run = three_hosts(&[
        ("MIDDLEWARE", "zenoh"),
        ("ZENOH_PYTHON", python.to_str().unwrap()),
    ]);
    // Zenoh's publishers drop a sample when their queue stays full (rmw_zenoh's congestion
    // control for KEEP_LAST; TCP itself loses nothing): inside the full suite on 2 cores, two
    // runs lost 12 of 594 and 18 of 591 frames, with 61 steps late in each (p99 34-35 ms), where
    // runs on their own lost none. DDS's reliable writer repairs instead (the test above).
    assert_loop_closed(&run, 0.05, 0.15);
    for (name, report) in [("sim", &run.sim), ("estimator", &run.est)] {
        let log = std::fs::read_to_string(run.out.join(format!("{name}.log"))).unwrap();
        assert!(
            log.contains("node up (Zenoh)"),
            "{name}: {}\n{report}",
            common::tail(&log, 20)
        );
    }
    let text = std::fs::read_to_string(run.out.join("listener.json")).unwrap_or_else(|e| {
        let log = std::fs::read_to_string(run.out.join("listener.log")).unwrap_or_default();
        panic!("the Python subscriber wrote no report ({e}): {log}")
    });
    let heard: serde_json::Value = serde_json::from_str(&text).unwrap();
    eprintln!(
        "Python eclipse-zenoh subscriber: {} samples, {} decoded, keys {}, last {}",
        heard["samples"], heard["decoded"], heard["keys"], heard["last"]
    );
    let decoded = heard["decoded"].as_u64().unwrap();
    // Half the run at 30 Hz, every sample a CartPoleState rosbags decodes.
    assert!(decoded as f64 >= 0.9 * 30.0 * SECONDS / 2.0, "{heard}");
    assert_eq!(heard["undecodable"], 0, "{heard}");
    assert_eq!(heard["finite"], true, "{heard}");
    assert_eq!(heard["last"]["frame_id"], "cartpole", "{heard}");
    // The camera's frames are standard CDR too: sensor_msgs/Image as rosbags reads it.
    let images = &heard["images"];
    assert!(images["decoded"].as_u64().unwrap() > 0, "{images}");
    assert_eq!(images["undecodable"], 0, "{images}");
    assert_eq!(images["last"]["data_len"], 600 * 400 * 3, "{images}");
    // The sim's parameter service answers a Zenoh query made as rmw_zenoh makes one.
    let rate = &heard["parameters"]["values"][0];
    assert_eq!(rate["type"], 3, "a double: {}", heard["parameters"]);
    assert_eq!(rate["double"], 30.0, "{}", heard["parameters"]);
    // rmw_zenoh's key: <domain>/<topic>/<DDS type name>/<type hash>.
    let key = heard["keys"][0].as_str().unwrap();
    assert!(
        key.starts_with(
            "0/cartpole/estimated_state/cartpole_msgs::msg::dds_::CartPoleState_/RIHS01_"
        ),
        "{key}"
    );
}
