//! The estimator as a model directory (see [`crate::model_io`]).

use std::path::Path;

use anyhow::Result;
use burn::prelude::Device;

use super::model::{Estimator, EstimatorConfig};
use super::stream::StreamingEstimator;
use crate::model_io;

pub use model_io::{CONFIG_FILE, WEIGHTS_FILE};

pub fn load_estimator(path: &Path, device: &Device) -> Result<Estimator> {
    load_estimator_and_config(path, device).map(|(_, m)| m)
}

/// The estimator and the architecture it was saved with.
pub fn load_estimator_and_config(
    path: &Path,
    device: &Device,
) -> Result<(EstimatorConfig, Estimator)> {
    model_io::load_module(path, "estimator", |c: &EstimatorConfig| c.init(device))
}

/// The estimator ready to stream, fed the way its trained target needs.
pub fn load_streaming(path: &Path, device: &Device) -> Result<StreamingEstimator> {
    let (config, model) = load_estimator_and_config(path, device)?;
    Ok(StreamingEstimator::new(&model).with_target(config.target()))
}

pub fn save_estimator(model: &Estimator, config: &EstimatorConfig, dir: &Path) -> Result<()> {
    model_io::save_module(model, config, dir)
}
