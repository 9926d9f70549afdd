//! The closed loop that training and evaluation share: the simulator, its camera, and what the
//! agent observes (the true state, or what the perception core makes of the camera's frames),
//! with the episode protocol's random warm-up at the start of every episode.
//!
//! It feeds perception exactly as the wire does, keyed by (episode, step): for the current
//! target, action k goes in before the physics step and frame k+1 after it (its estimate is due
//! then); for the paper's target, frame k and action k go in before the step (the pair gives
//! s_{k+1}). Either way the agent at step k+1 acts on an estimate of s_{k+1}. A frame the
//! degraded camera drops is reported lost, and the filter predicts through it.

use super::core::{Estimate, Perception, StepKey};
use super::self_calibration::CameraFront;
use crate::estimator::model::EstimateTarget;
use crate::estimator::stream::StreamingEstimator;
use crate::filter::Ekf;
use crate::sim::camera::{FrameMaker, RenderPath};
use crate::sim::corruption::FrameCorruption;
pub use crate::sim::episode::LoopStep;
use crate::sim::episode::{WARMUP_STEPS, warmup_action};
use crate::sim::{Action, CartPoleEnv, State};
use crate::vision::{FRAME_BYTES, Frame64};

/// What the agent sees.
pub enum Observer {
    /// The simulator's state.
    TrueState,
    /// The perception core's estimate from the camera's frames, optionally degraded.
    Estimated(Box<CameraObserver>),
}

/// The camera, its degradation, and the perception core behind it.
pub struct CameraObserver {
    perception: Perception,
    frames: FrameMaker,
    /// Dropped frames and pixel noise (None: a clean camera).
    corruption: Option<FrameCorruption>,
    /// The newest observation: an unfiltered agent keeps acting on it while a broken window
    /// refills (a filter predicts instead).
    last_seen: Option<[f64; 4]>,
    episode: u32,
    frame: Frame64,
}

impl Observer {
    pub fn estimated(estimator: StreamingEstimator) -> Self {
        Self::estimated_via(estimator, RenderPath::Direct64)
    }

    /// The estimate from frames made along `path` (e.g. the camera's 600x400 + resize).
    pub fn estimated_via(estimator: StreamingEstimator, path: RenderPath) -> Self {
        Self::perceiving(Perception::new(estimator, None), path)
    }

    /// The given perception core on frames made along `path`.
    pub fn perceiving(perception: Perception, path: RenderPath) -> Self {
        Observer::Estimated(Box::new(CameraObserver {
            perception,
            frames: FrameMaker::new(path),
            corruption: None,
            last_seen: None,
            episode: 0,
            frame: [0; FRAME_BYTES],
        }))
    }

    /// Puts a filter over the estimate (no effect on `TrueState`).
    pub fn with_filter(mut self, ekf: Option<Ekf>) -> Self {
        if let Observer::Estimated(c) = &mut self {
            c.perception.set_filter(ekf);
        }
        self
    }

    /// Looks through another camera than gymnasium's, cutting its frames through a
    /// calibrated window when given one and, with `flatten_wall`, flattening the wall behind
    /// the cart as the estimator node does (no effect on `TrueState`).
    pub fn with_camera(
        mut self,
        camera: Option<crate::sim::CameraModel>,
        window: Option<crate::vision::Window>,
        flatten_wall: bool,
        seed: u64,
    ) -> Self {
        if let Observer::Estimated(c) = &mut self {
            let front = CameraFront::new(None, window, false, flatten_wall);
            c.frames
                .set_camera_front(camera, window, Box::new(front), seed);
        }
        self
    }

    /// Degrades the camera (no effect on `TrueState`).
    pub fn with_corruption(mut self, corruption: Option<FrameCorruption>) -> Self {
        if let Observer::Estimated(c) = &mut self {
            c.corruption = corruption;
        }
        self
    }

    pub fn name(&self) -> &'static str {
        match self {
            Observer::TrueState => "true",
            Observer::Estimated(_) => "estimated",
        }
    }
}

impl CameraObserver {
    fn key(&self, step: u32) -> StepKey {
        StepKey::new(self.episode, u64::from(step))
    }

