//! Faults: each node killed and restarted during a run (inside a loopback-only namespace).
//! The sim holds its action while no commands arrive and counts it; estimates resume within a
//! window of the estimator's return; commands resume when the controller returns; the
//! estimator survives sim restarts without leaking threads or memory.

mod common;

use std::time::{Duration, Instant};

use cartpole::ros::context::RosNode;
use cartpole::ros::middleware::Subscription;
use cartpole::ros::msgs::{CartPoleAction, CartPoleState, type_names};
use cartpole::ros::qos;
use common::{NodeProcess, rerun_in_netns, threads_and_rss};
use futures::StreamExt;

/// Messages of each kind seen by the observer in a time window.
#[derive(Debug, Default)]
struct Seen {
    estimates: usize,
    applied: usize,
    commands: usize,
}

/// The estimates, applied actions and commands on the loop's topics, as a bystander hears them.
struct Observer {
    est: Subscription<CartPoleState>,
    applied: Subscription<CartPoleAction>,
    cmd: Subscription<CartPoleAction>,
    // Kept for the subscriptions' sake.
    _ros: RosNode,
}

impl Observer {
    fn open(name: &str) -> Self {
        let mut ros = RosNode::open(name).unwrap();
        let q = qos::state_and_action();
        let est = ros
            .subscription("/cartpole/estimated_state", type_names::STATE, q.clone())
            .unwrap();
        let applied = ros
            .subscription("/cartpole/applied_action", type_names::ACTION, q.clone())
            .unwrap();
        let cmd = ros
            .subscription("/cartpole/action", type_names::ACTION, q)
            .unwrap();
        Self {
            est,
            applied,
            cmd,
            _ros: ros,
        }
    }

    /// What arrived in the next `secs` seconds.
    async fn watch(&self, secs: f64) -> Seen {
        let mut seen = Seen::default();
        let (mut e, mut a, mut c) = (
            Box::pin(self.est.async_stream()),
            Box::pin(self.applied.async_stream()),
            Box::pin(self.cmd.async_stream()),
        );
        let end = tokio::time::Instant::now() + Duration::from_secs_f64(secs);
        loop {
            tokio::select! {
                Some(_) = e.next() => seen.estimates += 1,
                Some(_) = a.next() => seen.applied += 1,
                Some(_) = c.next() => seen.commands += 1,
                _ = tokio::time::sleep_until(end) => return seen,
            }
        }
    }

    /// Watches second by second until `enough` holds; fails naming `what` after 30 s.
    async fn until(&self, what: &str, enough: impl Fn(&Seen) -> bool) {
        let t0 = Instant::now();
        loop {
            let s = self.watch(1.0).await;
            if enough(&s) {
                return;
            }
            assert!(t0.elapsed() < Duration::from_secs(30), "{what}: {s:?}");
        }
    }
}

/// The nodes of `nodes_survive_restarts_of_each_other` follow one publisher per input and
/// switch once it has been silent for 400 ms (the default is 1 s): a killed node's successor
/// comes up 500 ms after it there, and with the default the estimator would refuse a restarted
/// camera's first half second (measured: 54 commands applied in the last sim's run instead of
/// over 60).
const SILENCE_MS: &str = "400";

/// A node of the loop (`camera-sim` at 128x128, `estimator` on reliable images, `controller`),
/// following a publisher until it has been silent for `silence_ms`.
fn start(dir: &std::path::Path, label: &str, node: &str, silence_ms: &str) -> NodeProcess {
    let mut args = vec!["node", node, "--publisher-silence-ms", silence_ms];
    match node {
        "camera-sim" => args.extend(["--width", "128", "--height", "128"]),
        "estimator" => args.extend(["--image-reliability", "reliable"]),
        _ => {}
    }
    NodeProcess::start(dir, label, &args)
}

