//! The one place that decides, for a stream of frames and applied actions, which state a window
//! estimates, when an estimate is due, when the ring of 4 restarts, when the EKF steps and which
//! estimates are refused.
//!
//! Inputs are keyed by (episode, step): frame k shows s_k, and applied action k is what was done
//! right after frame k. Within a step the frame and the action may come in either order; steps
//! come in order (the wire's pairer sorts arrivals by stamp before they get here). Whatever feeds
//! it (the offline loop, the estimator node, `cartpole estimate`, a bag), the same inputs give
//! the same estimates, bit for bit.
//!
//! Timing, by the model's [`EstimateTarget`]:
//! - `current` (shipped): frame k and the 3 pairs before it give s_k as soon as frame k is in,
//!   before anyone acts on it; the filter predicts with action k-1, the one that led to s_k.
//! - `next` (the paper's): frame k and action k complete a window that gives s_{k+1}, due when
//!   the later of the two arrives; the filter predicts with action k.
//!
//! Restarts: a new episode (another episode number, or step 0 again) forgets the ring and the
//! filter; a step that never completed (its frame or its action missing) restarts the ring. The
//! filter keeps predicting through a lost frame when the action after it is known
//! ([`Perception::frame_lost`]), and restarts when an action is missing (it cannot predict
//! without it). A non-finite estimate is refused, counted, and restarts the ring.

use serde::Serialize;

use crate::estimator::host::EncodedFrame;
use crate::estimator::model::EstimateTarget;
use crate::estimator::stream::StreamingEstimator;
use crate::filter::Ekf;
use crate::sim::Action;
use crate::vision::Frame64;

/// Which step of which episode an input or an estimate belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub struct StepKey {
    pub episode: u32,
    pub step: u64,
}

impl StepKey {
    pub const fn new(episode: u32, step: u64) -> Self {
        Self { episode, step }
    }

    /// The step before this one in the same episode (None for step 0).
    fn previous(self) -> Option<StepKey> {
        self.step
            .checked_sub(1)
            .map(|s| StepKey::new(self.episode, s))
    }
}

/// One frame's CNN features: computed once on arrival, before its step is known.
#[derive(Clone)]
pub struct Features(EncodedFrame);

/// What perception knows of the state of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub key: StepKey,
    /// What a controller acts on: the filtered state with a filter, the learned estimate
    /// without one.
    pub state: [f64; 4],
    /// The learned estimator's own output (None where the filter predicted through a gap).
    pub learned: Option<[f64; 4]>,
    /// The filter's row-major 4x4 covariance (None without a filter).
    pub covariance: Option<[f64; 16]>,
}

/// How the stream went, for reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PerceptionCounts {
    /// Episodes started (each restarts the ring and the filter).
    pub episodes: u64,
    /// Ring restarts inside an episode: a step whose frame or action never came, or a jump.
    pub step_gaps: u64,
    /// Frames reported lost by the source (the filter predicts through them).
    pub frames_lost: u64,
    /// Learned estimates refused for a non-finite value.
    pub non_finite: u64,
    /// Ring restarts because the camera's view changed (a calibration, a new wall), the filter
    /// predicting until it refills.
    pub view_restarts: u64,
    pub estimates: u64,
}

/// A refusal the caller may log: perception counts it either way.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    NonFinite([f64; 4]),
    StepGap { from: StepKey, to: StepKey },
}

impl Refusal {
    /// A short, stable reason (what rate-limited logs and counters key on).
    pub fn reason(&self) -> &'static str {
        match self {
            Refusal::NonFinite(_) => "non-finite estimate",
            Refusal::StepGap { .. } => "step gap",
        }
    }
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::NonFinite(e) => write!(f, "estimate {e:?} is not finite; ring restarts"),
            Refusal::StepGap { from, to } if to.step > from.step.saturating_add(1) => write!(
                f,
                "episode {} jumped from step {} to {}; ring restarts",
                to.episode, from.step, to.step
            ),
            Refusal::StepGap { from, to } => write!(
                f,
                "episode {} step {}: its frame or applied action never came before step {}; \
                 ring restarts",
                to.episode, from.step, to.step
            ),
        }
    }
}

