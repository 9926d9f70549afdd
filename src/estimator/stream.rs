//! Streaming inference: a ring of the last 4 (CNN features, applied action). Each new frame goes
//! through the CNN once; its features are reused by the next three windows.

use std::collections::VecDeque;

use burn::prelude::*;

use super::dataset::WINDOW;
use super::model::{Estimator, denormalise};
use crate::sim::Action;
use crate::vision::{FRAME_BYTES, FRAME_SIDE, Frame64, to_chw_f32};

pub struct StreamingEstimator {
    model: Estimator,
    device: Device,
    ring: VecDeque<(Tensor<2>, f32)>,
    scratch: Vec<f32>,
}

impl StreamingEstimator {
    /// `model` must live on `device` (an inference device, without autodiff).
    pub fn new(model: Estimator, device: Device) -> Self {
        Self {
            model,
            device,
            ring: VecDeque::with_capacity(WINDOW + 1),
            scratch: Vec::with_capacity(FRAME_BYTES),
        }
    }

    /// Forgets the ring (a new episode).
    pub fn reset(&mut self) {
        self.ring.clear();
    }

    /// Entries in the ring (at most 4).
    pub fn len(&self) -> usize {
        self.ring.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }

    /// Adds frame k with the action applied right after it; once the ring holds 4 entries,
    /// returns the estimate of the state that action leads to, s_{k+1}, in SI units.
    pub fn push(&mut self, frame: &Frame64, action: Action) -> Option<[f64; 4]> {
        let features = self.encode(frame);
        self.push_encoded(features, action)
    }

    /// The CNN features of one frame. Split from `push_encoded` so a node can run the CNN as soon
    /// as a frame arrives, before the action applied after it is known.
    pub fn encode(&mut self, frame: &Frame64) -> Tensor<2> {
        self.scratch.clear();
        to_chw_f32(frame, &mut self.scratch);
        let input = Tensor::<4>::from_data(
            TensorData::new(self.scratch.clone(), [1, 3, FRAME_SIDE, FRAME_SIDE]),
            &self.device,
        );
        self.model.encode(input)
    }

    /// `push` with the frame's features from `encode`.
    pub fn push_encoded(&mut self, features: Tensor<2>, action: Action) -> Option<[f64; 4]> {
        if self.ring.len() == WINDOW {
            self.ring.pop_front();
        }
        self.ring.push_back((features, action.index() as f32));
        if self.ring.len() < WINDOW {
            return None;
        }
        let feats: Vec<Tensor<2>> = self.ring.iter().map(|(f, _)| f.clone()).collect();
        let feats = Tensor::stack::<3>(feats, 1);
        let actions: Vec<f32> = self.ring.iter().map(|(_, a)| *a).collect();
        let actions = Tensor::<2>::from_data(TensorData::new(actions, [1, WINDOW]), &self.device);
        let out = self.model.from_features(feats, actions).into_data();
        let v = out.as_slice::<f32>().expect("f32 output");
        Some(denormalise([v[0], v[1], v[2], v[3]]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::collect::{FrameMaker, RenderPath};
    use crate::estimator::model::EstimatorConfig;
    use crate::sim::{State, dynamics};

    #[test]
    fn streaming_gives_the_batch_forward_on_every_window() {
        let device = Device::flex();
        device.seed(3);
        let model = EstimatorConfig::new().init(&device);
        let mut maker = FrameMaker::new(RenderPath::Direct64);
        let actions = [1u8, 0, 0, 1, 1, 0, 1];
        let mut s = State::new(0.3, -0.4, 0.05, 0.2);
        let mut frames = Vec::new();
        for &a in &actions {
            let mut f = [0u8; FRAME_BYTES];
            maker.make_into(&s, &mut f);
            frames.push(f);
            s = dynamics::step(s, Action::from_index(a).unwrap());
        }
        let mut stream = StreamingEstimator::new(model.clone(), device.clone());
        let streamed: Vec<Option<[f64; 4]>> = frames
            .iter()
            .zip(actions)
            .map(|(f, a)| stream.push(f, Action::from_index(a).unwrap()))
            .collect();
        assert!(streamed[..3].iter().all(Option::is_none));
        for k in 3..actions.len() {
            let mut x = Vec::new();
            frames[k - 3..=k].iter().for_each(|f| to_chw_f32(f, &mut x));
            let acts: Vec<f32> = actions[k - 3..=k].iter().map(|&a| a as f32).collect();
            let out = model.forward(
                Tensor::from_data(
                    TensorData::new(x, [1, WINDOW, 3, FRAME_SIDE, FRAME_SIDE]),
                    &device,
                ),
                Tensor::from_data(TensorData::new(acts, [1, WINDOW]), &device),
            );
            let v = out.into_data().try_to_vec::<f32>().unwrap();
            let batch = denormalise([v[0], v[1], v[2], v[3]]);
            let got = streamed[k].unwrap();
            for d in 0..4 {
                assert!(
                    (got[d] - batch[d]).abs() <= 1e-5 * (1.0 + batch[d].abs()),
                    "window {k} dim {d}: {got:?} vs {batch:?}"
                );
            }
        }
        stream.reset();
        assert!(stream.is_empty());
        assert!(stream.push(&frames[0], Action::PushLeft).is_none());
    }
}
