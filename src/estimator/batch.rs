//! Turning dataset windows into network inputs: u8 HWC frames to f32 CHW in [0, 1], actions as
//! floats, targets normalised by the state ranges, for the estimate target the network learns.

use burn::prelude::*;

use super::dataset::{Dataset, WINDOW};
use super::model::{EstimateTarget, UNKNOWN_ACTION, normalise};
use crate::vision::{FRAME_BYTES, FRAME_SIDE, to_chw_f32};

/// A batch on the host, ready to become tensors.
#[derive(Clone, Debug)]
pub struct HostBatch {
    pub len: usize,
    pub frames: Vec<f32>,
    pub actions: Vec<f32>,
    pub targets: Vec<f32>,
    /// Per window, whether its x and x_dot carry loss ([`Dataset::track_calibrated`]).
    pub track_calibrated: Vec<bool>,
}

/// A batch as tensors: frames [B, 4, 3, 64, 64], actions [B, 4], normalised targets [B, 4], and
/// the loss weight of each target [B, 4] where some window's x and x_dot carry none.
pub struct Batch {
    pub frames: Tensor<5>,
    pub actions: Tensor<2>,
    pub targets: Tensor<2>,
    pub weights: Option<Tensor<2>>,
}

/// The loss weight of each of a window's four targets: a window whose track is not calibrated
/// ([`Dataset::track_calibrated`]) gives its x and x_dot none.
pub fn loss_weights(track_calibrated: bool) -> [f32; 4] {
    if track_calibrated {
        [1.0; 4]
    } else {
        [0.0, 0.0, 1.0, 1.0]
    }
}

/// Mean squared error over the targets that carry loss (all of them without `weights`).
pub fn masked_mse(pred: Tensor<2>, targets: Tensor<2>, weights: Option<Tensor<2>>) -> Tensor<1> {
    let sq = (pred - targets).powi_scalar(2);
    match weights {
        None => sq.mean(),
        Some(w) => {
            let count = w.clone().sum();
            (sq * w).sum() / count
        }
    }
}

/// Window `w`'s action inputs and the state they should give, for a network estimating `target`.
pub fn window_example(ds: &Dataset, w: usize, target: EstimateTarget) -> ([f32; WINDOW], [f64; 4]) {
    let mut actions = ds.actions[w].map(f32::from);
    match target {
        EstimateTarget::Next => (actions, ds.targets[w]),
        EstimateTarget::Current => {
            actions[WINDOW - 1] = UNKNOWN_ACTION;
            let newest = ds.window_start[w] as usize + WINDOW - 1;
            (actions, ds.frame_states[newest])
        }
    }
}

impl HostBatch {
    pub fn from_windows(ds: &Dataset, windows: &[usize], target: EstimateTarget) -> Self {
        let mut frames = Vec::with_capacity(windows.len() * WINDOW * FRAME_BYTES);
        let mut actions = Vec::with_capacity(windows.len() * WINDOW);
        let mut targets = Vec::with_capacity(windows.len() * 4);
        let mut track_calibrated = Vec::with_capacity(windows.len());
        for &w in windows {
            track_calibrated.push(ds.track_calibrated[w]);
            for f in ds.window_frames(w) {
                to_chw_f32(f, &mut frames);
            }
            let (acts, state) = window_example(ds, w, target);
            actions.extend(acts);
            targets.extend(normalise(&state));
        }
        Self {
            len: windows.len(),
            frames,
            actions,
            targets,
            track_calibrated,
        }
    }

    pub fn to_tensors(self, device: &Device) -> Batch {
        let s = FRAME_SIDE;
        let frames = Tensor::from_data(
            TensorData::new(self.frames, [self.len, WINDOW, 3, s, s]),
            device,
        );
        let actions = Tensor::from_data(TensorData::new(self.actions, [self.len, WINDOW]), device);
        let targets = Tensor::from_data(TensorData::new(self.targets, [self.len, 4]), device);
        // Every window calibrated (our camera's datasets): the plain mean, as always.
        let weights = (!self.track_calibrated.iter().all(|&c| c)).then(|| {
            let w: Vec<f32> = self
                .track_calibrated
                .iter()
                .flat_map(|&c| loss_weights(c))
                .collect();
            Tensor::from_data(TensorData::new(w, [self.len, 4]), device)
        });
        Batch {
            frames,
            actions,
            targets,
            weights,
        }
    }
}

/// Rows of a [B, 4] tensor as arrays.
pub fn rows4(t: Tensor<2>) -> Vec<[f32; 4]> {
    let data = t.into_data();
    let v = data.as_slice::<f32>().expect("f32 tensor");
    v.chunks_exact(4)
        .map(|r| [r[0], r[1], r[2], r[3]])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masked_targets_carry_no_loss() {
        let device = Device::flex();
        let t = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [2, 4]), &device);
        let pred = t(vec![1.0, 1.0, 1.0, 1.0, 9.0, 9.0, 2.0, 3.0]);
        let targets = t(vec![0.0; 8]);
        // Window 2's x and x_dot are unknown: only its theta and theta_dot count.
        let weights = t(vec![1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0]);
        let masked: f32 = masked_mse(pred.clone(), targets.clone(), Some(weights)).into_scalar();
        assert!((masked - (4.0 + 4.0 + 9.0) / 6.0).abs() < 1e-6, "{masked}");
        let plain: f32 = masked_mse(pred, targets, None).into_scalar();
        assert!(
            (plain - (4.0 + 81.0 * 2.0 + 4.0 + 9.0) / 8.0).abs() < 1e-5,
            "{plain}"
        );
    }
}
