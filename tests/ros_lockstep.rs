//! `cartpole launch --lockstep` over real DDS (three participants, loopback-only namespace)
//! plays exactly the trajectories of the in-process evaluation loop, bit for bit: same starts,
//! same warm-up actions, same frames, same estimates, same commands. Both loops are checked: the
//! default one (EKF-filtered estimate, the agent trained on it) and the paper's (`--paper`: the
//! raw estimate, its agent). The shipped estimator runs as it was trained, and once more told
//! that it estimates the other target, so both ways perception times a window are checked.

mod common;

use cartpole::control::policy::GreedyPolicy;
use cartpole::eval::rollout::run_episode;
use cartpole::filter::FilterKind;
use cartpole::model_io::Shipped;
use cartpole::perception::closed_loop::Observer;
use cartpole::perception::{load, shipped_agent_for};
use cartpole::ros::context::{RosNode, topics};
use cartpole::ros::msgs::{CartPoleAction, CartPoleState, Image, Time, type_names};
use cartpole::ros::qos::{self, ReliabilityKind};
use cartpole::sim::camera::RenderPath;
use cartpole::sim::episode::WARMUP_STEPS;
use cartpole::sim::episode::episode_seed;
use common::{NodeProcess, cartpole_bin, in_netns, rerun_in_netns, run_ok};
use futures::StreamExt;
use std::collections::HashMap;
use std::time::Duration;

use std::path::Path;

fn estimator_dir() -> std::path::PathBuf {
    Shipped::Estimator.dir()
}

fn launch_lockstep(
    width: usize,
    height: usize,
    episodes: usize,
    seed: u64,
    estimator: &Path,
    filter: FilterKind,
) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("launch.json");
    let bin = cartpole_bin();
    let (w, h, n, s) = (
        width.to_string(),
        height.to_string(),
        episodes.to_string(),
        seed.to_string(),
    );
    let args = [
        "launch",
        "--lockstep",
        "--quiet",
        "--trajectories",
        "--episodes",
        &n,
        "--seed",
        &s,
        "--width",
        &w,
        "--height",
        &h,
        "--json",
        json.to_str().unwrap(),
        "--estimator",
        estimator.to_str().unwrap(),
        // Discovery once stalled ~30 s here (three launches at once), before the nodes polled
        // their match counts (`context::until_matched`); this test is about the trajectories,
        // not discovery time, so it keeps a wide margin.
        "--discovery-timeout",
        "120",
    ];
    let mut args = args.to_vec();
    if filter == FilterKind::None {
        args.push("--paper");
    }
    run_ok(in_netns(bin.to_str().unwrap(), &args));
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
}

fn assert_same_as_evaluate(
    report: &serde_json::Value,
    path: RenderPath,
    seed: u64,
    estimator: &Path,
    filter: FilterKind,
) {
    let policy = GreedyPolicy::load(&shipped_agent_for(filter).dir()).unwrap();
    let episodes = report["camera_sim"]["episodes"].as_array().unwrap();
    assert!(!episodes.is_empty());
    assert_eq!(report["camera_sim"]["commands_missing"], 0, "{report:#}");
    for (i, ep) in episodes.iter().enumerate() {
        let perception = load(estimator, filter, None).unwrap();
        let (want, _) = run_episode(
            &policy,
            Observer::perceiving(perception, path),
            episode_seed(seed, i),
        );
        let got_states: Vec<[f64; 4]> = serde_json::from_value(ep["states"].clone()).unwrap();
        let got_actions: Vec<u8> = serde_json::from_value(ep["actions"].clone()).unwrap();
        assert_eq!(got_actions, want.actions, "episode {i}: actions differ");
        assert_eq!(
            got_states.len(),
            want.states.len(),
            "episode {i}: lengths differ"
        );
        for (k, (g, w)) in got_states.iter().zip(&want.states).enumerate() {
            let bits = |s: &[f64; 4]| s.map(f64::to_bits);
            assert_eq!(bits(g), bits(w), "episode {i} step {k}: {g:?} vs {w:?}");
        }
    }
}

#[test]
fn lockstep_64x64_reproduces_the_evaluation_loop() {
    for filter in [FilterKind::Ekf, FilterKind::None] {
        let report = launch_lockstep(64, 64, 2, 0, &estimator_dir(), filter);
        assert_same_as_evaluate(&report, RenderPath::Direct64, 0, &estimator_dir(), filter);
        assert_eq!(report["frames_lost"], 0);
    }
}

/// Two episodes: the second's warm-up is 4 frames of 720 kB written without waiting, which the
/// image writer must not trim before it has sent them (`qos::IMAGE_WRITER_DEPTH`: with a depth
/// of 2, a warm-up frame was lost at some episode starts and its step had no command).
#[test]
fn lockstep_600x400_reproduces_the_camera_path() {
    let report = launch_lockstep(600, 400, 2, 7, &estimator_dir(), FilterKind::Ekf);
    assert_eq!(report["image_reliability"], "best-effort");
    assert_eq!(
        report["camera_sim"]["episodes"].as_array().unwrap().len(),
        2
    );
    assert_same_as_evaluate(
        &report,
        RenderPath::Resize600x400,
        7,
        &estimator_dir(),
        FilterKind::Ekf,
    );
}

