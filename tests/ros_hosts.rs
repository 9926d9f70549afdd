//! The nodes across hosts: camera_sim, estimator and controller each in its own network
//! namespace, joined by a virtual bridge (veth pairs, an address each, multicast on the LAN:
//! `launch_scripts/three_hosts.sh`), standing for three machines on one Ethernet switch (MTU
//! 1500). The closed loop must run at 600x400 and 30 Hz with every frame reaching the estimator
//! and nearly every step commanded in time. All of it inside a loopback-only sandbox namespace,
//! so nothing leaves this machine.
//!
//! At MTU 1500 RustDDS sends a 720 kB frame as ~500 datagrams (on loopback, ~12): image to
//! action took p50 14.4 / p99 26-29 ms here (3.4 / 12.8 ms with the links' MTU at 65000), so
//! the default command wait of half a period (16.7 ms) missed most commands. The sim waits
//! 30 ms here, as one would on a LAN (docs/ros.md, "Across hosts").

mod common;

use common::{cartpole_bin, in_netns, repo, rerun_in_netns, run_ok};

const SECONDS: f64 = 20.0;

#[test]
fn the_loop_closes_across_three_hosts_on_a_bridge() {
    if rerun_in_netns("the_loop_closes_across_three_hosts_on_a_bridge") {
        return;
    }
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
    c.env("CARTPOLE_IN_NETNS", "1");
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
    let (sim, est, ctl) = (read("sim"), read("estimator"), read("controller"));
    let hosts = std::fs::read_to_string(out.join("hosts.txt")).unwrap();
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
    // Every frame crossed the bridge to the estimator's host...
    assert_eq!(est["frames_received"], sim["frames_published"], "{est}");
    // Nothing refused but, at worst, a ring restart where a step went uncommanded.
    let refused: Vec<&String> = est["rejected"]
        .as_object()
        .unwrap()
        .keys()
        .filter(|k| *k != "step gap")
        .collect();
    assert!(refused.is_empty(), "{est}");
    // ...and the controller's host commanded nearly every step in time (runs here: 0, 1 and
    // 12 of 600 late; with the default wait, 182 of 290).
    let missing = sim["commands_missing"].as_u64().unwrap();
    assert!(
        missing as f64 <= 0.1 * published as f64,
        "{missing} of {published} steps without a command in time: {sim}"
    );
    assert!(ctl["actions_published"].as_u64().unwrap() >= applied);
}