/// The streaming perception core: the learned estimator's ring, the optional EKF, and the
/// bookkeeping that keys them to (episode, step).
pub struct Perception {
    estimator: StreamingEstimator,
    filter: Option<Ekf>,
    /// The newest step any input was taken for.
    at: Option<StepKey>,
    /// The newest pair in the estimator's ring (None when the ring is empty).
    ring_at: Option<StepKey>,
    /// The frame of the current step, until its action pairs it.
    frame: Option<(StepKey, Features)>,
    /// The step whose frame the source reported lost.
    frame_gone: Option<StepKey>,
    /// An action that came before its frame, until the frame pairs it.
    early_action: Option<(StepKey, Action)>,
    /// The two newest applied actions (the filter predicts with the one before a state).
    actions: [Option<(StepKey, Action)>; 2],
    /// The step of the state the filter last stepped to.
    filter_at: Option<StepKey>,
    counts: PerceptionCounts,
    refusals: Vec<Refusal>,
    timing: StepTiming,
}

/// Time spent in the recurrent estimator and in the filter since the last `take_timing`: a
/// node's per-stage breakdown (the CNN it times itself, around `encode`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTiming {
    /// The GRU step and the FCNN head.
    pub gru: std::time::Duration,
    /// The EKF's predict and update.
    pub filter: std::time::Duration,
}

impl Perception {
    pub fn new(estimator: StreamingEstimator, filter: Option<Ekf>) -> Self {
        Self {
            estimator,
            filter,
            at: None,
            ring_at: None,
            frame: None,
            frame_gone: None,
            early_action: None,
            actions: [None; 2],
            filter_at: None,
            counts: PerceptionCounts::default(),
            refusals: Vec::new(),
            timing: StepTiming::default(),
        }
    }

    /// Replaces the filter (None: the learned estimate as it is); the stream starts over.
    pub fn set_filter(&mut self, filter: Option<Ekf>) {
        self.filter = filter;
        self.reset();
    }

    pub fn target(&self) -> EstimateTarget {
        self.estimator.target()
    }

    pub fn has_filter(&self) -> bool {
        self.filter.is_some()
    }

    /// The filter in use, if any.
    pub fn filter(&self) -> Option<&Ekf> {
        self.filter.as_ref()
    }

    /// The filter's consistency since the last call (None without a filter or a measurement).
    pub fn take_filter_consistency(&mut self) -> Option<crate::filter::ekf::Consistency> {
        self.filter.as_mut().and_then(Ekf::take_nis)
    }

    pub fn counts(&self) -> PerceptionCounts {
        self.counts
    }

    /// The refusals since the last call, oldest first (for the caller's logs).
    /// The GRU and filter time spent since the last call.
    pub fn take_timing(&mut self) -> StepTiming {
        std::mem::take(&mut self.timing)
    }

    pub fn take_refusals(&mut self) -> Vec<Refusal> {
        std::mem::take(&mut self.refusals)
    }

    /// Forgets everything about the stream (not the counts).
    pub fn reset(&mut self) {
        self.estimator.reset();
        if let Some(f) = &mut self.filter {
            f.reset();
        }
        self.at = None;
        self.ring_at = None;
        self.frame = None;
        self.frame_gone = None;
        self.early_action = None;
        self.actions = [None; 2];
        self.filter_at = None;
    }

    /// The camera's view changed before the next frame (a new calibration window, a new fit of
    /// the wall): the frames in the ring were made the old way, and a window of frames from two
    /// views reads as motion (on a gymnasium camera, 3.6 m/s of x_dot in the estimate whose
    /// frames straddled the wall's fit at frame 128). With a filter the ring restarts and the
    /// filter predicts until it refills; without one the ring is kept, as an estimate from
    /// mixed frames beats none.
    pub fn view_changed(&mut self) {
        if self.filter.is_some() && self.ring_at.is_some() {
            self.estimator.reset();
            self.ring_at = None;
            self.counts.view_restarts += 1;
        }
    }

