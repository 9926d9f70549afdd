//! An estimator dataset from a recording of a rig (`cartpole collect --from-bag`): the bag's
//! frames (raw or compressed, cut through the camera's calibrated window as the estimator node
//! cuts them), each paired with the action applied after it by the node's own rule
//! ([`Pairer`]), and with the measured state of its capture time. Runs of consecutive steps
//! become episodes; a gap (a lost frame, action or state, a new episode, a pause) splits them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Result, ensure};
use serde::Serialize;

use super::bag::{BagMessage, for_each_message, topic_schemas};
use super::bag_estimate::{BagTopics, pick, pick_images_and_actions};
use super::msgs::{CartPoleAction, CartPoleState, Time};
use super::pairing::{Pairer, PairingCounts};
use super::types::RosType;
use crate::estimator::Binning;
use crate::estimator::dataset::{
    DATASET_FORMAT_VERSION, Dataset, Manifest, RecordedSource, WINDOW,
};
use crate::sim::{ResetRanges, State};
use crate::vision::{FRAME_BYTES, Frame64, Preprocessor};

/// What became of the bag's messages.
#[derive(Debug, Clone, Default, Serialize)]
pub struct BagDatasetReport {
    pub frames: u64,
    pub actions: u64,
    pub states: u64,
    pub pairing: PairingCounts,
    /// Paired frames with no measured state within the tolerance (each ends an episode).
    pub frames_without_state: u64,
    /// Frames whose state was interpolated between the two measured states around its stamp.
    pub states_interpolated: u64,
    /// Runs of consecutive steps (episodes of the dataset).
    pub episodes: usize,
    /// Runs too short for one window (fewer than 5 frames), left out.
    pub runs_too_short: usize,
    pub windows: usize,
    /// Images, actions or states refused, by reason.
    pub rejected: BTreeMap<String, u64>,
}

/// One frame paired with the action applied after it.
struct Paired {
    stamp: Time,
    frame: Box<Frame64>,
    action: CartPoleAction,
}

/// The measured state at `t`: a state stamped exactly `t`, else the linear interpolation of the
/// two around it when both lie within `tolerance_ns`; `states` sorted by stamp.
fn state_at(states: &[(i64, [f64; 4])], t: i64, tolerance_ns: i64) -> Option<([f64; 4], bool)> {
    let i = states.partition_point(|(s, _)| *s < t);
    if let Some((s, v)) = states.get(i)
        && *s == t
    {
        return Some((*v, false));
    }
    let (t0, a) = states.get(i.checked_sub(1)?)?;
    let (t1, b) = states.get(i)?;
    if t - t0 > tolerance_ns || t1 - t > tolerance_ns {
        return None;
    }
    let w = (t - t0) as f64 / (t1 - t0) as f64;
    Some((std::array::from_fn(|k| a[k] + w * (b[k] - a[k])), true))
}

/// Settings of [`dataset_from_bag`].
pub struct BagDatasetConfig {
    pub topics: BagTopics,
    /// How far a measured state may be from a frame's stamp and still be interpolated to it.
    pub state_tolerance_ms: f64,
    /// Bins of the manifest's histogram (counts only; nothing is capped or dropped).
    pub binning: Binning,
    pub camera: Option<PathBuf>,
}

