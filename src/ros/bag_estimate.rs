//! Offline estimation from a bag: the bag's images (raw or compressed) and applied actions go,
//! in log-time order, through the same pairing and perception as the estimator node
//! ([`EstimateStream`]); with a topic of measured states, each estimate is scored against the
//! state of its (episode, step).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use serde::Serialize;

use super::bag::{for_each_message, topic_schemas};
use super::estimate_stream::{Due, EstimateStream};
use super::msgs::{CartPoleAction, CartPoleState};
use super::pairing::PairingCounts;
use super::types::RosType;
use crate::metrics::RmseAccumulator;
use crate::perception::calibration;
use crate::perception::self_calibration::CameraFront;
use crate::perception::{Perception, PerceptionCounts};
use crate::vision::FRAME_BYTES;

/// Which topics of the bag to read; `None` picks the bag's only topic of the kind.
#[derive(Debug, Clone, Default)]
pub struct BagTopics {
    pub image: Option<String>,
    pub action: Option<String>,
    pub state: Option<String>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct BagEstimateReport {
    pub bag: PathBuf,
    pub image_topic: String,
    pub action_topic: String,
    pub state_topic: Option<String>,
    pub frames: u64,
    pub actions: u64,
    pub estimates: u64,
    pub pairing: PairingCounts,
    pub perception: PerceptionCounts,
    /// Images or actions refused, by reason.
    pub rejected: BTreeMap<String, u64>,
    /// With a state topic: estimates that had a measured state of their step.
    pub scored: usize,
    /// RMSE of the published estimate (filtered where a filter runs) against the measured
    /// states, % of the state ranges.
    pub rmse_pct: Option<[f64; 4]>,
    /// Scored estimates whose measured cart was not wholly inside the camera's image (through
    /// the window the estimator looked through): no frame tells where it is then.
    pub out_of_view: usize,
    /// The RMSE over the other scored estimates, the cart wholly in view.
    pub rmse_pct_in_view: Option<[f64; 4]>,
    /// Without a camera file: the geometry the estimator learnt from the bag's first frames.
    pub self_calibration: Option<crate::perception::calibration::TrackFit>,
    /// Unless cropped or `--flatten-wall false`: the wall learnt behind the cart.
    pub wall: Option<crate::perception::wall::WallFit>,
}

/// The topic of a kind: the one named (it must be in the bag), else the only one of the
/// types, else one whose name ends as `hint` does.
pub fn pick(
    schemas: &[(String, String)],
    named: &Option<String>,
    types: &[RosType],
    hint: &str,
    what: &str,
) -> Result<String> {
    let mut found: Vec<&str> = Vec::new();
    for (topic, schema) in schemas {
        if RosType::parse(schema).is_some_and(|t| types.contains(&t))
            && !found.contains(&topic.as_str())
        {
            found.push(topic);
        }
    }
    if let Some(n) = named {
        if found.contains(&n.as_str()) {
            return Ok(n.clone());
        }
        bail!("the bag has no {what} topic {n:?} (its {what} topics: {found:?})");
    }
    match found[..] {
        [one] => Ok(one.to_string()),
        [] => bail!("the bag has no {what} topic"),
        _ => match found
            .iter()
            .filter(|t| t.ends_with(hint))
            .collect::<Vec<_>>()[..]
        {
            [one] => Ok(one.to_string()),
            _ => bail!("the bag has several {what} topics {found:?}: name one"),
        },
    }
}

/// The bag's image topic (raw or compressed) and applied-action topic, as named or picked.
pub fn pick_images_and_actions(
    schemas: &[(String, String)],
    topics: &BagTopics,
) -> Result<(String, String)> {
    let image = pick(
        schemas,
        &topics.image,
        &[RosType::Image, RosType::CompressedImage],
        "image_raw",
        "image",
    )?;
    let action = pick(
        schemas,
        &topics.action,
        &[RosType::CartPoleAction],
        "applied_action",
        "applied-action",
    )?;
    Ok((image, action))
}

/// Called with each estimate and the measured state of its step, when there is one.
pub type OnEstimate<'a> = &'a mut dyn FnMut(&Due, Option<[f64; 4]>) -> Result<()>;

/// Estimates every window of the bag; calls `on_estimate` with each (and the measured state of
/// its step, when there is one), in order.
pub fn estimate_bag(
    bag: &Path,
    topics: &BagTopics,
    mut front: CameraFront,
    perception: Perception,
    on_estimate: OnEstimate<'_>,
) -> Result<BagEstimateReport> {
    // Streamed, one message at a time: a long recording of raw frames is far larger than memory.
    let schemas = topic_schemas(bag)?;
    let (image_topic, action_topic) = pick_images_and_actions(&schemas, topics)?;
    let state_topic = match &topics.state {
        Some(_) => Some(pick(
            &schemas,
            &topics.state,
            &[RosType::CartPoleState],
            "",
            "state",
        )?),
        None => None,
    };
    let mut truth: HashMap<(u32, u64), [f64; 4]> = HashMap::new();
    if let Some(t) = &state_topic {
        for_each_message(bag, std::slice::from_ref(t), |m| {
            let s: CartPoleState = m.decode()?;
            truth.insert((s.episode, s.step), s.to_array());
            Ok(())
        })?;
    }
    let mut report = BagEstimateReport {
        bag: bag.to_path_buf(),
        image_topic: image_topic.clone(),
        action_topic: action_topic.clone(),
        state_topic: state_topic.clone(),
        ..Default::default()
    };
    let mut reject = |reason: &str, detail: String| {
        tracing::warn!("{reason}: {detail}");
        *report.rejected.entry(reason.to_string()).or_default() += 1;
    };
    let mut stream = EstimateStream::new(perception);
    let mut frame = [0u8; FRAME_BYTES];
    let (mut rmse, mut rmse_in_view) = (RmseAccumulator::default(), RmseAccumulator::default());
    // The size of the newest frame: an estimate is due at its frame (or at the action after it).
    let mut size = (0, 0);
    let (mut frames, mut actions, mut estimates, mut scored) = (0u64, 0u64, 0u64, 0usize);
    let wanted = [image_topic.clone(), action_topic.clone()];
    for_each_message(bag, &wanted, |m| {
        let due = if m.topic == image_topic {
            frames += 1;
            match m.image() {
                Ok((stamp, Ok(rgb))) => match front.to_frame64_into(&rgb, &mut frame) {
                    Ok(()) => {
                        size = (rgb.width, rgb.height);
                        if front.take_view_change() {
                            stream.perception.view_changed();
                        }
                        let features = stream.perception.encode(&frame);
                        stream.frame(stamp, features)
                    }
                    Err(e) => {
                        reject(e.reason(), e.to_string());
                        return Ok(());
                    }
                },
                Ok((_, Err(e))) => {
                    reject(e.reason(), e.to_string());
                    return Ok(());
                }
                Err(e) => {
                    reject("undecodable image message", format!("{e:#}"));
                    return Ok(());
                }
            }
        } else if m.topic == action_topic {
            actions += 1;
            match m.decode::<CartPoleAction>() {
                Ok(a) => {
                    let (step, action) = (a.step, a.action);
                    match stream.action(a) {
                        Some(due) => due,
                        None => {
                            reject(
                                "action out of range",
                                format!("applied action {action} at step {step}"),
                            );
                            return Ok(());
                        }
                    }
                }
                Err(e) => {
                    reject("undecodable action message", format!("{e:#}"));
                    return Ok(());
                }
            }
        } else {
            return Ok(());
        };
        for refusal in stream.perception.take_refusals() {
            reject(refusal.reason(), refusal.to_string());
        }
        for d in &due {
            estimates += 1;
            let measured = truth
                .get(&(d.estimate.key.episode, d.estimate.key.step))
                .copied();
            if let Some(t) = measured {
                rmse.add(&t, &d.estimate.state);
                scored += 1;
                if calibration::cart_in_view(t[0], front.window(), size) {
                    rmse_in_view.add(&t, &d.estimate.state);
                }
            }
            on_estimate(d, measured)?;
        }
        Ok(())
    })?;
    report.frames = frames;
    report.actions = actions;
    report.estimates = estimates;
    report.scored = scored;
    report.pairing = stream.pairing_counts();
    report.perception = stream.perception.counts();
    report.rmse_pct = (scored > 0).then(|| rmse.rmse_pct());
    report.out_of_view = scored - rmse_in_view.count();
    report.rmse_pct_in_view = (rmse_in_view.count() > 0).then(|| rmse_in_view.rmse_pct());
    report.self_calibration = front
        .learner()
        .and_then(|l| l.calibration())
        .map(|c| c.track);
    report.wall = front.wall();
    Ok(report)
}
