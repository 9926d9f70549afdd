//! Interop with real ROS 2: rclpy (ROS 2 Kilted from PyPI's ros-* wheels, Fast DDS) sees our
//! three nodes and their topic types in the graph, decodes our images and estimated states with
//! correct values, reads our warnings on /rosout and our health on /diagnostics (OK, then
//! ERROR when the camera stops), and commands our sim. The venv comes from
//! `scripts/setup_ros_venv.sh` (`.venv-ros`, or `CARTPOLE_ROS_VENV`). A plain `cargo test` lists this test as ignored (it
//! needs that venv); `scripts/test`, the README's test command, builds the venv and runs it, and
//! it fails, never passes, when the venv is missing.

mod common;

use common::{cartpole_bin, in_netns, repo, ros_venv, run_ok};

#[test]
#[ignore = "needs the ROS 2 venv from scripts/setup_ros_venv.sh; scripts/test builds it and runs this"]
fn rclpy_sees_decodes_and_commands_our_nodes() {
    let venv = ros_venv().expect(
        "no ROS 2 venv at .venv-ros or $CARTPOLE_ROS_VENV: run scripts/setup_ros_venv.sh \
         (scripts/test does)",
    );
    let script = repo().join("tests/interop/run_interop.sh");
    let out = run_ok(in_netns(
        script.to_str().unwrap(),
        &[cartpole_bin().to_str().unwrap(), venv.to_str().unwrap()],
    ));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let results: Vec<serde_json::Value> = stdout
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    eprintln!("{stdout}");
    for check in [
        "graph",
        "values",
        "rosout",
        "diagnostics",
        "tool",
        "command",
    ] {
        let r = results
            .iter()
            .find(|r| r["check"] == check)
            .unwrap_or_else(|| panic!("no result for the {check} check:\n{stdout}"));
        assert_eq!(r["ok"], true, "{r}");
    }
}
