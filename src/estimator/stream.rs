//! Streaming inference: a ring of the last (encoded frame, applied action) pairs. Each new frame
//! goes through the CNN once; its encoding is reused by the next three windows. The network runs
//! on the host path ([`super::host`]), one frame at a time on the calling thread.
//!
//! How the ring is fed depends on what the network estimates ([`EstimateTarget`]):
//! - `next` (the paper's): frame k and the action applied after it complete a window, which
//!   gives s_{k+1} ([`StreamingEstimator::push`]);
//! - `current`: the 3 pairs before frame k and frame k itself give s_k at once, before the
//!   action after it is picked ([`StreamingEstimator::observe`], which holds the frame); the
//!   pair goes in when that action is known ([`StreamingEstimator::apply`]). A node that pairs
//!   frames and actions itself uses [`StreamingEstimator::estimate_current`] and
//!   [`StreamingEstimator::push_encoded`].

use std::collections::VecDeque;

use super::dataset::WINDOW;
use super::host::{EncodedFrame, HostEstimator};
use super::model::{EstimateTarget, Estimator, UNKNOWN_ACTION, denormalise};
use crate::sim::Action;
use crate::vision::Frame64;

#[derive(Clone)]
pub struct StreamingEstimator {
    model: HostEstimator,
    target: EstimateTarget,
    ring: VecDeque<(EncodedFrame, f32)>,
    /// Current target: the encoding of the frame `observe` took, until `apply` pairs it.
    awaiting_action: Option<EncodedFrame>,
}

impl StreamingEstimator {
    /// Streams `model`'s function (its weights are copied into the host path's layout). It
    /// estimates the paper's target unless [`Self::with_target`] says otherwise.
    pub fn new(model: &Estimator) -> Self {
        Self {
            model: HostEstimator::new(model),
            target: EstimateTarget::Next,
            ring: VecDeque::with_capacity(WINDOW + 1),
            awaiting_action: None,
        }
    }

    /// The target the model was trained on (from its config).
    pub fn with_target(mut self, target: EstimateTarget) -> Self {
        self.target = target;
        self
    }

    pub fn target(&self) -> EstimateTarget {
        self.target
    }

    /// Forgets the ring and any held frame (a new episode, or a broken window).
    pub fn reset(&mut self) {
        self.ring.clear();
        self.awaiting_action = None;
    }

    /// Pairs in the ring (at most 4; at most 3 for the current target).
    pub fn len(&self) -> usize {
        self.ring.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }

    /// Pairs a window needs besides the frame being estimated.
    fn pairs_needed(&self) -> usize {
        match self.target {
            EstimateTarget::Next => WINDOW,
            EstimateTarget::Current => WINDOW - 1,
        }
    }

    /// Adds frame k with the action applied right after it; for the next target, once the ring
    /// holds 4 pairs, returns the estimate of the state that action leads to, s_{k+1}, in SI
    /// units (the current target returns None: see [`Self::estimate_current`]).
    pub fn push(&mut self, frame: &Frame64, action: Action) -> Option<[f64; 4]> {
        let encoded = self.encode(frame);
        self.push_encoded(encoded, action)
    }

    /// The CNN's encoding of one frame. Split from `push_encoded` so a node can run the CNN as
    /// soon as a frame arrives, before the action applied after it is known.
    pub fn encode(&mut self, frame: &Frame64) -> EncodedFrame {
        self.model.encode(frame)
    }

    /// `push` with the frame's encoding from `encode`.
    pub fn push_encoded(&mut self, encoded: EncodedFrame, action: Action) -> Option<[f64; 4]> {
        if self.ring.len() == self.pairs_needed() {
            self.ring.pop_front();
        }
        self.ring.push_back((encoded, action.index() as f32));
        match self.target {
            EstimateTarget::Next if self.ring.len() == WINDOW => Some(self.run(None)),
            _ => None,
        }
    }

    /// For the current target: the estimate of the state frame k shows, from its encoding and
    /// the 3 pairs before it (None until the ring holds them, and always for the next target).
    pub fn estimate_current(&mut self, encoded: &EncodedFrame) -> Option<[f64; 4]> {
        (self.target == EstimateTarget::Current && self.ring.len() == WINDOW - 1)
            .then(|| self.run(Some(encoded)))
    }

    /// For the current target: frame k's estimate of its own state (None until the ring holds
    /// the 3 pairs before it); the frame is held until [`Self::apply`] pairs it.
    pub fn observe(&mut self, frame: &Frame64) -> Option<[f64; 4]> {
        let encoded = self.encode(frame);
        let estimate = self.estimate_current(&encoded);
        self.awaiting_action = Some(encoded);
        estimate
    }

