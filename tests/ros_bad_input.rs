//! Bad input over DDS: a corpus of broken images, actions and states published at running
//! nodes. Each is rejected with a counted, rate-limited log line; nothing is published from it;
//! the nodes keep serving good input around it. Runs inside a loopback-only namespace.

mod common;

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use cartpole::ros::context::{RosNode, until_matched};
use cartpole::ros::msgs::{CartPoleAction, CartPoleState, Header, Image, Time, type_names};
use cartpole::ros::{estimator_node, qos};
use cartpole::sim::{Action, CartPoleEnv, Renderer};
use common::{NodeProcess, rerun_in_netns};
use futures::StreamExt;

const W: usize = 128;
const H: usize = 128;

fn image(stamp: Time, data: Vec<u8>) -> Image {
    Image {
        header: Header::new(stamp),
        height: H as u32,
        width: W as u32,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: (W * 3) as u32,
        data,
    }
}

fn applied(stamp: Time, step: u64, action: u8) -> CartPoleAction {
    CartPoleAction {
        header: Header::new(stamp),
        step,
        episode: 0,
        action,
    }
}

fn count(report: &serde_json::Value, reason: &str) -> u64 {
    report["rejected"][reason].as_u64().unwrap_or(0)
}

#[test]
fn bad_input_is_rejected_counted_and_never_published_from() {
    if rerun_in_netns("bad_input_is_rejected_counted_and_never_published_from") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let est = NodeProcess::start(
        dir.path(),
        "estimator",
        &["node", "estimator", "--image-reliability", "reliable"],
    );
    // The corpus publishes states beside the estimator: with no silence required before a
    // switch, the controller takes every publisher, so its checks of the states themselves are
    // what this test sees (following one publisher is tests/ros_hostile.rs's and the flood's).
    let ctl = NodeProcess::start(
        dir.path(),
        "controller",
        &["node", "controller", "--publisher-silence-ms", "0"],
    );
    let sim_topics = [
        "--image-topic",
        "/sim/image_raw",
        "--true-state-topic",
        "/sim/true_state",
        "--applied-action-topic",
        "/sim/applied_action",
        "--action-topic",
        "/sim/action",
    ];
    // Slow, so its episode (held actions: ~10 steps) outlasts the few ms the commands take.
    let mut sim_args = vec![
        "node",
        "camera-sim",
        "--width",
        "64",
        "--height",
        "64",
        "--rate",
        "2",
        "--wait-for-peers",
        "0",
    ];
    sim_args.extend_from_slice(&sim_topics);
    let sim = NodeProcess::start(dir.path(), "camera_sim", &sim_args);

    let rt = tokio::runtime::Runtime::new().unwrap();
    let (estimates, commands) = rt.block_on(async {
        let mut ros = RosNode::open("corpus").unwrap();
        let img_pub = ros.publisher::<Image>("/cartpole/image_raw", type_names::IMAGE, qos::image_publisher()).unwrap();
        let act_pub = ros.publisher::<CartPoleAction>("/cartpole/applied_action", type_names::ACTION, qos::state_and_action()).unwrap();
        let state_pub = ros.publisher::<CartPoleState>("/cartpole/estimated_state", type_names::STATE, qos::state_and_action()).unwrap();
        let sim_cmd_pub = ros.publisher::<CartPoleAction>("/sim/action", type_names::ACTION, qos::state_and_action()).unwrap();
        let est_sub = ros.subscription::<CartPoleState>("/cartpole/estimated_state", type_names::STATE, qos::state_and_action()).unwrap();
        let cmd_sub = ros.subscription::<CartPoleAction>("/cartpole/action", type_names::ACTION, qos::state_and_action()).unwrap();
        let sim_truth = ros.subscription::<CartPoleState>("/sim/true_state", type_names::STATE, qos::state_and_action()).unwrap();
        let n = &ros.node;
        tokio::time::timeout(Duration::from_secs(30), until_matched(|| {
            [
                img_pub.get_subscription_count(n),
                act_pub.get_subscription_count(n),
                state_pub.get_subscription_count(n),
                sim_cmd_pub.get_subscription_count(n),
                est_sub.get_publisher_count(n),
                cmd_sub.get_publisher_count(n),
            ]
            .iter()
            .all(|&c| c > 0)
        }))
        .await
        .expect("the nodes did not match the corpus publisher");
        // Readers of both directions are matched; give the reverse matches a moment.
        tokio::time::sleep(Duration::from_millis(500)).await;

        let mut env = CartPoleEnv::new(3);
        env.reset();
        let mut renderer = Renderer::new(W, H).unwrap();
        let mut frame = vec![0u8; W * H * 3];
        let mut step = 0u64;
        let mut stamps = Vec::new();
        // Good frames k with the action applied after each.
        macro_rules! good_steps {
            ($n:expr) => {
                for _ in 0..$n {
                    let stamp = Time::now();
                    renderer.render_into(&env.state(), &mut frame);
                    img_pub.async_publish(image(stamp, frame.clone())).await.unwrap();
                    let a = (step % 2) as u8;
                    act_pub.async_publish(applied(stamp, step, a)).await.unwrap();
                    env.step(Action::from_index(a).unwrap());
                    stamps.push(stamp);
                    step += 1;
                    tokio::time::sleep(Duration::from_millis(30)).await;
                }
            };
        }
        good_steps!(6);

        // The corpus: every kind of broken image, each with a fresh stamp and no action.
        let good = frame.clone();
        let mut bad = vec![
            image(Time::now(), good[..good.len() - 1].to_vec()),
            image(Time::now(), [good.clone(), vec![0; 7]].concat()),
            Image { step: (W * 3 - 1) as u32, ..image(Time::now(), good.clone()) },
            Image { encoding: "yuv422".into(), ..image(Time::now(), good.clone()) },
            Image { encoding: String::new(), ..image(Time::now(), good.clone()) },
            Image { width: 0, ..image(Time::now(), good.clone()) },
            Image { width: 100_000, height: 100_000, step: 300_000, ..image(Time::now(), good.clone()) },
            // Under the per-side limit, over the pixel limit (4096 x 4096): refused on its header.
            Image { width: 5000, height: 4000, step: 15_000, ..image(Time::now(), good.clone()) },
            Image { is_bigendian: 2, ..image(Time::now(), good.clone()) },
        ];
        for _ in 0..50 {
            bad.push(Image { encoding: "yuv422".into(), ..image(Time::now(), vec![0; 16]) });
        }
        // A duplicate of the last good frame's stamp and one older than it.
        bad.push(image(*stamps.last().unwrap(), good.clone()));
        bad.push(image(stamps[0], good.clone()));
        for b in bad {
            img_pub.async_publish(b).await.unwrap();
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        act_pub.async_publish(applied(Time::now(), step, 7)).await.unwrap();
        // States the controller must not answer: NaN, inf, stale, a repeat of an answered step.
        let corpus_state = |step: u64, episode: u32, s: [f64; 4], stamp: Time| {
            let mut m = CartPoleState::new(Header::new(stamp), step, episode, s);
            m.header.frame_id = "corpus".into();
            m
        };
        let old = Time { sec: Time::now().sec - 5, nanosec: 0 };
        for m in [
            corpus_state(900, 99, [f64::NAN, 0.0, 0.0, 0.0], Time::now()),
            corpus_state(901, 99, [0.0, 0.0, f64::INFINITY, 0.0], Time::now()),
            corpus_state(902, 99, [0.0, 0.0, 0.01, 0.0], old),
            corpus_state(5, 0, [0.0, 0.0, 0.01, 0.0], stamps[4]),
        ] {
            state_pub.async_publish(m).await.unwrap();
        }
        // Commands the sim must refuse: out of range, another episode, far ahead (for the episode
        // it is playing now).
        let (now_ep, now_step) = {
            let mut truths = Box::pin(sim_truth.async_stream());
            let (mut t, _) = truths.next().await.unwrap().unwrap();
            // The newest one.
            while let Ok(Some(Ok((newer, _)))) =
                tokio::time::timeout(Duration::from_millis(50), truths.next()).await
            {
                t = newer;
            }
            (t.episode, t.step)
        };
        for (episode, s, a) in [(now_ep, now_step + 1, 9u8), (now_ep + 50, 10, 1), (now_ep, now_step + 100_000, 1)] {
            let c = CartPoleAction { header: Header::new(Time::now()), step: s, episode, action: a };
            sim_cmd_pub.async_publish(c).await.unwrap();
        }
        tokio::time::sleep(Duration::from_millis(300)).await;

        // Good input again: the same episode goes on.
        good_steps!(6);

        let mut estimates = Vec::new();
        let mut commands = Vec::new();
        let mut est_stream = Box::pin(est_sub.async_stream());
        let mut cmd_stream = Box::pin(cmd_sub.async_stream());
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            tokio::select! {
                Some(Ok((s, _))) = est_stream.next() => if s.header.frame_id != "corpus" { estimates.push(s) },
                Some(Ok((c, _))) = cmd_stream.next() => commands.push(c),
                _ = tokio::time::sleep(Duration::from_millis(100)) => {}
            }
        }
        (estimates, commands)
    });

    // Only the good windows were estimated: from the first 6 frames steps 3..=5 (the shipped
    // estimator's target is each frame's own state) or 4..=6 (the paper's, one step on), and
    // the 6 steps after those once the good frames resume.
    use burn::config::Config;
    let config = cartpole::estimator::model::EstimatorConfig::load(
        cartpole::model_io::Shipped::Estimator
            .dir()
            .join(cartpole::estimator::model_dir::CONFIG_FILE),
    )
    .unwrap();
    let first = match config.target() {
        cartpole::estimator::model::EstimateTarget::Current => 3,
        cartpole::estimator::model::EstimateTarget::Next => 4,
    };
    let steps: BTreeSet<u64> = estimates.iter().map(|s| s.step).collect();
    assert_eq!(steps, (first..=first + 8).collect(), "estimated steps");
    assert!(
        estimates
            .iter()
            .all(|s| s.to_array().iter().all(|v| v.is_finite()))
    );
    // Every estimate got its command; no corpus state did.
    let answered: BTreeSet<(u32, u64)> = commands.iter().map(|c| (c.episode, c.step)).collect();
    assert_eq!(
        answered,
        (first..=first + 8).map(|s| (0, s)).collect(),
        "commanded steps"
    );

    let est_log = est.log();
    let ctl_log = ctl.log();
    let sim_log = sim.log();
    let est_report = est.stop();
    let ctl_report = ctl.stop();
    let sim_report = sim.stop();
    eprintln!(
        "estimator: {est_report:#}\ncontroller: {ctl_report:#}\nsim: {}",
        sim_report["rejected"]
    );
    for (reason, n) in [
        ("data length mismatch", 2),
        ("row step too small", 1),
        ("unsupported encoding", 52),
        ("zero image size", 1),
        ("image too large", 1),
        ("image over the pixel limit", 1),
        ("bad is_bigendian flag", 1),
        ("action out of range", 1),
    ] {
        assert_eq!(count(&est_report, reason), n, "estimator: {reason}");
        assert!(est_log.contains(reason), "estimator log names {reason}");
    }
    assert_eq!(est_report["pairing"]["frames_repeated"], 1);
    assert_eq!(est_report["pairing"]["frames_stale"], 1);
    // 52 rejections of one kind, one log line (the next allowed only after 5 s).
    assert_eq!(
        est_log.matches("reason=\"unsupported encoding\"").count(),
        1,
        "rate limit"
    );
    assert_eq!(count(&ctl_report, "non-finite state"), 2);
    assert_eq!(count(&ctl_report, "stale state"), 1);
    assert_eq!(count(&ctl_report, "duplicate or out-of-order step"), 1);
    assert!(ctl_log.contains("non-finite state") && ctl_log.contains("stale state"));
    assert_eq!(count(&sim_report, "action out of range"), 1);
    assert_eq!(count(&sim_report, "command for another episode"), 1);
    assert_eq!(count(&sim_report, "command for a step far ahead"), 1);
    assert!(sim_log.contains("command for another episode"));
}

