//! The controller: the Q-network, replay, DQN training, the closed loop it trains and is
//! evaluated in, and the greedy policy on disk.

pub mod closed_loop;
pub mod dqn;
pub mod policy;
pub mod qnet;
pub mod replay;
pub mod validation;