    /// Pairs the frame [`Self::observe`] holds with the action applied after it (nothing
    /// happens if none is held).
    pub fn apply(&mut self, action: Action) {
        if let Some(encoded) = self.awaiting_action.take() {
            self.push_encoded(encoded, action);
        }
    }

    /// Whether [`Self::observe`] holds a frame not yet paired.
    pub fn holds_frame(&self) -> bool {
        self.awaiting_action.is_some()
    }

    /// The network over the ring, and `newest` with its action unknown if given.
    fn run(&self, newest: Option<&EncodedFrame>) -> [f64; 4] {
        let steps = self
            .ring
            .iter()
            .map(|(f, a)| (f, *a))
            .chain(newest.map(|f| (f, UNKNOWN_ACTION)));
        denormalise(self.model.estimate(steps))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::model::{EstimateTarget, EstimatorConfig};
    use crate::sim::camera::{FrameMaker, RenderPath};
    use crate::sim::{State, dynamics};
    use crate::vision::FRAME_BYTES;
    use burn::prelude::*;

    /// Frames of the states `actions` lead through from `start` (frame k before action k).
    fn episode_frames(start: State, actions: &[u8]) -> Vec<Frame64> {
        let mut maker = FrameMaker::new(RenderPath::Direct64);
        let mut s = start;
        actions
            .iter()
            .map(|&a| {
                let mut f = [0u8; FRAME_BYTES];
                maker.make_into(&s, &mut f);
                s = dynamics::step(s, Action::from_index(a).unwrap());
                f
            })
            .collect()
    }

    /// The batch forward on one window, in SI units.
    fn batch_estimate(
        model: &Estimator,
        device: &Device,
        frames: &[Frame64],
        acts: Vec<f32>,
    ) -> [f64; 4] {
        denormalise(model.forward_window(device, frames, &acts))
    }

    fn assert_close(got: [f64; 4], want: [f64; 4], what: &str) {
        for d in 0..4 {
            assert!(
                (got[d] - want[d]).abs() <= 1e-5 * (1.0 + want[d].abs()),
                "{what} dim {d}: {got:?} vs {want:?}"
            );
        }
    }

    #[test]
    fn streaming_gives_the_batch_forward_on_every_window() {
        let device = Device::flex();
        device.seed(3);
        let model = EstimatorConfig::new().init(&device);
        let actions = [1u8, 0, 0, 1, 1, 0, 1];
        let frames = episode_frames(State::new(0.3, -0.4, 0.05, 0.2), &actions);
        let mut stream = StreamingEstimator::new(&model);
        let streamed: Vec<Option<[f64; 4]>> = frames
            .iter()
            .zip(actions)
            .map(|(f, a)| stream.push(f, Action::from_index(a).unwrap()))
            .collect();
        assert!(streamed[..3].iter().all(Option::is_none));
        for k in 3..actions.len() {
            let acts = actions[k - 3..=k].iter().map(|&a| a as f32).collect();
            let batch = batch_estimate(&model, &device, &frames[k - 3..=k], acts);
            assert_close(streamed[k].unwrap(), batch, &format!("window {k}"));
        }
        stream.reset();
        assert!(stream.is_empty());
        assert!(stream.push(&frames[0], Action::PushLeft).is_none());
    }

    #[test]
    fn the_current_target_estimates_each_frame_from_the_three_pairs_before_it() {
        let device = Device::flex();
        device.seed(4);
        let model = EstimatorConfig::new().init(&device);
        let actions = [0u8, 1, 1, 0, 1, 0];
        let frames = episode_frames(State::new(-0.2, 0.3, -0.04, 0.1), &actions);
        let mut stream = StreamingEstimator::new(&model).with_target(EstimateTarget::Current);
        for (k, (f, &a)) in frames.iter().zip(&actions).enumerate() {
            let features = stream.encode(f);
            let got = stream.estimate_current(&features);
            assert_eq!(got.is_some(), k >= 3, "frame {k}");
            if let Some(got) = got {
                let mut acts: Vec<f32> = actions[k - 3..k].iter().map(|&a| a as f32).collect();
                acts.push(UNKNOWN_ACTION);
                let batch = batch_estimate(&model, &device, &frames[k - 3..=k], acts);
                assert_close(got, batch, &format!("frame {k}"));
            }
            // Pairing the frame with its action never estimates by itself.
            assert!(
                stream
                    .push_encoded(features, Action::from_index(a).unwrap())
                    .is_none()
            );
            assert!(stream.len() < WINDOW);
        }
    }
}
