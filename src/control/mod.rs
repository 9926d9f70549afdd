//! The controller: the Q-network, replay, DQN training (in perception's closed loop), the
//! checkpoint hook training calls, and the greedy policy on disk.

pub mod checkpoint;
pub mod dqn;
pub mod dqn_checkpoint;
pub mod policy;
pub mod qnet;
pub mod replay;
