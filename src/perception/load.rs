//! Building perception from model files: the streaming estimator on the CPU inference device,
//! and the EKF with its noise model (by default `filter.json` beside the estimator).

use std::path::Path;

use anyhow::Result;
use burn::prelude::Device;

use super::core::Perception;
use crate::estimator::stream::StreamingEstimator;
use crate::filter::{Ekf, FilterKind};
use crate::model_io::{Shipped, resolve_filter_noise};

/// The estimator in `dir`, ready to stream (fed the way its trained target needs).
pub fn load_estimator(dir: &Path) -> Result<StreamingEstimator> {
    crate::estimator::model_dir::load_streaming(dir, &Device::flex())
}

/// The filter `kind` asks for (None for `none`), with the noise model at `noise` or the one
/// beside the estimator in `estimator_dir`.
pub fn load_filter(
    kind: FilterKind,
    noise: Option<&Path>,
    estimator_dir: &Path,
) -> Result<Option<Ekf>> {
    match kind {
        FilterKind::None => Ok(None),
        FilterKind::Ekf => {
            let path = resolve_filter_noise(noise, estimator_dir);
            Ok(Some(Ekf::new(&crate::filter::noise::load(&path)?)))
        }
    }
}

/// The perception core from the estimator in `estimator_dir` and the filter `kind` asks for.
/// The estimator is read first, so a broken model directory is reported as such.
pub fn load(estimator_dir: &Path, kind: FilterKind, noise: Option<&Path>) -> Result<Perception> {
    let estimator = load_estimator(estimator_dir)?;
    let filter = load_filter(kind, noise, estimator_dir)?;
    Ok(Perception::new(estimator, filter))
}

/// The shipped agent that acts on what `filter` puts out: the one trained on the EKF-filtered
/// estimate (the default loop), or the one trained on the raw estimate (the paper's).
pub fn shipped_agent_for(filter: FilterKind) -> Shipped {
    match filter {
        FilterKind::Ekf => Shipped::FilteredStateAgent,
        FilterKind::None => Shipped::EstimatedStateAgent,
    }
}

/// The filter a node or loop runs: `none` under `--paper` (the paper's configuration: the raw
/// estimate), else the one asked for.
pub fn filter_for(paper: bool, asked: FilterKind) -> FilterKind {
    if paper { FilterKind::None } else { asked }
}
