//! The controller node: the greedy DQN on each estimated state, published as the command for
//! that state's step on `/cartpole/action`, with stamp, step and episode copied from the state
//! so the sim can pair it and time the loop.
//!
//! It never commands from garbage or from the past: a state with NaN/inf, a duplicate or older
//! step of the same episode, or one older than `--max-state-age-ms` gets no answer (counted); the
//! sim then holds its safe action.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Result;
use futures::StreamExt;
use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};

use super::context::{RosNode, topics, until_matched};
use super::msgs::{CartPoleAction, CartPoleState, Time, type_names};
use super::qos;
use super::stats::Rejections;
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
    #[arg(long, default_value = topics::ESTIMATED_STATE)]
    pub state_topic: String,
    #[arg(long, default_value = topics::ACTION)]
    pub action_topic: String,
}

/// The flags' defaults (a test checks they agree).
impl Default for ControllerNodeConfig {
    fn default() -> Self {
        Self {
            agent: None,
            paper: false,
            max_state_age_ms: 100.0,
            state_topic: topics::ESTIMATED_STATE.into(),
            action_topic: topics::ACTION.into(),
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

/// Why a state gets no command, if it doesn't.
fn check_state(
    s: &CartPoleState,
    last: Option<(u32, u64, Time)>,
    now: Time,
    max_age_s: f64,
) -> Option<&'static str> {
    if !s.to_array().iter().all(|v| v.is_finite()) {
        return Some("non-finite state");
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
    if max_age_s > 0.0 && s.header.stamp.seconds_until(now) > max_age_s {
        return Some("stale state");
    }
    None
}

pub async fn run(
    cfg: ControllerNodeConfig,
    policy: GreedyPolicy,
    mut shutdown: watch::Receiver<bool>,
    ready: Option<oneshot::Sender<()>>,
) -> Result<ControllerNodeReport> {
    const NODE: &str = "controller";
    let mut ros = RosNode::open(NODE)?;
    let state_sub = ros.subscription::<CartPoleState>(
        &cfg.state_topic,
        type_names::STATE,
        qos::state_and_action(),
    )?;
    let action_pub = ros.publisher::<CartPoleAction>(
        &cfg.action_topic,
        type_names::ACTION,
        qos::state_and_action(),
    )?;
    let mut states = Box::pin(state_sub.async_stream());
    let mut ready = ready;
    let mut matched = Box::pin(until_matched(|| {
        state_sub.get_publisher_count(&ros.node) > 0
            && action_pub.get_subscription_count(&ros.node) > 0
    }));
    let mut report = ControllerNodeReport::default();
    let mut rejections = Rejections::default();
    let mut last: Option<(u32, u64, Time)> = None;
    let max_age_s = cfg.max_state_age_ms * 1e-3;
    tracing::info!(
        node = NODE,
        "commanding {} -> {}",
        cfg.state_topic,
        cfg.action_topic
    );

    loop {
        tokio::select! {
            Some(msg) = states.next() => {
                report.states_received += 1;
                let s = match msg {
                    Ok((s, _)) => s,
                    Err(e) => {
                        rejections.reject(NODE, "undecodable state message", &format_args!("{e:?}"));
                        continue;
                    }
                };
                if let Some(reason) = check_state(&s, last, Time::now(), max_age_s) {
                    rejections.reject(NODE, reason, &format_args!("episode {} step {}: {:?}", s.episode, s.step, s.to_array()));
                    continue;
                }
                last = Some((s.episode, s.step, s.header.stamp));
                let cmd = CartPoleAction {
                    header: s.header.clone(),
                    step: s.step,
                    episode: s.episode,
                    action: policy.act(&s.to_array()).index(),
                };
                match action_pub.async_publish(cmd).await {
                    Ok(()) => report.actions_published += 1,
                    Err(e) => tracing::warn!(node = NODE, "command not sent: {e:?}"),
                }
            }
            _ = &mut matched, if ready.is_some() => {
                let _ = ready.take().expect("checked").send(());
            }
            _ = shutdown.changed() => break,
        }
    }
    drop(matched);
    drop(states);
    drop(state_sub);
    drop(action_pub);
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
        assert_eq!(
            check_state(&state(0, 5, 0.1, fresh), Some((0, 4, before)), now, 0.1),
            None
        );
        assert!(check_state(&state(0, 5, f64::NAN, fresh), None, now, 0.1).is_some());
        assert!(check_state(&state(0, 5, f64::INFINITY, fresh), None, now, 0.1).is_some());
        assert!(check_state(&state(0, 4, 0.1, fresh), Some((0, 4, fresh)), now, 0.1).is_some());
        assert_eq!(
            check_state(&state(1, 4, 0.1, fresh), Some((0, 9, before)), now, 0.1),
            None
        );
        // A restarted sim: step 4 of episode 0 again, but newer.
        assert_eq!(
            check_state(&state(0, 4, 0.1, fresh), Some((0, 300, before)), now, 0.1),
            None
        );
        let old = Time { sec: 9, nanosec: 0 };
        assert!(check_state(&state(0, 5, 0.1, old), None, now, 0.1).is_some());
        assert_eq!(check_state(&state(0, 5, 0.1, old), None, now, 0.0), None);
    }
}
