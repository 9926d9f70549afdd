//! The paper's state estimator: dataset collection and storage, the CNN-GRU-FCNN model,
//! training, and streaming inference.

pub mod binning;
pub mod collect;
pub mod conv;
pub mod dataset;
pub mod host;
pub mod model;
pub mod npy_header;

pub use binning::Binning;
pub use collect::{CollectConfig, collect};
pub use dataset::{Dataset, WINDOW};
pub mod batch;
pub mod model_dir;
pub mod shards;
pub mod stream;
pub mod train;
