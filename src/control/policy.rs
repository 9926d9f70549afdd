//! A trained agent on disk (a model directory, see [`crate::model_io`]) and its greedy policy.

use std::path::Path;

use anyhow::Result;
use burn::prelude::Device;

use super::qnet::{HostMlp, QNet, QNetConfig, argmax};
use crate::model_io;
use crate::sim::Action;

pub fn save_agent(model: &QNet, dir: &Path) -> Result<()> {
    model_io::save_module(model, &QNetConfig::new(), dir)
}

/// A saved agent's Q-network on `device`.
pub fn load_net(path: &Path, device: &Device) -> Result<QNet> {
    let (_, net) = model_io::load_module(path, "DQN agent", |c: &QNetConfig| c.init(device))?;
    Ok(net)
}

/// The greedy policy of a saved agent, or of several averaged (an ensemble).
pub struct GreedyPolicy {
    members: Vec<HostMlp>,
}

impl GreedyPolicy {
    pub fn load(path: &Path) -> Result<Self> {
        Ok(Self::from_net(&load_net(path, &Device::flex())?))
    }

    pub fn from_net(net: &QNet) -> Self {
        Self {
            members: vec![net.to_host()],
        }
    }

    /// The policy greedy on the mean of the members' Q-values (`examples/ensemble_probe.rs`
    /// measures it; no shipped agent is one). Panics without members.
    pub fn ensemble(members: Vec<GreedyPolicy>) -> Self {
        assert!(!members.is_empty(), "an ensemble needs at least one member");
        Self {
            members: members.into_iter().flat_map(|p| p.members).collect(),
        }
    }

    pub fn act(&self, obs: &[f64; 4]) -> Action {
        Action::from_index(argmax(&self.q_values(obs))).expect("two actions")
    }

    pub fn q_values(&self, obs: &[f64; 4]) -> Vec<f32> {
        let obs = obs.map(|v| v as f32);
        let mut sum = self.members[0].q_values(&obs);
        for m in &self.members[1..] {
            for (s, q) in sum.iter_mut().zip(m.q_values(&obs)) {
                *s += q;
            }
        }
        let n = self.members.len() as f32;
        sum.iter_mut().for_each(|s| *s /= n);
        sum
    }
}

impl crate::sim::Policy for GreedyPolicy {
    fn act(&self, observation: &[f64; 4]) -> Action {
        GreedyPolicy::act(self, observation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::qnet::QNetConfig;

    #[test]
    fn an_ensemble_acts_on_the_mean_of_its_members_q_values() {
        // One random network and a copy with its second Q-value shifted, so that the two disagree
        // by construction (the backend's seed is global and other tests may reseed it
        // concurrently, so two seeded inits can come out the same).
        let a = QNetConfig::new().init(&Device::flex()).to_host();
        let observations: Vec<[f64; 4]> = (0..200)
            .map(|k| {
                let t = k as f64 / 200.0;
                [
                    20.0 * t - 10.0,
                    10.0 * (7.0 * t).sin(),
                    5.0 * (3.0 * t).cos(),
                    20.0 - 40.0 * t,
                ]
            })
            .collect();
        let margin = |o: &[f64; 4]| {
            let q = a.q_values(&o.map(|v| v as f32));
            q[1] - q[0]
        };
        // Flip a's preference where it is strongest: there the shifted copy prefers the other action.
        let widest = observations
            .iter()
            .map(margin)
            .max_by(|x, y| x.abs().total_cmp(&y.abs()))
            .unwrap();
        let shift = -widest - 0.5 * widest.signum();
        let b = a.with_output_shift(&[0.0, shift]);
        let ens = GreedyPolicy::ensemble(vec![
            GreedyPolicy {
                members: vec![a.clone()],
            },
            GreedyPolicy {
                members: vec![b.clone()],
            },
        ]);
        let mut disagreements = 0;
        for obs in &observations {
            let o32 = obs.map(|v| v as f32);
            let (qa, qb, q) = (a.q_values(&o32), b.q_values(&o32), ens.q_values(obs));
            for i in 0..2 {
                assert!((q[i] - (qa[i] + qb[i]) / 2.0).abs() < 1e-5);
            }
            let want = if q[1] > q[0] {
                Action::PushRight
            } else {
                Action::PushLeft
            };
            assert_eq!(ens.act(obs), want);
            disagreements += usize::from(a.greedy(&o32) != b.greedy(&o32));
        }
        // The members must disagree somewhere for the mean to be tested.
        assert!(disagreements > 0);
    }
}
