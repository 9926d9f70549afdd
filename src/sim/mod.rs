//! The simulated world: CartPole-v1 physics, episodes and their protocol, the shaped reward,
//! the renderer and the camera that turns a state into the estimator's frame (with its
//! degradations).

pub mod camera;
pub mod camera_model;
pub mod corruption;
pub mod dynamics;
pub mod env;
pub mod episode;
pub mod policy;
pub mod render;
pub mod reward;
pub mod shutter;

pub use camera_model::{CameraModel, CameraRanges};
pub use dynamics::{Action, State};
pub use env::{CartPoleEnv, MAX_EPISODE_STEPS, ResetRanges, StepOutcome};
pub use policy::Policy;
pub use render::{Backdrop, Renderer, RgbImage};
pub use reward::ShapedReward;
