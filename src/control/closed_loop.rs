//! The closed loop that training and evaluation share: the simulator, what the agent observes
//! (the true state, or the streaming estimate from rendered frames), and the paper's 4 random
//! warm-up actions at the start of every episode.
//!
//! Timing follows the paper: frame k (of state s_k) and the action a_k applied after it give
//! the estimate of s_{k+1}, which is what the agent acts on at step k+1.

use rand::Rng;

use crate::estimator::collect::{FrameMaker, RenderPath};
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
        let mut raw = None;
        let observation = match &mut self.observer {
            Observer::TrueState => None,
            Observer::Estimated {
                estimator,
                frames,
                filter,
                corruption,
                held,
            } => {
                frames.make_into(&self.env.state(), &mut self.frame);
                let kept = corruption.as_mut().is_none_or(|c| c.apply(&mut self.frame));
                let estimate = if kept {
                    let frame: &[u8; FRAME_BYTES] =
                        self.frame.as_slice().try_into().expect("64x64x3");
                    estimator.push(frame, action)
                } else {
                    // A lost frame breaks the window: like the node, start a new one.
                    estimator.reset();
                    None
                };
                raw = estimate;
                let seen = match filter {
                    Some(f) => f.step(action, estimate),
                    None => estimate.or(*held),
                };
                *held = seen;
                seen
            }
        };
        let out = self.env.step(action);
        LoopStep {
            observation: match self.observer {
                Observer::TrueState => Some(out.state.to_array()),
                Observer::Estimated { .. } => observation,
            },
            estimate: match self.observer {
                Observer::TrueState => Some(out.state.to_array()),
                Observer::Estimated { .. } => raw,
            },
            state: out.state,
            terminated: out.terminated,
            truncated: out.truncated,
        }
    }

    /// Starts an episode from `start` and plays the random warm-up. Returns the steps taken (the
    /// last one carries the first observation the agent acts on); the episode may already have
    /// ended, in which case the caller starts another.
    pub fn begin_episode(&mut self, start: State) -> Vec<(Action, LoopStep)> {
        self.env.reset_to(start);
        self.observer.reset();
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
