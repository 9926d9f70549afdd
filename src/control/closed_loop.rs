//! The closed loop that training and evaluation share: the simulator, what the agent observes
//! (the true state, or the streaming estimate from rendered frames), and the paper's 4 random
//! warm-up actions at the start of every episode.
//!
//! Timing depends on the estimator's target. The paper's (`next`): frame k (of state s_k) and the
//! action a_k applied after it give the estimate of s_{k+1}, which is what the agent acts on at
//! step k+1. `current`: after a_k the frame of s_{k+1} is taken and, with the 3 pairs before it,
//! gives the estimate of s_{k+1} itself. Either way the agent at step k+1 acts on an estimate of
//! s_{k+1}, and a filter predicts with a_k and takes that estimate as its measurement.

use rand::Rng;

use crate::estimator::collect::{FrameMaker, RenderPath};
use crate::estimator::model::EstimateTarget;
use crate::estimator::stream::StreamingEstimator;
use crate::eval::corruption::FrameCorruption;
use crate::filter::Ekf;
use crate::sim::{Action, CartPoleEnv, State};
use crate::vision::FRAME_BYTES;

/// Random actions at the start of each episode (fills the estimator's ring of 4).
pub const WARMUP_STEPS: usize = 4;

/// What the agent sees.
pub enum Observer {
    /// The simulator's state.
    TrueState,
    /// The CNN-GRU estimate from rendered frames, optionally degraded and optionally filtered.
    Estimated {
        estimator: Box<StreamingEstimator>,
        frames: Box<FrameMaker>,
        /// The EKF over the estimate (None: the estimate as it is).
        filter: Option<Box<Ekf>>,
        /// Dropped frames and pixel noise (None: a clean camera).
        corruption: Option<Box<FrameCorruption>>,
        /// The last thing observed: what an unfiltered agent keeps acting on while a broken
        /// window refills.
        held: Option<[f64; 4]>,
    },
}

impl Observer {
    pub fn estimated(estimator: StreamingEstimator) -> Self {
        Self::estimated_via(estimator, RenderPath::Direct64)
    }

    /// The estimate from frames made along `path` (e.g. the camera's 600x400 + resize).
    pub fn estimated_via(estimator: StreamingEstimator, path: RenderPath) -> Self {
        Observer::Estimated {
            estimator: Box::new(estimator),
            frames: Box::new(FrameMaker::new(path)),
            filter: None,
            corruption: None,
            held: None,
        }
    }

    /// Adds a filter over the estimate (no effect on `TrueState`).
    pub fn with_filter(mut self, ekf: Option<Ekf>) -> Self {
        if let Observer::Estimated { filter, .. } = &mut self {
            *filter = ekf.map(Box::new);
        }
        self
    }

    /// Degrades the camera (no effect on `TrueState`).
    pub fn with_corruption(mut self, c: Option<FrameCorruption>) -> Self {
        if let Observer::Estimated { corruption, .. } = &mut self {
            *corruption = c.map(Box::new);
        }
        self
    }

    /// Forgets the episode (the estimator's ring, the filter, what was held).
    pub fn reset(&mut self) {
        if let Observer::Estimated {
            estimator,
            filter,
            held,
            ..
        } = self
        {
            estimator.reset();
            if let Some(f) = filter {
                f.reset();
            }
            *held = None;
        }
    }

    /// Whether the estimate comes from the frame taken after the action (the current target).
    fn estimates_after_step(&self) -> bool {
        matches!(self, Observer::Estimated { estimator, .. }
            if estimator.target() == EstimateTarget::Current)
    }

    /// The camera's frame of `state` into `buf`; false when the corruption dropped it.
    fn capture(&mut self, state: &State, buf: &mut [u8]) -> bool {
        let Observer::Estimated {
            frames, corruption, ..
        } = self
        else {
            return false;
        };
        frames.make_into(state, buf);
        corruption.as_mut().is_none_or(|c| c.apply(buf))
    }

    /// The learned estimate before the physics step: for the paper's target, frame k and a_k
    /// give s_{k+1}; for the current target, the held frame k is paired with a_k.
    fn estimate_before_step(
        &mut self,
        state: &State,
        action: Action,
        buf: &mut [u8],
    ) -> Option<[f64; 4]> {
        if self.estimates_after_step() {
            if let Observer::Estimated { estimator, .. } = self {
                estimator.apply(action);
            }
            return None;
        }
        let kept = self.capture(state, buf);
        let Observer::Estimated { estimator, .. } = self else {
            return None;
        };
        if kept {
            let frame: &[u8; FRAME_BYTES] = (&*buf).try_into().expect("64x64x3");
            estimator.push(frame, action)
        } else {
            // A lost frame breaks the window: like the node, start a new one.
            estimator.reset();
            None
        }
    }

    /// For the current target: the frame of `state` (just reached) and its estimate.
    fn estimate_after_step(&mut self, state: &State, buf: &mut [u8]) -> Option<[f64; 4]> {
        if !self.estimates_after_step() {
            return None;
        }
        let kept = self.capture(state, buf);
        let Observer::Estimated { estimator, .. } = self else {
            return None;
        };
        if !kept {
            estimator.reset();
            return None;
        }
        let frame: &[u8; FRAME_BYTES] = (&*buf).try_into().expect("64x64x3");
        estimator.observe(frame)
    }

    /// What the agent observes given the learned estimate (filtered, or held over a gap).
    fn observe(&mut self, action: Action, estimate: Option<[f64; 4]>) -> Option<[f64; 4]> {
        let Observer::Estimated { filter, held, .. } = self else {
            return None;
        };
        let seen = match filter {
            Some(f) => f.step(action, estimate),
            None => estimate.or(*held),
        };
        *held = seen;
        seen
    }

