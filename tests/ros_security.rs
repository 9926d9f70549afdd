//! DDS Security over real DDS, inside a loopback-only namespace: `cartpole launch --secure`
//! plays the same episodes as an unsecured launch with none of its data readable on the wire (a
//! raw-socket sniffer finds the unsecured loop's frames and headers in the clear, the secured
//! one's nowhere), while a keyless rclpy participant (`tests/interop/rogue_peer.py`, the attacker
//! of `ros_hostile`) matches none of its readers, hears none of its states and reaches no node;
//! and a participant holding the estimator's keys from `cartpole security create-keystore` is
//! refused the command topic.

mod common;

use std::process::Command;

use cartpole::ros::context::RosNode;
use cartpole::ros::msgs::{CartPoleAction, CartPoleState, type_names};
use cartpole::ros::qos;
use cartpole::ros::security::{self, Settings};
use common::{PythonPeer, cartpole_bin, lockstep_launch, read_json, rerun_in_netns, run_ok};

#[test]
#[ignore = "needs the ROS 2 venv from scripts/setup_ros_venv.sh; scripts/test builds it and runs this"]
fn a_keyless_participant_sees_and_changes_nothing_in_a_secured_launch() {
    if rerun_in_netns("a_keyless_participant_sees_and_changes_nothing_in_a_secured_launch") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();

    // `tests/interop/sniff.py` on this namespace's loopback: it counts datagrams that carry
    // the pipeline's data in the clear.
    let sniffer = PythonPeer::start(d, "sniff_plain", "sniff.py");
    let plain = d.join("plain.json");
    run_ok(lockstep_launch(&plain));
    let plain_wire = sniffer.stop();
    let plain = read_json(&plain);

    let rogue = PythonPeer::start(d, "rogue", "rogue_peer.py");
    let sniffer = PythonPeer::start(d, "sniff_secured", "sniff.py");
    let secured = d.join("secured.json");
    let mut launch = lockstep_launch(&secured);
    // A keystore of its own, made for this run.
    launch.arg("--secure");
    run_ok(launch);
    let secured_wire = sniffer.stop();
    let sent = rogue.stop();
    let secured = read_json(&secured);
    eprintln!(
        "secured: {} of {} balanced, {:.0} steps/s (unsecured {:.0}); on the wire: unsecured \
         {plain_wire}, secured {secured_wire}; rogue: {sent}",
        secured["episodes_balanced_to_500"],
        secured["episodes"],
        secured["steps_per_s"].as_f64().unwrap(),
        plain["steps_per_s"].as_f64().unwrap()
    );
    // The sniffer sees the unsecured loop's frames and headers in the clear, and nothing of
    // the secured one's, though as many bytes went by.
    assert!(
        plain_wire["white_pixels"].as_u64().unwrap() > 400,
        "{plain_wire}"
    );
    assert!(
        plain_wire["frame_ids"].as_u64().unwrap() > 1000,
        "{plain_wire}"
    );
    assert_eq!(secured_wire["white_pixels"], 0, "{secured_wire}");
    assert_eq!(secured_wire["frame_ids"], 0, "{secured_wire}");
    assert!(
        secured_wire["bytes"].as_u64().unwrap() >= plain_wire["bytes"].as_u64().unwrap() / 2,
        "the secured loop sent too little to tell: {secured_wire}"
    );

    // The same loop, step for step.
    assert_eq!(secured["secure"], true);
    for key in [
        "episodes_balanced_to_500",
        "tracking_mae_pct",
        "estimate_rmse_pct",
    ] {
        assert_eq!(secured[key], plain[key], "{key}");
    }
    assert_eq!(secured["commands_missing"], 0);
    // The rogue sent all along, and nothing of it got anywhere: none of its publishers matched
    // a reader, it heard no state, and no node had anything to refuse.
    assert!(
        sent["commands"] == 0 && sent["frames"].as_u64().unwrap() >= 2,
        "{sent}"
    );
    assert_eq!(sent["states_heard"], 0, "{sent}");
    for (topic, ticks) in sent["readers"].as_object().unwrap() {
        assert!(
            ticks.as_array().unwrap().iter().all(|n| n == 0),
            "the rogue's {topic} publisher matched a reader: {ticks}"
        );
    }
    for node in ["camera_sim", "estimator", "controller"] {
        assert_eq!(
            secured[node]["rejected"],
            serde_json::json!({}),
            "{node}: {}",
            secured[node]
        );
    }
}

#[test]
fn a_participant_with_the_estimators_keys_cannot_publish_commands() {
    if rerun_in_netns("a_participant_with_the_estimators_keys_cannot_publish_commands") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let ks = dir.path().join("keystore");
    let mut create = Command::new(cartpole_bin());
    create.args(["security", "create-keystore"]).arg(&ks);
    run_ok(create);
    security::install(Settings {
        enclave_override: Some("/cartpole/estimator".into()),
        ..Settings::enforced(&ks)
    })
    .unwrap();
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let mut ros = RosNode::open("intruder").unwrap();
        let q = qos::state_and_action();
        // Its own topic: allowed, so the keys themselves are good.
        let own = ros.publisher::<CartPoleState>(
            "/cartpole/estimated_state",
            type_names::STATE,
            q.clone(),
        );
        assert!(own.is_ok(), "{:#}", own.err().unwrap());
        // The controller's: refused by the permissions the CA signed.
        let refused =
            ros.publisher::<CartPoleAction>("/cartpole/action", type_names::ACTION, q.clone());
        let e = format!(
            "{:#}",
            refused
                .err()
                .expect("the estimator's keys published commands")
        );
        assert!(e.contains("Not allowed"), "{e}");
        let e = ros.publisher::<CartPoleState>("/cartpole/true_state", type_names::STATE, q);
        assert!(e.is_err(), "the estimator's keys published the true state");
        drop(own);
        ros.close().await;
    });
}
