//! Evaluation: closed-loop rollouts, validation of checkpoints during training, and the report
//! layer (JSON, tables, PNG plots, CSV) for evaluations and training runs.

pub mod estimator_eval;
pub mod export;
pub mod report;
pub mod rollout;
pub mod training_plots;
pub mod validation;
