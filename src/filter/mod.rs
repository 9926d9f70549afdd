//! Model-based filtering of the learned estimate (the paper's future work): an extended Kalman
//! filter over the known CartPole dynamics and the applied actions, with the CNN-GRU output as
//! the measurement, and its noise model fitted on held-out data.

pub mod ekf;
pub mod fit;
pub mod noise;

pub use ekf::Ekf;
pub use noise::FilterNoise;

/// Which filter runs on the estimate.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum FilterKind {
    /// The learned estimate as it is.
    #[default]
    None,
    /// Extended Kalman filter with the CartPole dynamics.
    Ekf,
}

/// A simple stabilising law that keeps the pole up for the filters' tests.
#[cfg(test)]
pub(crate) fn stabilising_action(s: &crate::sim::State) -> crate::sim::Action {
    if s.theta + 0.3 * s.theta_dot > 0.0 {
        crate::sim::Action::PushRight
    } else {
        crate::sim::Action::PushLeft
    }
}