    pub fn name(&self) -> &'static str {
        match self {
            Observer::TrueState => "true",
            Observer::Estimated { .. } => "estimated",
        }
    }
}

/// One step of the loop.
#[derive(Debug, Clone, Copy)]
pub struct LoopStep {
    /// What the agent observes after the action (None only while the estimator's ring fills).
    pub observation: Option<[f64; 4]>,
    /// The learned estimator's own output for this step (None in warm-up or after a lost
    /// frame), before any filter; the true state for `TrueState`.
    pub estimate: Option<[f64; 4]>,
    /// The simulator's state after the action.
    pub state: State,
    pub terminated: bool,
    pub truncated: bool,
}

pub struct ClosedLoop {
    pub env: CartPoleEnv,
    pub observer: Observer,
    frame: Vec<u8>,
}

impl ClosedLoop {
    pub fn new(env: CartPoleEnv, observer: Observer) -> Self {
        Self {
            env,
            observer,
            frame: vec![0; FRAME_BYTES],
        }
    }

    /// Applies `action` to the current state; returns what the agent sees next.
    pub fn step(&mut self, action: Action) -> LoopStep {
        let before = self.env.state();
        let early = self
            .observer
            .estimate_before_step(&before, action, &mut self.frame);
        let out = self.env.step(action);
        let late = self
            .observer
            .estimate_after_step(&out.state, &mut self.frame);
        let raw = early.or(late);
        let observation = self.observer.observe(action, raw);
        let truth = Some(out.state.to_array());
        let is_true = matches!(self.observer, Observer::TrueState);
        LoopStep {
            observation: if is_true { truth } else { observation },
            estimate: if is_true { truth } else { raw },
            state: out.state,
            terminated: out.terminated,
            truncated: out.truncated,
        }
    }

    /// Starts an episode from `start` without stepping: the observer forgets the last one, and
    /// an estimator of the current target takes the first frame.
    pub fn start(&mut self, start: State) {
        self.env.reset_to(start);
        self.observer.reset();
        let _ = self.observer.estimate_after_step(&start, &mut self.frame);
    }

    /// Starts an episode from `start` and plays the random warm-up. Returns the steps taken (the
    /// last one carries the first observation the agent acts on); the episode may already have
    /// ended, in which case the caller starts another.
    pub fn begin_episode(&mut self, start: State) -> Vec<(Action, LoopStep)> {
        self.start(start);
        let mut steps = Vec::with_capacity(WARMUP_STEPS);
        for _ in 0..WARMUP_STEPS {
            let a = Action::from_index(self.env.rng().random_range(0..2)).expect("0 or 1");
            let s = self.step(a);
            steps.push((a, s));
            if s.terminated || s.truncated {
                break;
            }
        }
        steps
    }
}

/// f64 observation to the network's f32 input.
pub fn to_f32(obs: &[f64; 4]) -> [f32; 4] {
    obs.map(|v| v as f32)
}

#[cfg(test)]
mod tests {
    use burn::prelude::Device;

    use super::*;
    use crate::estimator::model::EstimatorConfig;

    /// Two streams over the same random weights: the loop's, and one fed by hand.
    fn estimators(target: EstimateTarget) -> (StreamingEstimator, StreamingEstimator) {
        let device = Device::flex();
        let model = EstimatorConfig::new().init(&device);
        let make = |m| StreamingEstimator::new(m, device.clone()).with_target(target);
        (make(model.clone()), make(model))
    }

    /// After a_k the current target's estimate comes from the frames of s_{k-2}..s_{k+1}, the
    /// last one taken after the physics step, and is the estimate of s_{k+1}.
    #[test]
    fn the_current_target_estimates_the_state_just_reached() {
        let (looped, mut reference) = estimators(EstimateTarget::Current);
        let mut lp = ClosedLoop::new(CartPoleEnv::new(3), Observer::estimated(looped));
        let mut maker = FrameMaker::new(RenderPath::Direct64);
        let mut frame = [0u8; FRAME_BYTES];
        let start = State::new(0.1, 0.0, 0.02, -0.1);
        lp.start(start);
        maker.make_into(&start, &mut frame);
        let mut pending = reference.encode(&frame);
        for (k, a) in [1u8, 0, 0, 1, 1, 0].into_iter().enumerate() {
            let a = Action::from_index(a).unwrap();
            let step = lp.step(a);
            reference.push_encoded(pending, a);
            maker.make_into(&step.state, &mut frame);
            pending = reference.encode(&frame);
            let want = reference.estimate_current(&pending);
            assert_eq!(step.estimate.is_some(), k >= 2, "step {k}");
            assert_eq!(step.estimate, want, "step {k}");
        }
    }

    /// The paper's target: frame k goes in with a_k, before the physics step.
    #[test]
    fn the_next_target_estimates_from_the_frame_before_the_action() {
        let (looped, mut reference) = estimators(EstimateTarget::Next);
        let mut lp = ClosedLoop::new(CartPoleEnv::new(3), Observer::estimated(looped));
        let mut maker = FrameMaker::new(RenderPath::Direct64);
        let mut frame = [0u8; FRAME_BYTES];
        let mut s = State::new(0.1, 0.0, 0.02, -0.1);
        lp.start(s);
        for (k, a) in [1u8, 0, 0, 1, 1, 0].into_iter().enumerate() {
            let a = Action::from_index(a).unwrap();
            maker.make_into(&s, &mut frame);
            let want = reference.push(&frame, a);
            let step = lp.step(a);
            assert_eq!(step.estimate.is_some(), k >= 3, "step {k}");
            assert_eq!(step.estimate, want, "step {k}");
            s = step.state;
        }
    }
}
