//! The estimator as a model directory (see [`crate::model_io`]).

use std::path::{Path, PathBuf};

use anyhow::Result;
use burn::prelude::Device;

use super::model::{Estimator, EstimatorConfig};
use crate::model_io;

pub use model_io::{CONFIG_FILE, WEIGHTS_FILE};

/// The shipped estimator: `models/estimator` (or `$CARTPOLE_MODELS/estimator`).
pub fn shipped_dir() -> PathBuf {
    model_io::shipped_dir("estimator")
}

pub fn load_estimator(path: &Path, device: &Device) -> Result<Estimator> {
    model_io::load_module(path, "estimator", |c: &EstimatorConfig| c.init(device)).map(|(_, m)| m)
}

pub fn save_estimator(model: &Estimator, config: &EstimatorConfig, dir: &Path) -> Result<()> {
    model_io::save_module(model, config, dir)
}