    /// The CNN features of a preprocessed frame (the costly part: run it on arrival).
    pub fn encode(&mut self, frame: &Frame64) -> Features {
        Features(self.estimator.encode(frame))
    }

    /// `encode` and `frame_features` in one.
    pub fn frame(&mut self, key: StepKey, frame: &Frame64) -> Option<Estimate> {
        let features = self.encode(frame);
        self.frame_features(key, features)
    }

    /// Frame `key` is in. For the current target, returns the estimate of its own state once
    /// the 3 pairs before it are in (or the filter's prediction through a refilling ring).
    /// Giving the same step's frame again is a no-op (a node may offer it before and after
    /// pairing).
    pub fn frame_features(&mut self, key: StepKey, features: Features) -> Option<Estimate> {
        if self.frame.as_ref().is_some_and(|(k, _)| *k == key) {
            return None;
        }
        let gaps = self.counts.step_gaps;
        self.enter(key);
        // A frame of an earlier step still unpaired: its action never came (one gap, however
        // it shows).
        if let Some((old, _)) = self.frame.take()
            && old < key
            && self.counts.step_gaps == gaps
        {
            self.gap(old, key);
        }
        let mut due = None;
        if self.target() == EstimateTarget::Current {
            self.ring_follows(key);
            let t = std::time::Instant::now();
            let learned = self.estimator.estimate_current(&features.0);
            self.timing.gru += t.elapsed();
            due = self.settle(key, learned);
        }
        self.frame = Some((key, features));
        match self.early_action.take() {
            Some((k, a)) if k == key => self.pair(key, a).or(due),
            _ => due,
        }
    }

    /// The source had no frame for step `key` (a dropped or corrupt frame). The ring restarts;
    /// for the current target the filter predicts this step's state without a measurement.
    pub fn frame_lost(&mut self, key: StepKey) -> Option<Estimate> {
        self.enter(key);
        self.counts.frames_lost += 1;
        self.frame = None;
        self.frame_gone = Some(key);
        self.estimator.reset();
        self.ring_at = None;
        match self.target() {
            EstimateTarget::Current => self.settle(key, None),
            EstimateTarget::Next => match self.early_action.take() {
                Some((k, a)) if k == key => self.pair(key, a),
                _ => None,
            },
        }
    }

    /// Applied action `key` is in: it pairs with its frame; for the next target, returns the
    /// estimate of the state it leads to (step + 1) once the frame is in or known lost.
    pub fn action(&mut self, key: StepKey, action: Action) -> Option<Estimate> {
        self.enter(key);
        if self.actions[1].is_some_and(|(k, _)| k == key) {
            return None; // a repeated action: its step is settled already
        }
        self.actions = [self.actions[1], Some((key, action))];
        let frame_here = self.frame.as_ref().is_some_and(|(k, _)| *k == key);
        if frame_here || self.frame_gone == Some(key) {
            self.pair(key, action)
        } else {
            self.early_action = Some((key, action));
            None
        }
    }

    /// Step `key`'s frame (if it is in) pairs with its action: the ring takes the pair, and for
    /// the next target the state after it is settled.
    fn pair(&mut self, key: StepKey, action: Action) -> Option<Estimate> {
        let mut learned = None;
        if let Some((_, features)) = self.frame.take_if(|(k, _)| *k == key) {
            self.ring_follows(key);
            let t = std::time::Instant::now();
            learned = self.estimator.push_encoded(features.0, action);
            self.timing.gru += t.elapsed();
            self.ring_at = Some(key);
        }
        match self.target() {
            // The last step a u64 can name leads nowhere (a wire value, not a real episode).
            EstimateTarget::Next => {
                let next = key.step.checked_add(1)?;
                self.settle(StepKey::new(key.episode, next), learned)
            }
            EstimateTarget::Current => None,
        }
    }

