//! The controller node: the greedy DQN on each estimated state, published as the command for
//! that state's step on `/cartpole/action`, with stamp, step and episode copied from the state
//! so the sim can pair it and time the loop.
//!
//! It never commands from garbage, the past or a stranger: a state from a publisher other than
//! the one it follows, stamped in the future, with NaN/inf or outside the physical envelope, a
//! duplicate or older step of the same episode, or one older than `--max-state-age-ms` gets no
//! answer (counted); the sim then holds its safe action.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Result;
use futures::StreamExt;
use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};

use super::clock::RosClock;
use super::context::{RosNode, release_paced, topics, until_matched};
use super::diagnostics::{self, DiagnosticArray, Health, InputRate, RateWindow};
use super::guard::WireGuard;
use super::msgs::{CartPoleAction, CartPoleState, Time, type_names};
use super::params::{self, ParameterServices, ParameterTable, Range};
use super::qos;
use super::stats::Rejections;
use super::timeline::{Timeline, TimelineArgs, wall_ns};
use crate::control::policy::GreedyPolicy;
use crate::model_io::resolve;

#[derive(clap::Args, Debug, Clone, Serialize, Deserialize)]
pub struct ControllerNodeConfig {
    /// DQN agent directory; default: the shipped agent on the EKF-filtered estimate (with
    /// `--paper`: the one on the raw estimate).
    #[arg(long)]
    pub agent: Option<PathBuf>,
    /// The paper's configuration: the agent trained on the raw estimate (pair it with the
    /// estimator node's `--paper`).
    #[arg(long)]
    #[serde(default)]
    pub paper: bool,
    /// Ignore states whose stamp is older than this (0: no limit). 100 ms = 3 frames at 30 Hz.
    #[arg(long, default_value_t = 100.0)]
    pub max_state_age_ms: f64,
    /// Refuse states beyond these magnitudes `|x| m, |x_dot| m/s, |theta| rad, |theta_dot|
    /// rad/s` (no CartPole gets there; a value beyond f32 would make the Q-values inf/NaN).
    #[arg(long, default_value = "10,50,3.141592653589793,100", value_parser = parse_envelope)]
    #[serde(default = "default_envelope")]
    pub state_envelope: [f64; 4],
    #[arg(long, default_value = topics::ESTIMATED_STATE)]
    pub state_topic: String,
    #[arg(long, default_value = topics::ACTION)]
    pub action_topic: String,
    /// Take "now" from `/clock` (rcl's `use_sim_time`; the camera sim in lockstep publishes
    /// it), for the stale and future-stamp checks.
    #[arg(long)]
    #[serde(default)]
    pub use_sim_time: bool,
    #[command(flatten)]
    #[serde(flatten)]
    pub input_rate: InputRate,
    #[command(flatten)]
    #[serde(flatten)]
    pub guard: WireGuard,
    #[command(flatten)]
    #[serde(flatten)]
    pub timeline: TimelineArgs,
}

fn default_envelope() -> [f64; 4] {
    [10.0, 50.0, std::f64::consts::PI, 100.0]
}

fn parse_envelope(s: &str) -> Result<[f64; 4], String> {
    let e = crate::flag_values::parse::<f64, 4>(s)?;
    if e.iter().all(|v| v.is_finite() && *v > 0.0) {
        Ok(e)
    } else {
        Err(format!("every bound must be a finite number > 0, got {s}"))
    }
}

/// The flags' defaults (a test checks they agree).
impl Default for ControllerNodeConfig {
    fn default() -> Self {
        Self {
            agent: None,
            paper: false,
            max_state_age_ms: 100.0,
            state_envelope: default_envelope(),
            state_topic: topics::ESTIMATED_STATE.into(),
            action_topic: topics::ACTION.into(),
            use_sim_time: false,
            input_rate: InputRate::default(),
            guard: WireGuard::default(),
            timeline: TimelineArgs::default(),
        }
    }
}

