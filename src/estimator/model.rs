//! The paper's estimator: a CNN encodes each 3x64x64 frame to 128 features, a GRU runs over
//! [features; action] for the 4 steps, and an FCNN maps the last hidden state to the state.
//!
//! | stage | layers |
//! |---|---|
//! | CNN (per frame) | Conv2d(3->16, k3, s2, p1) ReLU, Conv2d(16->32, k3, s2, p1) ReLU, flatten, Linear(8192->128) ReLU |
//! | GRU | GRU(129->128) over 4 steps, last hidden state |
//! | FCNN | Linear(128->64) ReLU, Linear(64->4) |
//!
//! burn's GRU with `reset_after = false` is the paper's cell (Chung et al. 2014): the reset gate
//! multiplies h_{k-1} before the candidate's weight matrix. burn writes the update as
//! h = (1 - z) ⊙ h~ + z ⊙ h where the paper writes h = (1 - z) ⊙ h + z ⊙ h~; the two are the same
//! function family, since 1 - sigmoid(a) = sigmoid(-a) and the gate's weights absorb the sign.
//! Like PyTorch (which the paper used), each gate also has biases.
//!
//! The network predicts the state divided by the state ranges ([`STATE_RANGES`]); [`denormalise`]
//! turns its output back into SI units.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::gru::{Gru, GruConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// The paper's normalisation: widths of [-2.4, 2.4], [-2, 2], [-0.209, 0.209], [-3, 3].
pub use crate::metrics::STATE_RANGES;

/// Which state a window of frames k-3..k (each with the action applied after it) is trained
/// to give.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum EstimateTarget {
    /// The paper's: s_{k+1}, the state the action applied after frame k leads to. In closed
    /// loop the agent acts at step k+1 on what frames up to k showed.
    #[default]
    Next,
    /// s_k, the state the newest frame shows. The action after frame k is not known yet (it is
    /// what the agent is about to pick) and goes in as [`UNKNOWN_ACTION`]; the agent acts at
    /// step k on frame k itself, one frame fresher than the paper's timing.
    Current,
}

/// The action input of a step whose action is not known yet (the two actions are 0 and 1).
pub const UNKNOWN_ACTION: f32 = 0.5;

#[derive(Config, Debug)]
pub struct EstimatorConfig {
    /// Output channels of the two convolutions; absent: the paper's 16 and 32 (model
    /// directories written before the sizes were configurable have no such field).
    pub conv_channels: Option<[usize; 2]>,
    /// CNN feature size per frame.
    #[config(default = 128)]
    pub features: usize,
    /// GRU hidden size.
    #[config(default = 128)]
    pub hidden: usize,
    /// Hidden width of the FCNN head.
    #[config(default = 64)]
    pub head_hidden: usize,
    /// What the network estimates; absent: the paper's [`EstimateTarget::Next`] (model
    /// directories written before the target was configurable have no such field).
    pub target: Option<EstimateTarget>,
}

impl crate::model_io::CheckedConfig for EstimatorConfig {
    fn check(&self) -> Result<(), String> {
        use crate::model_io::check_width;
        if let Some([c1, c2]) = self.conv_channels {
            check_width("conv_channels[0]", c1)?;
            check_width("conv_channels[1]", c2)?;
        }
        check_width("features", self.features)?;
        check_width("hidden", self.hidden)?;
        check_width("head_hidden", self.head_hidden)
    }
}

#[derive(Module, Debug)]
pub struct Estimator {
    conv1: Conv2d,
    conv2: Conv2d,
    fc: Linear,
    gru: Gru,
    head1: Linear,
    head2: Linear,
}

impl EstimatorConfig {
    /// The paper's convolution widths.
    pub const PAPER_CONV_CHANNELS: [usize; 2] = [16, 32];

    pub fn conv_channels(&self) -> [usize; 2] {
        self.conv_channels.unwrap_or(Self::PAPER_CONV_CHANNELS)
    }

    pub fn target(&self) -> EstimateTarget {
        self.target.unwrap_or_default()
    }

    /// This architecture trained for `target`, stored only when it is not the paper's, so that a
    /// config of the paper's target reads as the older ones without the field.
    pub fn for_target(self, target: EstimateTarget) -> Self {
        self.with_target((target != EstimateTarget::Next).then_some(target))
    }

    /// For tests: the paper's architecture and one resized in every layer.
    #[cfg(test)]
    pub(crate) fn test_architectures() -> [Self; 2] {
        [
            Self::new(),
            Self::new()
                .with_conv_channels(Some([8, 24]))
                .with_features(96)
                .with_hidden(80)
                .with_head_hidden(48),
        ]
    }