    /// The applied action of step `key`, if it is known.
    fn action_of(&self, key: Option<StepKey>) -> Option<Action> {
        self.actions
            .iter()
            .flatten()
            .find(|(k, _)| Some(*k) == key)
            .map(|(_, a)| *a)
    }

    /// Takes an input for `key`: a new episode forgets everything, a jump is a gap.
    fn enter(&mut self, key: StepKey) {
        let new_episode = match self.at {
            None => true,
            Some(at) => at.episode != key.episode || (key.step == 0 && at != key),
        };
        if new_episode {
            self.reset();
            self.counts.episodes += 1;
            self.filter_at = Some(key);
        } else if let Some(at) = self.at
            && key.step > at.step.saturating_add(1)
        {
            self.gap(at, key);
        }
        self.at = Some(key);
    }

    /// A step inside the episode never completed: the ring restarts.
    fn gap(&mut self, from: StepKey, to: StepKey) {
        self.counts.step_gaps += 1;
        self.refusals.push(Refusal::StepGap { from, to });
        self.estimator.reset();
        self.ring_at = None;
    }

    /// Restarts the ring unless its newest pair is the step before `key`.
    fn ring_follows(&mut self, key: StepKey) {
        if let Some(newest) = self.ring_at
            && Some(newest) != key.previous()
        {
            self.gap(newest, key);
        }
    }

