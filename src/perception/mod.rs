//! Perception: frames and applied actions in, state estimates out. [`Perception`] is the one
//! type that decides timing, ring restarts, refusals and the filter step; the offline
//! [`closed_loop`], the estimator node and `cartpole estimate` all go through it, so what is
//! measured offline is what runs on the wire.

pub mod closed_loop;
pub mod core;
pub mod load;

pub use crate::estimator::model::EstimateTarget;
pub use core::{Estimate, Features, Perception, PerceptionCounts, Refusal, StepKey};
pub use load::{filter_for, load, load_estimator, load_filter, shipped_agent_for};
