//! A monitoring participant for the launcher and users: watches the true state, the estimate
//! and the commands over DDS like any other subscriber, pairs estimate and truth by episode and
//! step for the RMSE, and keeps the latest of each for the status line. Inside a launch it
//! watches only the launch's own participants (another loop on the domain has the same topics,
//! episodes and steps).

use std::collections::HashMap;

use anyhow::Result;
use futures::StreamExt;
use tokio::sync::{oneshot, watch};

use super::context::{RosNode, topics, until_matched};
use super::follow::Rig;
use super::msgs::{CartPoleAction, CartPoleState, type_names};
use super::qos;
use crate::metrics::RmseAccumulator;

/// The latest of everything, for the status line.
#[derive(Debug, Clone, Default)]
pub struct Snapshot {
    pub truth: Option<CartPoleState>,
    pub estimate: Option<CartPoleState>,
    pub command: Option<CartPoleAction>,
}

#[derive(Debug, Default)]
pub struct MonitorReport {
    pub estimate_error: RmseAccumulator,
    pub states_seen: u64,
    pub estimates_seen: u64,
    pub commands_seen: u64,
}

pub async fn run(
    snapshot: watch::Sender<Snapshot>,
    rig: Option<Rig>,
    mut shutdown: watch::Receiver<bool>,
    ready: Option<oneshot::Sender<()>>,
) -> Result<MonitorReport> {
    let ours = |info: &ros2_client::MessageInfo| {
        rig.as_ref().is_none_or(|r| r.admits(info.publisher_gid()))
    };
    let mut ros = RosNode::open("monitor")?;
    // Deep: the monitor paces nothing, and in lockstep (hundreds of steps a second, a second
    // launch's samples in the same caches) a busy runtime left it 64 samples behind, the
    // default cache, and 24 of 994 steps went unpaired.
    let q = qos::small_input();
    let truth_sub =
        ros.subscription::<CartPoleState>(topics::TRUE_STATE, type_names::STATE, q.clone())?;
    let est_sub =
        ros.subscription::<CartPoleState>(topics::ESTIMATED_STATE, type_names::STATE, q.clone())?;
    let cmd_sub = ros.subscription::<CartPoleAction>(topics::ACTION, type_names::ACTION, q)?;
    // A member of the launch, so that the estimator waits for it as for the controller (with
    // `--drive-on-true-state` the monitor is the estimate's only reader).
    if let (Some(rig), Some(gid)) = (&rig, ros.participant_gid()) {
        rig.join(gid);
    }
    let mut truths = Box::pin(truth_sub.async_stream());
    let mut estimates = Box::pin(est_sub.async_stream());
    let mut commands = Box::pin(cmd_sub.async_stream());
    let mut ready = ready;
    let mut matched = Box::pin(until_matched(|| {
        truth_sub.get_publisher_count(&ros.node) > 0
            && est_sub.get_publisher_count(&ros.node) > 0
            && cmd_sub.get_publisher_count(&ros.node) > 0
            && ros.rig_discovered(
                rig.as_ref(),
                &[topics::TRUE_STATE, topics::ESTIMATED_STATE, topics::ACTION],
                &[],
            )
    }));
    // Whichever of truth and estimate of a step comes first waits here for the other.
    let mut truth_of: HashMap<(u32, u64), [f64; 4]> = HashMap::new();
    let mut estimate_of: HashMap<(u32, u64), [f64; 4]> = HashMap::new();
    let mut report = MonitorReport::default();
    loop {
        tokio::select! {
            Some(Ok((s, info))) = truths.next() => {
                if !ours(&info) {
                    continue;
                }
                report.states_seen += 1;
                let key = (s.episode, s.step);
                match estimate_of.remove(&key) {
                    Some(e) => report.estimate_error.add(&s.to_array(), &e),
                    None => { truth_of.insert(key, s.to_array()); }
                }
                snapshot.send_modify(|v| v.truth = Some(s));
            }
            Some(Ok((s, info))) = estimates.next() => {
                if !ours(&info) {
                    continue;
                }
                report.estimates_seen += 1;
                let key = (s.episode, s.step);
                match truth_of.remove(&key) {
                    Some(t) => report.estimate_error.add(&t, &s.to_array()),
                    None => { estimate_of.insert(key, s.to_array()); }
                }
                snapshot.send_modify(|v| v.estimate = Some(s));
            }
            Some(Ok((c, info))) = commands.next() => {
                if !ours(&info) {
                    continue;
                }
                report.commands_seen += 1;
                snapshot.send_modify(|v| v.command = Some(c));
            }
            _ = &mut matched, if ready.is_some() => {
                let _ = ready.take().expect("checked").send(());
            }
            _ = shutdown.changed() => break,
        }
        // Truths whose estimate never comes (warm-up steps, the last step) must not pile up.
        if truth_of.len() > 4096 {
            truth_of.clear();
        }
        if estimate_of.len() > 4096 {
            estimate_of.clear();
        }
    }
    drop(matched);
    drop(truths);
    drop(estimates);
    drop(commands);
    drop(truth_sub);
    drop(est_sub);
    drop(cmd_sub);
    ros.close().await;
    Ok(report)
}