    /// The estimate of state `key` from the learned one: refusal, then the filter step with the
    /// action that led to `key` (it restarts when that action, or its own last step, is not
    /// the step before).
    fn settle(&mut self, key: StepKey, learned: Option<[f64; 4]>) -> Option<Estimate> {
        let learned = learned.filter(|e| {
            let finite = e.iter().all(|v| v.is_finite());
            if !finite {
                self.counts.non_finite += 1;
                self.refusals.push(Refusal::NonFinite(*e));
                self.estimator.reset();
                self.ring_at = None;
            }
            finite
        });
        let led_by = self.action_of(key.previous());
        let estimate = match &mut self.filter {
            None => learned.map(|state| Estimate {
                key,
                state,
                learned,
                covariance: None,
            }),
            Some(f) => {
                let continuous = self.filter_at == key.previous();
                self.filter_at = Some(key);
                match led_by {
                    Some(a) if continuous => {
                        let t = std::time::Instant::now();
                        let stepped = f.step(a, learned).map(|state| Estimate {
                            key,
                            state,
                            learned,
                            covariance: Some(f.covariance()),
                        });
                        self.timing.filter += t.elapsed();
                        stepped
                    }
                    _ => {
                        // Nothing to predict with: start over from the next measurement.
                        f.reset();
                        None
                    }
                }
            }
        };
        self.counts.estimates += estimate.is_some() as u64;
        estimate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::FilterNoise;
    use crate::perception::twin_streams;
    use crate::sim::camera::{FrameMaker, RenderPath};
    use crate::sim::{State, dynamics};
    use crate::vision::FRAME_BYTES;

    fn stream(target: EstimateTarget) -> StreamingEstimator {
        twin_streams(target).0
    }

    /// Frames of the states `actions` lead through from `start` (frame k before action k).
    fn frames(actions: &[Action]) -> Vec<Frame64> {
        let mut maker = FrameMaker::new(RenderPath::Direct64);
        let mut s = State::new(0.1, -0.2, 0.03, 0.1);
        actions
            .iter()
            .map(|&a| {
                let mut f = [0u8; FRAME_BYTES];
                maker.make_into(&s, &mut f);
                s = dynamics::step(s, a);
                f
            })
            .collect()
    }

    fn actions() -> Vec<Action> {
        [1u8, 0, 0, 1, 1, 0, 1, 0]
            .map(|a| Action::from_index(a).unwrap())
            .to_vec()
    }

    #[test]
    fn the_current_target_is_due_at_the_frame_and_keyed_to_its_step() {
        let (acts, fs) = (actions(), frames(&actions()));
        let (mine, mut reference) = twin_streams(EstimateTarget::Current);
        let mut p = Perception::new(mine, None);
        for (k, (f, &a)) in fs.iter().zip(&acts).enumerate() {
            let key = StepKey::new(7, k as u64);
            let got = p.frame(key, f);
            let want = reference.observe(f);
            reference.apply(a);
            assert_eq!(got.map(|e| e.learned.unwrap()), want, "frame {k}");
            assert_eq!(got.map(|e| e.key), want.map(|_| key));
            assert!(p.action(key, a).is_none(), "the action never estimates");
        }
        assert_eq!(p.counts().estimates, acts.len() as u64 - 3);
    }

    #[test]
    fn the_next_target_is_due_when_the_pair_completes_in_either_order() {
        let (acts, fs) = (actions(), frames(&actions()));
        let (mine, mut reference) = twin_streams(EstimateTarget::Next);
        let mut p = Perception::new(mine, None);
        for (k, (f, &a)) in fs.iter().zip(&acts).enumerate() {
            let key = StepKey::new(0, k as u64);
            let want = reference.push(f, a);
            // Even steps: the frame first; odd: the action overtakes it.
            let got = if k % 2 == 0 {
                assert!(p.frame(key, f).is_none());
                p.action(key, a)
            } else {
                assert!(p.action(key, a).is_none());
                p.frame(key, f)
            };
            assert_eq!(got.map(|e| e.learned.unwrap()), want, "step {k}");
            assert_eq!(got.map(|e| e.key.step), want.map(|_| k as u64 + 1));
            assert!(
                p.action(key, a).is_none(),
                "a repeated action settles nothing"
            );
        }
    }

    #[test]
    fn a_new_episode_and_a_jump_restart_the_ring() {
        let (acts, fs) = (actions(), frames(&actions()));
        let mut p = Perception::new(stream(EstimateTarget::Current), None);
        for k in 0..5 {
            p.frame(StepKey::new(0, k), &fs[k as usize]);
            p.action(StepKey::new(0, k), acts[k as usize]);
        }
        // Step 5 skipped: the ring needs 3 new pairs before it estimates again.
        for k in 6..8u64 {
            let e = p.frame(StepKey::new(0, k), &fs[k as usize]);
            assert!(e.is_none(), "step {k} after the gap");
            p.action(StepKey::new(0, k), acts[k as usize]);
        }
        assert_eq!(p.counts().step_gaps, 1);
        let refusals = p.take_refusals();
        assert!(matches!(refusals[..], [Refusal::StepGap { .. }]));
        assert_eq!(
            refusals[0].to_string(),
            "episode 0 jumped from step 4 to 6; ring restarts"
        );
        // A restarted source numbers from step 0 of episode 0 again: a new episode.
        assert!(p.frame(StepKey::new(0, 0), &fs[0]).is_none());
        assert_eq!(p.counts().episodes, 2);
    }

    /// The current target with a filter that trusts its predictions (measurements of sigma 10).
    fn filtered() -> Perception {
        let noise = FilterNoise {
            measurement_std: [10.0; 4],
            ..FilterNoise::default()
        };
        Perception::new(stream(EstimateTarget::Current), Some(Ekf::new(&noise)))
    }

    #[test]
    fn the_filter_predicts_through_a_lost_frame_and_restarts_on_a_lost_action() {
        let (acts, fs) = (actions(), frames(&actions()));
        let mut p = filtered();
        let mut last = None;
        for k in 0..5u64 {
            last = p.frame(StepKey::new(1, k), &fs[k as usize]);
            p.action(StepKey::new(1, k), acts[k as usize]);
        }
        assert!(last.is_some_and(|e| e.learned.is_some() && e.covariance.is_some()));
        let lost = p.frame_lost(StepKey::new(1, 5)).expect("predicted");
        assert_eq!((lost.key.step, lost.learned), (5, None));
        p.action(StepKey::new(1, 5), acts[5]);
        let after = p.frame(StepKey::new(1, 6), &fs[6]).expect("predicted");
        assert!(after.learned.is_none(), "the ring is refilling");
        // Action 6 never arrives: nothing can predict step 7.
        assert!(p.frame(StepKey::new(1, 7), &fs[7]).is_none());
        assert_eq!(p.counts().frames_lost, 1);
    }

    #[test]
    fn a_view_change_restarts_the_ring_and_the_filter_predicts_through_it() {
        let (acts, fs) = (actions(), frames(&actions()));
        let mut p = filtered();
        for k in 0..5u64 {
            p.frame(StepKey::new(2, k), &fs[k as usize]);
            p.action(StepKey::new(2, k), acts[k as usize]);
        }
        p.view_changed();
        // Frames 5..7 refill the ring: each state is the filter's prediction, none learned.
        for k in 5..8u64 {
            let e = p
                .frame(StepKey::new(2, k), &fs[k as usize])
                .expect("predicted");
            assert!(e.learned.is_none(), "step {k}: the ring is refilling");
            p.action(StepKey::new(2, k), acts[k as usize]);
        }
        assert_eq!((p.counts().view_restarts, p.counts().step_gaps), (1, 0));
        // Without a filter the ring is kept: an estimate from mixed frames beats none.
        let mut raw = Perception::new(stream(EstimateTarget::Current), None);
        for k in 0..5u64 {
            raw.frame(StepKey::new(0, k), &fs[k as usize]);
            raw.action(StepKey::new(0, k), acts[k as usize]);
        }
        raw.view_changed();
        assert!(raw.frame(StepKey::new(0, 5), &fs[5]).is_some());
        assert_eq!(raw.counts().view_restarts, 0);
    }

    #[test]
    fn a_non_finite_estimate_is_refused_and_counted() {
        let mut p = Perception::new(stream(EstimateTarget::Current), None);
        assert!(
            p.settle(StepKey::new(0, 3), Some([0.0, f64::NAN, 0.0, 0.0]))
                .is_none()
        );
        assert_eq!(p.counts().non_finite, 1);
        assert_eq!(p.take_refusals()[0].reason(), "non-finite estimate");
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(64))]
            /// Any keys a wire can carry (steps up to u64::MAX, any episode, frames and actions
            /// in any order and repeats), through the ring and the filter: no panic, and a clean
            /// episode afterwards is estimated from its fourth frame on.
            #[test]
            fn garbage_keys_never_panic_or_stall_the_ring(
                events in proptest::collection::vec(
                    (any::<bool>(), any::<u32>(), any::<u64>(), any::<bool>(), 0usize..8),
                    0..40,
                ),
                next_target in any::<bool>(),
            ) {
                let target = if next_target { EstimateTarget::Next } else { EstimateTarget::Current };
                let (acts, fs) = (actions(), frames(&actions()));
                let mut p = Perception::new(stream(target), Some(Ekf::new(&FilterNoise::default())));
                for (is_frame, episode, step, push_right, f) in events {
                    let key = StepKey::new(episode, step);
                    let a = Action::from_index(push_right as u8).unwrap();
                    if is_frame {
                        let _ = p.frame(key, &fs[f]);
                    } else {
                        let _ = p.action(key, a);
                    }
                    let _ = p.take_refusals();
                }
                // A clean episode (an id the garbage is unlikely to have used mid-episode).
                let mut estimated = Vec::new();
                for (k, (f, &a)) in fs.iter().zip(&acts).enumerate() {
                    let key = StepKey::new(u32::MAX - 1, k as u64);
                    estimated.extend(p.frame(key, f).map(|e| e.key.step));
                    estimated.extend(p.action(key, a).map(|e| e.key.step));
                }
                let first = match target {
                    EstimateTarget::Current => 3,
                    EstimateTarget::Next => 4,
                };
                prop_assert_eq!(estimated, (first..first + 5).collect::<Vec<u64>>());
            }
        }
    }
}