impl ControllerNodeConfig {
    /// The agent's directory: `--agent`, else the shipped one for this loop.
    pub fn agent_dir(&self) -> PathBuf {
        let filter = crate::perception::filter_for(self.paper, crate::filter::FilterKind::Ekf);
        resolve(
            self.agent.as_deref(),
            crate::perception::shipped_agent_for(filter),
        )
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct ControllerNodeReport {
    pub states_received: u64,
    pub actions_published: u64,
    pub rejected: BTreeMap<String, u64>,
}

/// Why a state gets no command, if it doesn't (its publisher is checked before).
fn check_state(
    s: &CartPoleState,
    last: Option<(u32, u64, Time)>,
    now: Time,
    cfg: &ControllerNodeConfig,
) -> Option<&'static str> {
    let v = s.to_array();
    if !v.iter().all(|v| v.is_finite()) {
        return Some("non-finite state");
    }
    if v.iter()
        .zip(cfg.state_envelope)
        .any(|(v, bound)| v.abs() > bound)
    {
        return Some("state outside the physical envelope");
    }
    if cfg.guard.from_the_future(s.header.stamp, now) {
        return Some(super::guard::FUTURE_STAMP);
    }
    // Same episode, no later step, no newer stamp: a repeat. (A restarted sim counts from step
    // 0 again, but with newer stamps.)
    if let Some((e, step, stamp)) = last
        && e == s.episode
        && s.step <= step
        && s.header.stamp <= stamp
    {
        return Some("duplicate or out-of-order step");
    }
    let max_age_s = cfg.max_state_age_ms * 1e-3;
    if max_age_s > 0.0 && s.header.stamp.seconds_until(now) > max_age_s {
        return Some("stale state");
    }
    None
}

pub async fn run(
    mut cfg: ControllerNodeConfig,
    policy: GreedyPolicy,
    mut shutdown: watch::Receiver<bool>,
    ready: Option<oneshot::Sender<()>>,
) -> Result<ControllerNodeReport> {
    const NODE: &str = "controller";
    cfg.guard.validate()?;
    let mut ros = RosNode::open(NODE)?;
    let table = ParameterTable::from_config(&ros.fully_qualified_name(), &cfg)?.live(
        "max_state_age_ms",
        Some(Range::Double(0.0, 60_000.0)),
        params::any_value(),
    );
    let (parameter_services, mut param_changes) = ParameterServices::start(&mut ros, table)?;
    let clock = RosClock::for_node(&mut ros, cfg.use_sim_time)?;
    let state_sub =
        ros.subscription::<CartPoleState>(&cfg.state_topic, type_names::STATE, qos::small_input())?;
    let action_pub = ros.publisher::<CartPoleAction>(
        &cfg.action_topic,
        type_names::ACTION,
        qos::state_and_action(),
    )?;
    if let Some(rig) = &cfg.guard.rig {
        rig.join(action_pub.gid());
    }
    let mut follower = cfg.guard.follower(&cfg.state_topic, &ros.departures());
    let diag_pub = ros.publisher::<DiagnosticArray>(
        diagnostics::TOPIC,
        diagnostics::TYPE_NAME,
        qos::state_and_action(),
    )?;
    let mut diag_tick = tokio::time::interval(diagnostics::PERIOD);
    let (mut states_in, mut actions_out) = (RateWindow::default(), RateWindow::default());
    let mut states = Box::pin(state_sub.async_stream());
    let mut ready = ready;
    let mut matched = Box::pin(until_matched(|| {
        state_sub.get_publisher_count(&ros.node) > 0
            && action_pub.get_subscription_count(&ros.node) > 0
            && ros.rig_discovered(
                cfg.guard.rig.as_ref(),
                &[&cfg.state_topic],
                &[&cfg.action_topic],
            )
    }));
    let mut report = ControllerNodeReport::default();
    let mut rejections = Rejections::default();
    let mut last: Option<(u32, u64, Time)> = None;
    let mut timeline = Timeline::open(NODE, &cfg.timeline, cfg.use_sim_time)?;
    tracing::info!(
        node = NODE,
        "commanding {} -> {}",
        cfg.state_topic,
        cfg.action_topic
    );

    loop {
        tokio::select! {
            Some(msg) = states.next() => {
                let received_ns = wall_ns();
                report.states_received += 1;
                let (s, info) = match msg {
                    Ok(m) => m,
                    Err(e) => {
                        rejections.reject(NODE, "undecodable state message", &format_args!("{e:?}"));
                        continue;
                    }
                };
                if let Err(reason) = follower.admit(info.publisher_gid(), std::time::Instant::now()) {
                    rejections.reject(NODE, reason, &format_args!("a state from {:?}", info.publisher_gid()));
                    continue;
                }
                states_in.add(std::time::Instant::now());
                if let Some(reason) = check_state(&s, last, clock.now(), &cfg) {
                    rejections.reject(NODE, reason, &format_args!("episode {} step {}: {:?}", s.episode, s.step, s.to_array()));
                    continue;
                }
                last = Some((s.episode, s.step, s.header.stamp));
                let stamp = s.header.stamp;
                timeline.mark_at(stamp, "received", received_ns);
                let cmd = CartPoleAction {
                    header: s.header.clone(),
                    step: s.step,
                    episode: s.episode,
                    action: policy.act(&s.to_array()).index(),
                };
                timeline.mark(stamp, "dqn");
                match action_pub.async_publish(cmd).await {
                    Ok(()) => {
                        report.actions_published += 1;
                        actions_out.add(std::time::Instant::now());
                        timeline.mark(stamp, "command_published");
                    }
                    Err(e) => tracing::warn!(node = NODE, "command not sent: {e:?}"),
                }
            }
            _ = diag_tick.tick() => {
                let now = std::time::Instant::now();
                let status = Health::new(&ros.fully_qualified_name())
                    .input("states", states_in.take_hz(now), states_in.silent_for(now), cfg.input_rate.expected_rate_hz)
                    .value("commands out (Hz)", format!("{:.1}", actions_out.take_hz(now)))
                    .value("agent", cfg.agent_dir().display())
                    .value("followed estimator", format!("{:?}", follower.followed()))
                    .rejections(&rejections.counts())
                    .status();
                if let Err(e) = diag_pub.async_publish(DiagnosticArray::one(status)).await {
                    tracing::debug!(node = NODE, "diagnostics not sent: {e:?}");
                }
            }
            _ = &mut matched, if ready.is_some() => {
                let _ = ready.take().expect("checked").send(());
            }
            Some(change) = param_changes.recv() => {
                if change.name == "max_state_age_ms" {
                    cfg.max_state_age_ms = change.value.as_f64().expect("checked: a number");
                }
            }
            _ = shutdown.changed() => break,
        }
    }
    drop(matched);
    drop(states);
    release_paced(vec![
        Box::new(diag_pub),
        Box::new(state_sub),
        Box::new(action_pub),
    ])
    .await;
    clock.close().await;
    parameter_services.close().await;
    ros.close().await;
    report.rejected = rejections.counts();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_controller_config_defaults_are_the_flags_defaults() {
        crate::flag_values::assert_default_is_the_flags::<ControllerNodeConfig>(&[]);
    }
    use crate::ros::msgs::Header;

    fn state(episode: u32, step: u64, x: f64, stamp: Time) -> CartPoleState {
        CartPoleState::new(Header::new(stamp), step, episode, [x, 0.0, 0.0, 0.0])
    }

    #[test]
    fn garbage_old_and_repeated_states_get_no_command() {
        let now = Time {
            sec: 10,
            nanosec: 0,
        };
        let fresh = Time {
            sec: 9,
            nanosec: 990_000_000,
        };
        let before = Time {
            sec: 9,
            nanosec: 950_000_000,
        };
        let limit = |ms| ControllerNodeConfig {
            max_state_age_ms: ms,
            ..Default::default()
        };
        let cfg = limit(100.0);
        assert_eq!(
            check_state(&state(0, 5, 0.1, fresh), Some((0, 4, before)), now, &cfg),
            None
        );
        assert!(check_state(&state(0, 5, f64::NAN, fresh), None, now, &cfg).is_some());
        assert!(check_state(&state(0, 5, f64::INFINITY, fresh), None, now, &cfg).is_some());
        assert!(check_state(&state(0, 4, 0.1, fresh), Some((0, 4, fresh)), now, &cfg).is_some());
        assert_eq!(
            check_state(&state(1, 4, 0.1, fresh), Some((0, 9, before)), now, &cfg),
            None
        );
        // A restarted sim: step 4 of episode 0 again, but newer.
        assert_eq!(
            check_state(&state(0, 4, 0.1, fresh), Some((0, 300, before)), now, &cfg),
            None
        );
        let old = Time { sec: 9, nanosec: 0 };
        assert!(check_state(&state(0, 5, 0.1, old), None, now, &cfg).is_some());
        assert_eq!(
            check_state(&state(0, 5, 0.1, old), None, now, &limit(0.0)),
            None
        );
    }

    #[test]
    fn states_from_the_future_or_beyond_physics_get_no_command() {
        let cfg = ControllerNodeConfig::default();
        let now = Time {
            sec: 10,
            nanosec: 0,
        };
        let end_of_time = Time {
            sec: i32::MAX,
            nanosec: 0,
        };
        assert_eq!(
            check_state(&state(0, 5, 0.1, end_of_time), None, now, &cfg),
            Some(super::super::guard::FUTURE_STAMP)
        );
        assert!(check_state(&state(0, u64::MAX, 1e39, now), None, now, &cfg).is_some());
        assert!(check_state(&state(0, 5, -10.5, now), None, now, &cfg).is_some());
        let mut wild = state(0, 5, 0.0, now);
        wild.theta_dot = 101.0;
        assert!(check_state(&wild, None, now, &cfg).is_some());
        assert_eq!(check_state(&state(0, 5, 9.9, now), None, now, &cfg), None);
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        fn wire_f64() -> impl Strategy<Value = f64> {
            prop_oneof![
                any::<f64>(),
                Just(f64::NAN),
                Just(f64::INFINITY),
                Just(1e39),
                -20.0..20.0f64,
            ]
        }

        proptest! {
            /// Whatever a state carries, the check never panics, and what it lets through is
            /// finite, inside the envelope and not from the future.
            #[test]
            fn only_sane_states_get_a_command(
                v in proptest::array::uniform4(wire_f64()),
                step in any::<u64>(),
                episode in any::<u32>(),
                sec in any::<i32>(),
                nanosec in any::<u32>(),
                last in proptest::option::of((any::<u32>(), any::<u64>(), any::<i32>())),
            ) {
                let cfg = ControllerNodeConfig::default();
                let now = Time { sec: 1_700_000_000, nanosec: 0 };
                let mut s = state(episode, step, v[0], Time { sec, nanosec });
                (s.x_dot, s.theta, s.theta_dot) = (v[1], v[2], v[3]);
                let last = last.map(|(e, st, sec)| (e, st, Time { sec, nanosec: 0 }));
                if check_state(&s, last, now, &cfg).is_none() {
                    let a = s.to_array();
                    prop_assert!(a.iter().all(|x| x.is_finite()));
                    prop_assert!(a.iter().zip(cfg.state_envelope).all(|(x, b)| x.abs() <= b));
                    prop_assert!(now.seconds_until(s.header.stamp) <= 1.0);
                }
            }
        }
    }
}
