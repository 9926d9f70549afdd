//! A trained agent on disk (a model directory, see [`crate::model_io`]) and its greedy policy.

use std::path::{Path, PathBuf};

use anyhow::Result;
use burn::prelude::Device;

use super::qnet::{HostMlp, QNet, QNetConfig};
use crate::model_io;
use crate::sim::Action;

/// The shipped agents: `models/dqn_full_state` and `models/dqn_estimated_state`.
pub fn shipped_dir(observation: &str) -> PathBuf {
    model_io::shipped_dir(&format!("dqn_{observation}_state"))
}

pub fn save_agent(model: &QNet, dir: &Path) -> Result<()> {
    model_io::save_module(model, &QNetConfig::new(), dir)
}

/// A saved agent's Q-network on `device`.
pub fn load_net(path: &Path, device: &Device) -> Result<QNet> {
    let (_, net) = model_io::load_module(path, "DQN agent", |c: &QNetConfig| c.init(device))?;
    Ok(net)
}

/// The greedy policy of a saved agent.
pub struct GreedyPolicy {
    mlp: HostMlp,
}

impl GreedyPolicy {
    pub fn load(path: &Path) -> Result<Self> {
        Ok(Self::from_net(&load_net(path, &Device::flex())?))
    }

    pub fn from_net(net: &QNet) -> Self {
        Self { mlp: net.to_host() }
    }

    pub fn act(&self, obs: &[f64; 4]) -> Action {
        Action::from_index(self.mlp.greedy(&obs.map(|v| v as f32))).expect("two actions")
    }

    pub fn q_values(&self, obs: &[f64; 4]) -> Vec<f32> {
        self.mlp.q_values(&obs.map(|v| v as f32))
    }
}