    pub fn init(&self, device: &Device) -> Estimator {
        let conv = |c_in, c_out| {
            Conv2dConfig::new([c_in, c_out], [3, 3])
                .with_stride([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device)
        };
        let [c1, c2] = self.conv_channels();
        Estimator {
            conv1: conv(3, c1),
            conv2: conv(c1, c2),
            fc: LinearConfig::new(c2 * 16 * 16, self.features).init(device),
            gru: GruConfig::new(self.features + 1, self.hidden, true)
                .with_reset_after(false)
                .init(device),
            head1: LinearConfig::new(self.hidden, self.head_hidden).init(device),
            head2: LinearConfig::new(self.head_hidden, 4).init(device),
        }
    }
}

/// How the CNN's convolutions are computed (same parameters, same function up to float
/// rounding). im2col is the default: on `flex` it measured 1.3x faster per training step and
/// 1.9x faster per streamed frame (`cartpole bench train-step`, `cartpole bench estimator`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
pub enum ConvImpl {
    /// burn's `Conv2d`, NCHW.
    Burn,
    /// im2col + one matmul per layer, NHWC ([`super::conv`]).
    #[default]
    Im2col,
}

impl Estimator {
    /// CNN features of a batch of frames: [N, 3, 64, 64] in [0, 1] -> [N, features].
    pub fn encode(&self, frames: Tensor<4>) -> Tensor<2> {
        self.encode_with(frames, ConvImpl::default())
    }

    /// [`Self::encode`] with the convolutions computed by `conv`.
    pub fn encode_with(&self, frames: Tensor<4>, conv: ConvImpl) -> Tensor<2> {
        let x: Tensor<2> = match conv {
            ConvImpl::Burn => {
                let x = relu(self.conv1.forward(frames));
                relu(self.conv2.forward(x)).flatten(1, 3)
            }
            ConvImpl::Im2col => {
                let x = frames.permute([0, 2, 3, 1]);
                let x = relu(super::conv::conv3x3_s2_nhwc(&self.conv1, x));
                let x = relu(super::conv::conv3x3_s2_nhwc(&self.conv2, x));
                // Back to channel-major before flattening: the linear layer's weights are laid
                // out for burn's NCHW flatten.
                x.permute([0, 3, 1, 2]).flatten(1, 3)
            }
        };
        relu(self.fc.forward(x))
    }

    /// The CNN's layers, for benchmarks that time them one by one.
    pub fn layers(&self) -> (&Conv2d, &Conv2d, &Linear) {
        (&self.conv1, &self.conv2, &self.fc)
    }

    /// The GRU and the FCNN head, for the host inference path ([`super::host`]).
    pub fn recurrent_layers(&self) -> (&Gru, &Linear, &Linear) {
        (&self.gru, &self.head1, &self.head2)
    }

    /// The normalised state from per-step features and actions: [B, T, F] and [B, T] -> [B, 4].
    pub fn from_features(&self, features: Tensor<3>, actions: Tensor<2>) -> Tensor<2> {
        let input = Tensor::cat(vec![features, actions.unsqueeze_dim(2)], 2);
        let [b, t, _] = input.dims();
        let hidden = self.gru.forward(input, None);
        let last: Tensor<2> = hidden.slice([0..b, t - 1..t]).squeeze_dim(1);
        self.head2.forward(relu(self.head1.forward(last)))
    }

    /// Windows of frames and actions to the normalised state after the last action:
    /// [B, T, 3, 64, 64] and [B, T] -> [B, 4].
    pub fn forward(&self, frames: Tensor<5>, actions: Tensor<2>) -> Tensor<2> {
        self.forward_with(frames, actions, ConvImpl::default())
    }

    /// For tests: burn's forward on one window of frames and action inputs, normalised.
    #[cfg(test)]
    pub(crate) fn forward_window(
        &self,
        device: &Device,
        frames: &[crate::vision::Frame64],
        actions: &[f32],
    ) -> [f32; 4] {
        use crate::vision::{FRAME_SIDE, to_chw_f32};
        let mut x = Vec::new();
        frames.iter().for_each(|f| to_chw_f32(f, &mut x));
        let t = frames.len();
        let v = self
            .forward(
                Tensor::from_data(
                    TensorData::new(x, [1, t, 3, FRAME_SIDE, FRAME_SIDE]),
                    device,
                ),
                Tensor::from_data(TensorData::new(actions.to_vec(), [1, t]), device),
            )
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 output");
        [v[0], v[1], v[2], v[3]]
    }

    /// [`Self::forward`] with the convolutions computed by `conv`.
    pub fn forward_with(&self, frames: Tensor<5>, actions: Tensor<2>, conv: ConvImpl) -> Tensor<2> {
        let [b, t, c, h, w] = frames.dims();
        let features = self.encode_with(frames.reshape([b * t, c, h, w]), conv);
        let f = features.dims()[1];
        self.from_features(features.reshape([b, t, f]), actions)
    }
}

/// From the network's normalised output to SI units.
pub fn denormalise(normalised: [f32; 4]) -> [f64; 4] {
    std::array::from_fn(|i| normalised[i] as f64 * STATE_RANGES[i])
}

/// From SI units to the network's targets.
pub fn normalise(state: &[f64; 4]) -> [f32; 4] {
    std::array::from_fn(|i| (state[i] / STATE_RANGES[i]) as f32)
}