/// A second participant floods the estimator's image topic with valid frames at 10x the
/// camera's rate, and the sim's command topic with "push right": the estimator follows its
/// camera and refuses the flood before decoding it, the sim follows its controller, the loop
/// stays closed, and the estimator's memory stays flat.
#[test]
fn a_flood_from_a_second_camera_changes_nothing() {
    if rerun_in_netns("a_flood_from_a_second_camera_changes_nothing") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let est = NodeProcess::start(
        dir.path(),
        "estimator",
        &["node", "estimator", "--image-reliability", "reliable"],
    );
    let ctl = NodeProcess::start(dir.path(), "controller", &["node", "controller"]);
    let sim = NodeProcess::start(
        dir.path(),
        "camera_sim",
        &["node", "camera-sim", "--width", "128", "--height", "128"],
    );
    let est_pid = est.pid();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (rss_before, rss_mid, rss_after, flooded) = rt.block_on(async {
        let mut ros = RosNode::open("flood").unwrap();
        let img_pub = ros
            .publisher::<Image>(
                "/cartpole/image_raw",
                type_names::IMAGE,
                qos::image_publisher(),
            )
            .unwrap();
        let cmd_pub = ros
            .publisher::<CartPoleAction>(
                "/cartpole/action",
                type_names::ACTION,
                qos::state_and_action(),
            )
            .unwrap();
        tokio::time::timeout(
            Duration::from_secs(30),
            until_matched(|| {
                img_pub.get_subscription_count(&ros.node) > 0
                    && cmd_pub.get_subscription_count(&ros.node) > 0
            }),
        )
        .await
        .expect("the estimator did not match the flood publisher");
        // Let the loop run and the estimator settle first.
        tokio::time::sleep(Duration::from_secs(4)).await;
        let (_, rss_before) = common::threads_and_rss(est_pid);
        let mut renderer = Renderer::new(128, 128).unwrap();
        let mut env = CartPoleEnv::new(11);
        env.reset();
        let mut frame = vec![0u8; 128 * 128 * 3];
        let mut flooded = 0u64;
        let end = Instant::now() + Duration::from_secs(14);
        let mut tick = tokio::time::interval(Duration::from_micros(3_333)); // 300 Hz
        let mut samples = Vec::new();
        let mut next_sample = Instant::now();
        while Instant::now() < end {
            tick.tick().await;
            if Instant::now() >= next_sample {
                samples.push(common::threads_and_rss(est_pid).1);
                next_sample += Duration::from_secs(1);
            }
            renderer.render_into(&env.state(), &mut frame);
            let img = Image {
                width: 128,
                height: 128,
                step: 128 * 3,
                ..image(Time::now(), frame.clone())
            };
            if img_pub.async_publish(img).await.is_ok() {
                flooded += 1;
            }
            let push_right = CartPoleAction {
                header: Header::new(Time::now()),
                step: flooded % 500,
                episode: 0,
                action: 1,
            };
            let _ = cmd_pub.async_publish(push_right).await;
        }
        let (_, rss_after) = common::threads_and_rss(est_pid);
        eprintln!("estimator RSS each second of the flood (MB): {samples:.1?}");
        // Memory rises to a new plateau within ~7 s of 300 frames/s (allocator arenas and DDS
        // buffers for the load; measured flat for 40 s after), then must stay on it.
        (rss_before, samples[7], rss_after, flooded)
    });
    std::thread::sleep(Duration::from_secs(1));
    let est_report = est.stop();
    let ctl_report = ctl.stop();
    let sim_report = sim.stop();
    let refused = count(&est_report, "a second publisher");
    let unread = count(&est_report, estimator_node::OVERRUN);
    eprintln!(
        "flooded {flooded} frames and commands; estimator refused {refused}, dropped unread {unread}, sim {}, RSS {rss_before:.1} -> {rss_mid:.1} (7 s in) -> {rss_after:.1} MB; \
         sim: {} frames, {} commands missing; controller published {}",
        count(&sim_report, "a second publisher"),
        sim_report["frames_published"],
        sim_report["commands_missing"],
        ctl_report["actions_published"]
    );
    assert!(flooded > 2000, "the flood was too thin: {flooded}");
    // Refused by GID before decoding. All of them were, with and without the estimator's inbox
    // (2026-12-24: 4,202 of 4,202 and 4,201 of 4,201); the bound leaves room for what DDS drops
    // on the way on a busy machine, where a drop by the inbox is counted (`unread`).
    assert!(
        refused > flooded / 2,
        "{refused} of {flooded} refused: {est_report}"
    );
    // Bounded: flat from 7 s into the flood to its end.
    assert!(
        rss_after - rss_mid < 2.0,
        "RSS {rss_before:.1} -> {rss_mid:.1} (7 s in) -> {rss_after:.1} MB"
    );
    // The loop stayed closed through the flood: nearly every step of the sim got its command
    // (within half a frame period). The flood takes CPU on a 2-core machine: measured
    // 2026-12-24, 8-24 of ~580 steps without a command in time (the binaries before and after
    // the lockstep resend alike; 14 in the full suite), against 0 of 540 without the flood.
    let frames = sim_report["frames_published"].as_u64().unwrap();
    let missing = sim_report["commands_missing"].as_u64().unwrap();
    assert!(frames > 400, "{sim_report}");
    assert!(
        missing * 12 < frames,
        "{missing} of {frames} steps without a command"
    );
    assert_eq!(est_report["perception"]["step_gaps"], 0, "{est_report}");
}