#[test]
fn nodes_survive_restarts_of_each_other() {
    if rerun_in_netns("nodes_survive_restarts_of_each_other") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut est = start(d, "estimator0", "estimator", SILENCE_MS);
    let mut ctl = start(d, "controller0", "controller", SILENCE_MS);
    let mut sim = start(d, "sim0", "camera-sim", SILENCE_MS);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (sim, est, ctl) = rt.block_on(async move {
        let obs = Observer::open("fault_observer");

        // Steady state: everything flows.
        obs.until("the loop never started", |s| s.estimates > 20 && s.commands > 20).await;

        // The sim restarts three times; the estimator keeps serving each new sim, and its
        // threads and memory do not grow with the reconnects.
        let (threads0, rss0) = threads_and_rss(est.pid());
        for i in 1..=3 {
            sim.kill();
            tokio::time::sleep(Duration::from_millis(500)).await;
            sim = start(d, &format!("sim{i}"), "camera-sim", SILENCE_MS);
            obs.until(&format!("no estimates after sim restart {i}"), |s| s.estimates > 10 && s.commands > 10).await;
        }
        let (threads1, rss1) = threads_and_rss(est.pid());
        eprintln!("estimator across 3 sim restarts: threads {threads0} -> {threads1}, RSS {rss0:.1} -> {rss1:.1} MB");
        assert_eq!(threads1, threads0, "estimator threads grew across sim restarts");
        assert!(rss1 - rss0 < 20.0, "estimator RSS grew {:.1} MB", rss1 - rss0);

        // The estimator dies: no estimates, the sim goes on (holding its action).
        est.kill();
        let s = obs.watch(1.5).await;
        assert!(s.applied > 30, "the sim stopped with the estimator: {s:?}");
        assert!(s.estimates < 3 && s.commands < 3, "estimates without an estimator: {s:?}");
        est = start(d, "estimator1", "estimator", SILENCE_MS);
        obs.until("no estimates after the estimator's return", |s| s.estimates > 10).await;

        // The controller dies: estimates go on, commands stop, then resume with a new one.
        ctl.kill();
        let s = obs.watch(1.5).await;
        assert!(s.estimates > 30 || s.applied > 30, "{s:?}");
        assert!(s.commands < 3, "commands without a controller: {s:?}");
        ctl = start(d, "controller1", "controller", SILENCE_MS);
        obs.until("no commands after the controller's return", |s| s.commands > 10).await;
        (sim, est, ctl)
    });

    let sim_report = sim.stop();
    let est_report = est.stop();
    let ctl_report = ctl.stop();
    eprintln!(
        "sim: {} frames, {} commands applied, {} missing (held); estimator back after {} frames",
        sim_report["frames_published"],
        sim_report["commands_applied"],
        sim_report["commands_missing"],
        est_report["frames_before_first_estimate"]
    );
    // Both outages happened during the last sim's run: the held steps were counted.
    assert!(
        sim_report["commands_missing"].as_u64().unwrap() >= 60,
        "{sim_report}"
    );
    assert!(
        sim_report["commands_applied"].as_u64().unwrap() > 60,
        "{sim_report}"
    );
    // A returning estimator needs one window of 4 frames (plus at most one whose partner it
    // missed while its readers were matching).
    let back_after = est_report["frames_before_first_estimate"].as_u64().unwrap();
    assert!(
        back_after <= 5,
        "estimates resumed only after {back_after} frames"
    );
    assert!(ctl_report["actions_published"].as_u64().unwrap() > 10);
}

/// A node stopped cleanly (Ctrl-C) disposes its writers, and its readers' nodes let go of it at
/// once: with a silence window far longer than the test, the sim takes a new controller's
/// commands, and the estimator a new camera's frames, from their first.
#[test]
fn a_cleanly_stopped_publisher_is_replaced_at_once() {
    if rerun_in_netns("a_cleanly_stopped_publisher_is_replaced_at_once") {
        return;
    }
    const LONG_SILENCE_MS: &str = "600000";
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let est = start(d, "estimator", "estimator", LONG_SILENCE_MS);
    let ctl0 = start(d, "controller0", "controller", LONG_SILENCE_MS);
    let sim0 = start(d, "sim0", "camera-sim", LONG_SILENCE_MS);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (sim0_report, ctl1, sim1) = rt.block_on(async move {
        let obs = Observer::open("departure_observer");
        obs.until("the loop never started", |s| {
            s.estimates > 20 && s.commands > 20
        })
        .await;

        // The controller stops cleanly; its successor drives the sim from its first commands.
        ctl0.stop();
        let ctl1 = start(d, "controller1", "controller", LONG_SILENCE_MS);
        obs.until("no commands from the second controller", |s| {
            s.commands > 20
        })
        .await;
        obs.watch(2.0).await;
        let sim0_report = sim0.stop();

        // The camera stops cleanly; the estimator serves its successor.
        let sim1 = start(d, "sim1", "camera-sim", LONG_SILENCE_MS);
        obs.until("no estimates from the second camera", |s| s.estimates > 20)
            .await;
        (sim0_report, ctl1, sim1)
    });
    sim1.stop();
    ctl1.stop();
    let est_report = est.stop();
    let refused = |r: &serde_json::Value| r["rejected"]["a second publisher"].as_u64().unwrap_or(0);
    eprintln!(
        "sim0: {} commands applied, {} refused from a second publisher; estimator refused {}",
        sim0_report["commands_applied"],
        refused(&sim0_report),
        refused(&est_report)
    );
    // Without the departure the sim would refuse every command of the second controller (the
    // silence window is ten minutes); a command in flight as the first one left may be refused.
    assert!(refused(&sim0_report) <= 2, "{sim0_report}");
    assert!(refused(&est_report) <= 2, "{est_report}");
}
