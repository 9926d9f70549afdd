//! Evaluation: the paper's metrics, closed-loop rollouts, reports (JSON + table) and plots.

pub mod corruption;
pub mod estimator_eval;
pub mod export;
pub mod metrics;
pub mod report;
pub mod rollout;
