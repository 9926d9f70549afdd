//! The Foxglove live view: `cartpole launch --foxglove` serves the pipeline's topics over the
//! Foxglove WebSocket protocol, and a client we did not write the protocol stack of (Python's
//! `websockets`, decoding CDR with mcap-ros2-support's schema-driven decoder) subscribes and
//! decodes images, camera info, true and estimated states and latencies with the right values.
//! Needs the venv of `scripts/setup_ros_venv.sh`.

mod common;

use std::process::Command;

use common::{NodeProcess, repo, rerun_in_netns, run_ok, venv_python};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
#[ignore = "needs the ROS 2 venv from scripts/setup_ros_venv.sh; scripts/test builds it and runs this"]
fn a_foxglove_client_sees_the_live_loop() {
    if rerun_in_netns("a_foxglove_client_sees_the_live_loop") {
        return;
    }
    let python = venv_python();
    let dir = tempfile::tempdir().unwrap();
    let port = free_port().to_string();
    let addr = format!("127.0.0.1:{port}");
    let launch = NodeProcess::start(
        dir.path(),
        "launch",
        &[
            "launch",
            "--episodes",
            "0",
            "--width",
            "160",
            "--height",
            "120",
            "--quiet",
            "--foxglove",
            &addr,
        ],
    );
    let out = run_ok({
        let mut c = Command::new(&python);
        c.arg(repo().join("tests/interop/foxglove_client.py"))
            .arg(&port);
        c
    });
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    eprintln!("Foxglove client: {summary}");
    let summary_table = launch.stop_text();
    assert!(summary_table.contains("cartpole launch"), "{summary_table}");
}
