//! The CartPole-v1 simulator: physics, episodes, the shaped reward and the renderer.

pub mod dynamics;
pub mod env;
pub mod render;
pub mod reward;

pub use dynamics::{Action, State};
pub use env::{CartPoleEnv, MAX_EPISODE_STEPS, ResetRanges, StepOutcome};
pub use render::{Renderer, RgbImage};
pub use reward::ShapedReward;
