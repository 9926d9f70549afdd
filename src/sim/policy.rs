//! What acts in the world: anything that maps an observed state to an action (a trained agent,
//! a hand-written law). Collection and rollouts take this, not a particular agent.

use super::Action;

pub trait Policy {
    fn act(&self, observation: &[f64; 4]) -> Action;
}
