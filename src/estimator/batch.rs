//! Turning dataset windows into network inputs: u8 HWC frames to f32 CHW in [0, 1], actions as
//! floats, targets normalised by the state ranges, for the estimate target the network learns.

use burn::prelude::*;

use super::dataset::{Dataset, WINDOW};
use super::model::{EstimateTarget, UNKNOWN_ACTION, normalise};
use crate::vision::{FRAME_BYTES, FRAME_SIDE, to_chw_f32};

/// A batch on the host, ready to become tensors.
pub struct HostBatch {
    pub len: usize,
    pub frames: Vec<f32>,
    pub actions: Vec<f32>,
    pub targets: Vec<f32>,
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
        for &w in windows {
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
        }
    }

    /// Frames [B, 4, 3, 64, 64], actions [B, 4], normalised targets [B, 4].
    pub fn to_tensors(self, device: &Device) -> (Tensor<5>, Tensor<2>, Tensor<2>) {
        let s = FRAME_SIDE;
        let frames = Tensor::from_data(
            TensorData::new(self.frames, [self.len, WINDOW, 3, s, s]),
            device,
        );
        let actions = Tensor::from_data(TensorData::new(self.actions, [self.len, WINDOW]), device);
        let targets = Tensor::from_data(TensorData::new(self.targets, [self.len, 4]), device);
        (frames, actions, targets)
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