/// Builds the dataset from `bag`: frames through `pre`, actions paired as the estimator node
/// pairs them, states by stamp.
pub fn dataset_from_bag(
    bag: &Path,
    cfg: &BagDatasetConfig,
    mut pre: Preprocessor,
) -> Result<(Dataset, BagDatasetReport)> {
    // Streamed: the frames are cut to 64x64 as they are read, so a long recording of raw
    // frames never sits in memory whole.
    let schemas = topic_schemas(bag)?;
    let (image_topic, action_topic) = pick_images_and_actions(&schemas, &cfg.topics)?;
    let state_topic = pick(
        &schemas,
        &cfg.topics.state,
        &[RosType::CartPoleState],
        "true_state",
        "state",
    )?;
    let mut report = BagDatasetReport::default();
    let reject = |report: &mut BagDatasetReport, reason: &str, detail: String| {
        tracing::warn!("{reason}: {detail}");
        *report.rejected.entry(reason.to_string()).or_default() += 1;
    };
    let mut states: Vec<(i64, [f64; 4])> = Vec::new();
    let mut pairer: Pairer<Box<Frame64>> = Pairer::default();
    let mut paired: Vec<Paired> = Vec::new();
    let keep = |pairs: Vec<(Time, Box<Frame64>, CartPoleAction)>, paired: &mut Vec<Paired>| {
        paired.extend(pairs.into_iter().map(|(stamp, frame, action)| Paired {
            stamp,
            frame,
            action,
        }))
    };
    let wanted = [
        image_topic.clone(),
        action_topic.clone(),
        state_topic.clone(),
    ];
    for_each_message(bag, &wanted, |m| {
        if m.topic == image_topic {
            report.frames += 1;
            match frame_of(&m, &mut pre) {
                Ok((stamp, frame)) => keep(pairer.push_frame(stamp, frame), &mut paired),
                Err((reason, detail)) => reject(&mut report, &reason, detail),
            }
        } else if m.topic == action_topic {
            report.actions += 1;
            match m.decode::<CartPoleAction>() {
                Ok(a) if a.action <= 1 => keep(pairer.push_action(a), &mut paired),
                Ok(a) => reject(
                    &mut report,
                    "action out of range",
                    format!("applied action {} at step {}", a.action, a.step),
                ),
                Err(e) => reject(&mut report, "undecodable action message", format!("{e:#}")),
            }
        } else {
            report.states += 1;
            match m.decode::<CartPoleState>() {
                Ok(s) if s.to_array().iter().all(|v| v.is_finite()) => {
                    states.push((s.header.stamp.as_nanos(), s.to_array()))
                }
                Ok(s) => reject(
                    &mut report,
                    "non-finite state",
                    format!("state of step {}", s.step),
                ),
                Err(e) => reject(&mut report, "undecodable state message", format!("{e:#}")),
            }
        }
        Ok(())
    })?;
    states.sort_by_key(|(t, _)| *t);
    // A later duplicate stamp is the same measurement again.
    states.dedup_by_key(|(t, _)| *t);
    report.pairing = pairer.counts;

    // Runs of consecutive steps of one episode, each frame with its measured state.
    let tolerance_ns = (cfg.state_tolerance_ms * 1e6) as i64;
    let mut runs: Vec<Vec<(Paired, [f64; 4])>> = Vec::new();
    let mut run: Vec<(Paired, [f64; 4])> = Vec::new();
    for p in paired {
        let Some((state, interpolated)) = state_at(&states, p.stamp.as_nanos(), tolerance_ns)
        else {
            report.frames_without_state += 1;
            runs.push(std::mem::take(&mut run));
            continue;
        };
        report.states_interpolated += interpolated as u64;
        let follows = run.last().is_some_and(|(q, _)| {
            q.action.episode == p.action.episode
                && q.action.step.checked_add(1) == Some(p.action.step)
        });
        if !follows {
            runs.push(std::mem::take(&mut run));
        }
        run.push((p, state));
    }
    runs.push(run);

    let mut ds = Dataset {
        manifest: Manifest {
            format_version: DATASET_FORMAT_VERSION,
            seed: 0,
            samples: 0,
            frames: 0,
            episodes: 0,
            binning: cfg.binning.clone(),
            targeted_fraction: 0.0,
            targeted_ranges: ResetRanges::DEFAULT,
            render: "bag".to_string(),
            bin_counts: vec![0; cfg.binning.cells()],
            agent: None,
            camera_ranges: None,
            calibrated_share: None,
            source: Some(RecordedSource {
                bag: bag.to_path_buf(),
                image_topic,
                action_topic,
                state_topic,
                camera: cfg.camera.clone(),
            }),
            crate_version: env!("CARGO_PKG_VERSION").to_string(),
        },
        frames: Vec::new(),
        frame_states: Vec::new(),
        window_start: Vec::new(),
        actions: Vec::new(),
        targets: Vec::new(),
        episodes: Vec::new(),
        // One rig's camera, fixed: its own pose is learnt with it, calibrated or not.
        track_calibrated: Vec::new(),
    };
    for run in runs.into_iter().filter(|r| !r.is_empty()) {
        // A window needs 4 frames and the state after its 4th action (the next frame's).
        if run.len() < WINDOW + 1 {
            report.runs_too_short += 1;
            continue;
        }
        let episode = ds.manifest.episodes as u32;
        let first = ds.frame_states.len() as u32;
        for (p, s) in &run {
            ds.frames.extend_from_slice(&p.frame[..]);
            ds.frame_states.push(*s);
        }
        for i in 0..run.len() - WINDOW {
            let target = run[i + WINDOW].1;
            ds.window_start.push(first + i as u32);
            ds.actions
                .push(std::array::from_fn(|k| run[i + k].0.action.action));
            ds.targets.push(target);
            ds.episodes.push(episode);
            ds.track_calibrated.push(true);
            ds.manifest.bin_counts[cfg.binning.cell(&State::from_array(target))] += 1;
        }
        ds.manifest.episodes += 1;
    }
    ds.manifest.samples = ds.window_start.len();
    ds.manifest.frames = ds.frame_states.len();
    report.episodes = ds.manifest.episodes;
    report.windows = ds.len();
    ensure!(
        !ds.is_empty(),
        "{} gave no window: {} frames, {} actions, {} states; {} pairs, {} frames without a \
         measured state within {} ms (a window needs 5 consecutive steps)",
        bag.display(),
        report.frames,
        report.actions,
        report.states,
        report.pairing.pairs,
        report.frames_without_state,
        cfg.state_tolerance_ms
    );
    debug_assert_eq!(ds.frames.len(), ds.frame_states.len() * FRAME_BYTES);
    Ok((ds, report))
}

