//! Perception: frames and applied actions in, state estimates out. [`Perception`] is the one
//! type that decides timing, ring restarts, refusals and the filter step; the offline
//! [`closed_loop`], the estimator node and `cartpole estimate` all go through it, so what is
//! measured offline is what runs on the wire.

pub mod calibration;
pub mod closed_loop;
pub mod core;
pub mod frame_geometry;
pub mod load;
pub mod self_calibration;
pub mod wall;

pub use crate::estimator::dataset::WINDOW;
pub use crate::estimator::model::EstimateTarget;
pub use core::{Estimate, Features, Perception, PerceptionCounts, Refusal, StepKey, StepTiming};
pub use load::{filter_for, load, load_estimator, load_filter, shipped_agent_for};

/// For the tests of this layer: two streams over the same random weights, one for the code under
/// test and one fed by hand (burn's seed is process-wide and tests run in parallel, so one model
/// is made and cloned).
#[cfg(test)]
pub(crate) fn twin_streams(
    target: EstimateTarget,
) -> (
    crate::estimator::stream::StreamingEstimator,
    crate::estimator::stream::StreamingEstimator,
) {
    use crate::estimator::stream::StreamingEstimator;
    let device = burn::prelude::Device::flex();
    let model = crate::estimator::model::EstimatorConfig::new().init(&device);
    let stream = StreamingEstimator::new(&model).with_target(target);
    (stream.clone(), stream)
}