    /// A new episode from `start`: the current target takes its first frame at once.
    fn start(&mut self, start: &State) {
        self.episode = self.episode.wrapping_add(1);
        self.perception.reset();
        self.last_seen = None;
        if self.perception.target() == EstimateTarget::Current {
            let _ = self.capture(0, start);
        }
    }

    /// The camera's frame of `state` (step `step`) into perception, or its loss.
    fn capture(&mut self, step: u32, state: &State) -> Option<Estimate> {
        self.frames.make_into(state, &mut self.frame);
        if self.frames.take_view_change() {
            self.perception.view_changed();
        }
        let kept = self
            .corruption
            .as_mut()
            .is_none_or(|c| c.apply(&mut self.frame));
        let key = self.key(step);
        if kept {
            self.perception.frame(key, &self.frame)
        } else {
            self.perception.frame_lost(key)
        }
    }

    /// Before the physics step `step` (from `state`, with `action`).
    fn before_step(&mut self, step: u32, state: &State, action: Action) -> Option<Estimate> {
        if self.perception.target() == EstimateTarget::Next {
            self.capture(step, state);
        }
        self.perception.action(self.key(step), action)
    }

    /// After it: the current target's frame of the state reached.
    fn after_step(&mut self, step: u32, reached: &State) -> Option<Estimate> {
        match self.perception.target() {
            EstimateTarget::Current => self.capture(step + 1, reached),
            EstimateTarget::Next => None,
        }
    }

    /// What the agent observes given perception's estimate (held over a gap without a filter).
    fn observe(&mut self, estimate: Option<Estimate>) -> Option<[f64; 4]> {
        let seen = match estimate {
            Some(e) => Some(e.state),
            None if self.perception.has_filter() => None,
            None => self.last_seen,
        };
        self.last_seen = seen;
        seen
    }
}

pub struct ClosedLoop {
    pub env: CartPoleEnv,
    pub observer: Observer,
}

impl ClosedLoop {
    pub fn new(env: CartPoleEnv, observer: Observer) -> Self {
        Self { env, observer }
    }

    /// Applies `action` to the current state; returns what the agent sees next.
    pub fn step(&mut self, action: Action) -> LoopStep {
        let before = self.env.state();
        let k = self.env.steps();
        let Observer::Estimated(camera) = &mut self.observer else {
            let out = self.env.step(action);
            let truth = Some(out.state.to_array());
            return LoopStep {
                observation: truth,
                estimate: truth,
                state: out.state,
                terminated: out.terminated,
                truncated: out.truncated,
            };
        };
        let early = camera.before_step(k, &before, action);
        let out = self.env.step(action);
        let late = camera.after_step(k, &out.state);
        let estimate = early.or(late);
        LoopStep {
            observation: camera.observe(estimate),
            estimate: estimate.and_then(|e| e.learned),
            state: out.state,
            terminated: out.terminated,
            truncated: out.truncated,
        }
    }

    /// Starts an episode from `start` without stepping: the observer forgets the last one, and
    /// an estimator of the current target takes the first frame.
    pub fn start(&mut self, start: State) {
        self.env.reset_to(start);
        if let Observer::Estimated(c) = &mut self.observer {
            c.start(&start);
        }
    }

    /// Starts an episode from `start` and plays the random warm-up. Returns the steps taken (the
    /// last one carries the first observation the agent acts on); the episode may already have
    /// ended, in which case the caller starts another.
    pub fn begin_episode(&mut self, start: State) -> Vec<(Action, LoopStep)> {
        self.start(start);
        let mut steps = Vec::with_capacity(WARMUP_STEPS);
        for _ in 0..WARMUP_STEPS {
            let a = warmup_action(self.env.rng());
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
    use super::*;
    use crate::perception::twin_streams;

    /// After a_k the current target's estimate comes from the frames of s_{k-2}..s_{k+1}, the
    /// last one taken after the physics step, and is the estimate of s_{k+1}.
    #[test]
    fn the_current_target_estimates_the_state_just_reached() {
        let (looped, mut reference) = twin_streams(EstimateTarget::Current);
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
        let (looped, mut reference) = twin_streams(EstimateTarget::Next);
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