/// A bag image as the estimator's 64x64 frame, with its stamp; or the reason it was refused.
fn frame_of(
    m: &BagMessage,
    pre: &mut Preprocessor,
) -> std::result::Result<(Time, Box<Frame64>), (String, String)> {
    let (stamp, rgb) = match m.image() {
        Ok((stamp, Ok(rgb))) => (stamp, rgb),
        Ok((_, Err(e))) => return Err((e.reason().to_string(), e.to_string())),
        Err(e) => return Err(("undecodable image message".into(), format!("{e:#}"))),
    };
    let mut frame = Box::new([0u8; FRAME_BYTES]);
    pre.to_frame64_into(&rgb, &mut frame)
        .map_err(|e| (e.reason().to_string(), e.to_string()))?;
    Ok((stamp, frame))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn states_are_taken_exactly_or_interpolated_within_the_tolerance() {
        let states = [(0, [0.0; 4]), (10, [1.0, 2.0, 3.0, 4.0]), (40, [4.0; 4])];
        assert_eq!(
            state_at(&states, 10, 5),
            Some(([1.0, 2.0, 3.0, 4.0], false))
        );
        let (mid, interpolated) = state_at(&states, 5, 5).unwrap();
        assert!(interpolated);
        assert_eq!(mid, [0.5, 1.0, 1.5, 2.0]);
        // 20 from the state after it: beyond a tolerance of 15.
        assert_eq!(state_at(&states, 20, 15), None);
        assert!(state_at(&states, 20, 20).is_some());
        // Nothing before the first state or after the last.
        assert_eq!(state_at(&states, -1, 100), None);
        assert_eq!(state_at(&states, 41, 100), None);
    }
}
