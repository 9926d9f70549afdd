//! Perception-based control of CartPole: the simulator, the image pipeline, the CNN-GRU state
//! estimator, the DQN controller, evaluation, and the ROS 2 nodes around them.
//!
//! Layers, lowest first; a module imports only from layers below it (`docs/ARCHITECTURE.md`,
//! checked by `scripts/import_graph.py --check`):
//! [`atomic_file`] < base ([`metrics`], [`progress`], [`plot`], [`model_io`], [`flag_values`],
//! [`heap`]) <
//! [`vision`] < [`sim`] < [`estimator`], [`filter`] < [`perception`] < [`control`] < [`eval`] <
//! [`ros`] < [`cli`].

pub mod atomic_file;
pub mod cli;
pub mod control;
pub mod estimator;
pub mod eval;
pub mod filter;
pub mod flag_values;
pub mod heap;
pub mod metrics;
pub mod model_io;
pub mod perception;
pub mod plot;
pub mod progress;
pub mod ros;
pub mod sim;
pub mod vision;
