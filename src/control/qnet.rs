//! The Q-network: stable-baselines3's default DQN MLP, 4 -> 64 -> 64 -> 2 with ReLU.

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

#[derive(Config, Debug)]
pub struct QNetConfig {
    #[config(default = 4)]
    pub observation: usize,
    #[config(default = 64)]
    pub hidden: usize,
    #[config(default = 2)]
    pub actions: usize,
}

impl crate::model_io::CheckedConfig for QNetConfig {
    fn check(&self) -> Result<(), String> {
        // The loop has one CartPole: its 4 state values in, its 2 pushes out.
        if self.observation != 4 {
            return Err(format!(
                "observation = {} (CartPole has 4 state values)",
                self.observation
            ));
        }
        if self.actions != 2 {
            return Err(format!(
                "actions = {} (CartPole has 2: push left, push right)",
                self.actions
            ));
        }
        crate::model_io::check_width("hidden", self.hidden)
    }
}

#[derive(Module, Debug)]
pub struct QNet {
    l1: Linear,
    l2: Linear,
    out: Linear,
}

impl QNetConfig {
    pub fn init(&self, device: &Device) -> QNet {
        QNet {
            l1: LinearConfig::new(self.observation, self.hidden).init(device),
            l2: LinearConfig::new(self.hidden, self.hidden).init(device),
            out: LinearConfig::new(self.hidden, self.actions).init(device),
        }
    }
}

impl QNet {
    /// Q values: [B, 4] -> [B, 2].
    pub fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        self.out
            .forward(relu(self.l2.forward(relu(self.l1.forward(obs)))))
    }

    /// A plain-Rust copy of the weights for acting one observation at a time, which is far
    /// cheaper than a tensor round trip per environment step.
    pub fn to_host(&self) -> HostMlp {
        let layer = |l: &Linear| {
            let w = l
                .weight
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .expect("f32 weights");
            let b = l
                .bias
                .as_ref()
                .map(|b| b.val().into_data().try_to_vec::<f32>().expect("f32 bias"));
            let [d_in, d_out] = l.weight.val().dims();
            HostLinear {
                w,
                b: b.unwrap_or_else(|| vec![0.0; d_out]),
                d_in,
                d_out,
            }
        };
        HostMlp {
            layers: vec![layer(&self.l1), layer(&self.l2), layer(&self.out)],
        }
    }
}

/// One dense layer, weights row-major [d_in, d_out] as burn stores them.
#[derive(Debug, Clone)]
struct HostLinear {
    w: Vec<f32>,
    b: Vec<f32>,
    d_in: usize,
    d_out: usize,
}

/// The Q-network evaluated on the CPU without tensors.
#[derive(Debug, Clone)]
pub struct HostMlp {
    layers: Vec<HostLinear>,
}

impl HostMlp {
    pub fn q_values(&self, obs: &[f32; 4]) -> Vec<f32> {
        let mut x = obs.to_vec();
        for (i, l) in self.layers.iter().enumerate() {
            let mut y = l.b.clone();
            for (k, &xk) in x.iter().enumerate().take(l.d_in) {
                let row = &l.w[k * l.d_out..(k + 1) * l.d_out];
                for (yj, &wkj) in y.iter_mut().zip(row) {
                    *yj += xk * wkj;
                }
            }
            if i + 1 < self.layers.len() {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            x = y;
        }
        x
    }

    /// The greedy action (ties go to the lower index, like argmax).
    pub fn greedy(&self, obs: &[f32; 4]) -> u8 {
        argmax(&self.q_values(obs))
    }

    /// The same network with `delta` added to its output biases: Q-values shifted by `delta`.
    #[cfg(test)]
    pub(crate) fn with_output_shift(&self, delta: &[f32]) -> HostMlp {
        let mut shifted = self.clone();
        let out = shifted.layers.last_mut().expect("an output layer");
        out.b.iter_mut().zip(delta).for_each(|(b, d)| *b += d);
        shifted
    }
}

/// The index of the largest Q-value (ties go to the lower index, like argmax).
pub fn argmax(q: &[f32]) -> u8 {
    let mut best = 0;
    for (i, &v) in q.iter().enumerate() {
        if v > q[best] {
            best = i;
        }
    }
    best as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_copy_matches_the_tensor_forward() {
        let device = Device::flex();
        let net = QNetConfig::new().init(&device);
        let host = net.to_host();
        let obs = [[0.1f32, -0.5, 0.03, 1.2], [-2.0, 1.0, -0.2, -3.0]];
        let input = Tensor::<2>::from_data(TensorData::new(obs.concat(), [2, 4]), &device);
        let q = net.forward(input).into_data().try_to_vec::<f32>().unwrap();
        for (i, o) in obs.iter().enumerate() {
            let h = host.q_values(o);
            for a in 0..2 {
                assert!((h[a] - q[i * 2 + a]).abs() < 1e-5, "{h:?} vs {q:?}");
            }
        }
    }
}
