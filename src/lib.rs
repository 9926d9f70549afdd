//! Perception-based control of CartPole: the simulator, the image pipeline, the CNN-GRU state
//! estimator, the DQN controller, evaluation, and the ROS 2 nodes around them.
//!
//! The core is middleware-free and deterministic; the ROS 2 nodes in [`ros`] are thin adapters.

pub mod cli;
pub mod comma_list;
pub mod control;
pub mod estimator;
pub mod eval;
pub mod filter;
pub mod model_io;
pub mod plot;
pub mod ros;
pub mod sim;
pub mod vision;