/// The shipped estimator's weights, told they estimate the other target.
fn other_target_copy(dir: &Path) -> std::path::PathBuf {
    let out = dir.join("estimator");
    std::fs::create_dir(&out).unwrap();
    for f in ["model.bpk", "filter.json"] {
        std::fs::copy(estimator_dir().join(f), out.join(f)).unwrap();
    }
    let config = std::fs::read_to_string(estimator_dir().join("model_config.json")).unwrap();
    let mut config: serde_json::Value = serde_json::from_str(&config).unwrap();
    let other = match config["target"].as_str() {
        Some("current") => "next",
        _ => "current",
    };
    config["target"] = other.into();
    std::fs::write(out.join("model_config.json"), config.to_string()).unwrap();
    out
}

#[test]
fn lockstep_reproduces_the_evaluation_loop_for_the_other_target() {
    let dir = tempfile::tempdir().unwrap();
    let estimator = other_target_copy(dir.path());
    for filter in [FilterKind::Ekf, FilterKind::None] {
        let report = launch_lockstep(64, 64, 2, 3, &estimator, filter);
        assert_same_as_evaluate(&report, RenderPath::Direct64, 3, &estimator, filter);
        let states = report["estimator"]["states_published"].as_u64().unwrap();
        assert!(states > 0, "{report:#}");
    }
}

/// A lockstep sim sends a step's frame again, byte for byte, while the step's command has not
/// come, so a frame lost on the way (a cache evicting it, a best-effort datagram) costs a resend
/// period instead of the lockstep timeout and a different episode. The commander here is this
/// test: it answers every step from the true state, except one, which it answers only once it
/// has seen that step's frame a second time.
#[test]
fn a_lockstep_frame_whose_command_is_late_is_sent_again() {
    if rerun_in_netns("a_lockstep_frame_whose_command_is_late_is_sent_again") {
        return;
    }
    const LATE_STEP: u64 = 10;
    const LAST_STEP: u64 = 30;
    let dir = tempfile::tempdir().unwrap();
    let sim = NodeProcess::start(
        dir.path(),
        "camera_sim",
        &[
            "node",
            "camera-sim",
            "--lockstep",
            "--width",
            "64",
            "--height",
            "64",
            "--lockstep-timeout-ms",
            "20000",
            "--lockstep-resend-ms",
            "100",
            // A camera with noise: the copy is developed with the noise of the first.
            "--camera",
            "docs/cameras/rig_like.toml",
        ],
    );
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (late_copies, repeated_elsewhere) = rt.block_on(async {
        let mut ros = RosNode::open("late_commander").unwrap();
        let images = ros
            .subscription::<Image>(
                topics::IMAGE,
                type_names::IMAGE,
                qos::image_subscription(ReliabilityKind::Reliable),
            )
            .unwrap();
        let truth = ros
            .subscription::<CartPoleState>(
                topics::TRUE_STATE,
                type_names::STATE,
                qos::small_input(),
            )
            .unwrap();
        let commands = ros
            .publisher::<CartPoleAction>(
                topics::ACTION,
                type_names::ACTION,
                qos::state_and_action(),
            )
            .unwrap();
        let (mut images, mut truth) = (images.async_stream(), truth.async_stream());
        let mut frames: HashMap<Time, Vec<Vec<u8>>> = HashMap::new();
        let mut late_stamp = None;
        let mut late: Option<CartPoleAction> = None;
        let answer = |s: &CartPoleState| CartPoleAction {
            header: s.header.clone(),
            step: s.step,
            episode: s.episode,
            // Push towards the side the pole falls to: it stays up for these few steps.
            action: u8::from(s.theta + 0.5 * s.theta_dot > 0.0),
        };
        let run = async {
            loop {
                tokio::select! {
                    Some(Ok((img, _))) = images.next() => {
                        frames.entry(img.header.stamp).or_default().push(img.data);
                    }
                    Some(Ok((s, _))) = truth.next() => {
                        assert_eq!(s.episode, 0, "the episode ended early");
                        if s.step == LATE_STEP {
                            late_stamp = Some(s.header.stamp);
                            late = Some(answer(&s));
                        } else if s.step >= WARMUP_STEPS as u64 {
                            commands.async_publish(answer(&s)).await.unwrap();
                            if s.step == LAST_STEP {
                                break;
                            }
                        }
                    }
                }
                if let Some(stamp) = late_stamp
                    && late.is_some()
                    && frames.get(&stamp).is_some_and(|c| c.len() >= 2)
                {
                    commands.async_publish(late.take().unwrap()).await.unwrap();
                }
            }
        };
        tokio::time::timeout(Duration::from_secs(60), run)
            .await
            .expect("the sim did not get to the last step");
        let late_stamp = late_stamp.expect("the late step was played");
        let late_copies = frames.remove(&late_stamp).unwrap();
        let repeated_elsewhere = frames.values().filter(|c| c.len() > 1).count();
        (late_copies, repeated_elsewhere)
    });
    let report = sim.stop();
    eprintln!(
        "late frame: {} copies; other frames sent more than once: {repeated_elsewhere}; sim: \
         {} published, {} resent, {} commands missing",
        late_copies.len(),
        report["frames_published"],
        report["frames_resent"],
        report["commands_missing"]
    );
    assert!(late_copies.len() >= 2);
    assert!(
        late_copies.iter().all(|c| *c == late_copies[0]),
        "a resent frame differs from the first"
    );
    // Sent again only while its command was missing, and no step fell back to a held action.
    assert!(report["frames_resent"].as_u64().unwrap() >= late_copies.len() as u64 - 1);
    assert_eq!(report["commands_missing"], 0, "{report}");
    assert!(report["frames_published"].as_u64().unwrap() > LAST_STEP);
}
