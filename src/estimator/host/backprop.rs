//! The estimator's training gradients on the host: the forward pass over a batch with its
//! activations kept, the masked mean squared error, and the backward pass written out layer by
//! layer, each matrix product one SGEMM. burn's optimizer then applies the gradients to burn's
//! model, so checkpoints, the optimizer state and every model file stay burn's.
//!
//! Why: through burn's autodiff on `flex`, a step of batch 32 took 103 ms on one core (about
//! 20 GFLOP/s on 2 GFLOP of work): every op allocates its output, copies layouts and records
//! itself in a graph, and two threads on one model take turns at that graph's lock
//! (`estimator::shards`). Here a shard is plain arithmetic on buffers it keeps from step to
//! step, so the batch splits across cores with nothing shared but the weights it reads. The
//! tests hold the loss and every gradient to burn's autodiff.

use std::ops::Range;

use burn::module::{Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;

use super::linalg::{affine_rows, col2im_add, gemm, im2col, mat};
use super::{Dense, HostConv, HostEstimator, relu, sigmoid};
use crate::estimator::WINDOW;
use crate::estimator::batch::{HostBatch, loss_weights};
use crate::estimator::model::Estimator;
use crate::vision::FRAME_SIDE;

/// The gradients of every weight, in the host path's layouts (a [`HostEstimator`] whose
/// numbers are derivatives).
struct Gradients(HostEstimator);

/// The training step's host half: one workspace and one set of gradients per shard.
pub struct HostBackprop {
    shards: Vec<(Workspace, Gradients)>,
}

impl HostBackprop {
    /// For `model`'s architecture, the batch split into `shards` (one thread each).
    pub fn new(model: &Estimator, shards: usize) -> Self {
        assert!(shards > 0, "at least one shard");
        let weights = HostEstimator::new(model);
        let shards = (0..shards)
            .map(|_| (Workspace::default(), Gradients::zeros_like(&weights)))
            .collect();
        Self { shards }
    }

    /// The masked mean squared error of `batch` under `model`'s current weights, and its
    /// gradient for every parameter, as burn's optimizer takes them (on `device`, the
    /// non-autodiff device). Windows whose track is not calibrated carry no x and x_dot loss,
    /// as in `batch::masked_mse`.
    pub fn loss_and_grads(
        &mut self,
        model: &Estimator,
        batch: &HostBatch,
        device: &Device,
    ) -> (f32, GradientsParams) {
        // The weights change every step: laid out afresh from burn's model (~1 ms).
        let weights = &HostEstimator::new(model);
        let k = self.shards.len();
        assert!(
            batch.len.is_multiple_of(k),
            "{k} shards of a batch of {}",
            batch.len
        );
        let count = loss_count(batch);
        let per = batch.len / k;
        let losses: Vec<f32> = std::thread::scope(|s| {
            let mut shards = self.shards.iter_mut().enumerate();
            let (_, first) = shards.next().expect("one shard");
            let others: Vec<_> = shards
                .map(|(i, (ws, g))| {
                    s.spawn(move || {
                        ws.loss_and_grads(weights, batch, i * per..(i + 1) * per, count, g)
                    })
                })
                .collect();
            let mut losses =
                vec![
                    first
                        .0
                        .loss_and_grads(weights, batch, 0..per, count, &mut first.1),
                ];
            losses.extend(
                others
                    .into_iter()
                    .map(|h| h.join().expect("a shard panicked")),
            );
            losses
        });
        let (first, rest) = self.shards.split_first_mut().expect("one shard");
        for (_, g) in rest {
            first.1.add(g);
        }
        (losses.iter().sum(), first.1.to_burn(model, device))
    }
}

/// What the batch's loss divides by: its element count, or with some windows' x and x_dot
/// masked, the number of targets that carry loss.
fn loss_count(batch: &HostBatch) -> f32 {
    batch
        .track_calibrated
        .iter()
        .map(|&c| loss_weights(c).iter().sum::<f32>())
        .sum()
}

/// `out[j] += Σ_rows m[row, j]`: a bias's gradient.
fn add_column_sums(m: &[f32], out: &mut [f32]) {
    for row in m.chunks_exact(out.len()) {
        out.iter_mut().zip(row).for_each(|(o, v)| *o += v);
    }
}

/// Zero the gradient where ReLU's output was zero.
fn relu_backward(grad: &mut [f32], out: &[f32]) {
    grad.iter_mut()
        .zip(out)
        .for_each(|(g, &y)| *g = if y > 0.0 { *g } else { 0.0 });
}

/// `x W + b` for `rows` rows into `out` (resized to fit), then ReLU if asked.
fn dense_forward(layer: &Dense, x: &[f32], rows: usize, out: &mut Vec<f32>, relu_after: bool) {
    out.resize(rows * layer.n, 0.0);
    affine_rows(x, rows, &layer.w, &layer.b, out);
    if relu_after {
        relu(out);
    }
}

/// `grad` += the weight and bias gradients of `x W + b` for the output gradient `dy`.
fn dense_weight_grads(layer: &mut Dense, x: &[f32], dy: &[f32], rows: usize) {
    gemm(
        mat(x, rows, layer.k).t(),
        mat(dy, rows, layer.n),
        1.0,
        &mut layer.w,
    );
    add_column_sums(&dy[..rows * layer.n], &mut layer.b);
}

/// The input gradient `dy Wᵀ` of a dense layer.
fn dense_input_grad(layer: &Dense, dy: &[f32], rows: usize, dx: &mut Vec<f32>) {
    dx.resize(rows * layer.k, 0.0);
    gemm(
        mat(dy, rows, layer.n),
        mat(&layer.w, layer.k, layer.n).t(),
        0.0,
        dx,
    );
}

/// One shard's activations and intermediate gradients, kept from step to step (the largest
/// are ~10 MB: allocated per step, each would be faulted in afresh).
/// Frames per pass through the convolutions: their buffers (~1 MB) stay in cache.
const CNN_CHUNK: usize = 4;

/// The convolutions' working buffers for a chunk of frames.
#[derive(Default)]
struct ConvChunk {
    patches1: Vec<f32>,
    map1: Vec<f32>,
    patches2: Vec<f32>,
    d_patches2: Vec<f32>,
    d_map1: Vec<f32>,
}

impl ConvChunk {
    /// conv1's patches and output map, and conv2's patches, for `frames` of `input` (CHW).
    fn conv1(&mut self, w: &HostEstimator, input: &[f32], frames: Range<usize>) {
        let side = FRAME_SIDE;
        let (plane, s1, s2, c1) = (side * side, side / 2, side / 4, w.conv1.c_out);
        let n = frames.len();
        self.patches1.resize(n * s1 * s1 * 27, 0.0);
        let input = &input[frames.start * 3 * plane..][..n * 3 * plane];
        for (chw, patches) in input
            .chunks_exact(3 * plane)
            .zip(self.patches1.chunks_exact_mut(s1 * s1 * 27))
        {
            im2col(side, 3, patches, |y, x, dst| {
                for (ch, d) in dst.iter_mut().enumerate() {
                    *d = chw[ch * plane + y * side + x];
                }
            });
        }
        self.map1.resize(n * s1 * s1 * c1, 0.0);
        w.conv1.apply(&self.patches1, n * s1 * s1, &mut self.map1);
        self.patches2.resize(n * s2 * s2 * 9 * c1, 0.0);
        for (map, patches) in self
            .map1
            .chunks_exact(s1 * s1 * c1)
            .zip(self.patches2.chunks_exact_mut(s2 * s2 * 9 * c1))
        {
            im2col(s1, c1, patches, |y, x, dst| {
                dst.copy_from_slice(&map[(y * s1 + x) * c1..][..c1])
            });
        }
    }
}

/// One shard's activations and intermediate gradients, kept from step to step (the largest
/// are a few MB: allocated per step, each would be faulted in afresh).
#[derive(Default)]
struct Workspace {
    chunk: ConvChunk,
    /// conv2's output, the first dense layer's input: `[frames, pixels x channels]`.
    map2: Vec<f32>,
    features: Vec<f32>,
    /// The GRU's input transform of every frame, action included: `[frames, 3 hidden]`.
    gates_in: Vec<f32>,
    /// Per step: the hidden state it starts from, its update and reset gates, r ⊙ h and the
    /// candidate; `[steps, windows, hidden]` each (`hidden` with one more step, the last state).
    hidden: Vec<f32>,
    zr: Vec<f32>,
    rh: Vec<f32>,
    candidate: Vec<f32>,
    head: Vec<f32>,
    out: Vec<f32>,
    // Gradients of the activations.
    d_out: Vec<f32>,
    d_head: Vec<f32>,
    d_hidden: Vec<f32>,
    d_hidden_prev: Vec<f32>,
    d_zr: Vec<f32>,
    d_rh: Vec<f32>,
    d_gates_in: Vec<f32>,
    d_features: Vec<f32>,
    d_map2: Vec<f32>,
    scratch: Vec<f32>,
}

impl Workspace {
    /// The loss terms of windows `windows` of `batch` (their squared errors over `count`, the
    /// whole batch's), and their gradients written into `g`.
    fn loss_and_grads(
        &mut self,
        w: &HostEstimator,
        batch: &HostBatch,
        windows: Range<usize>,
        count: f32,
        g: &mut Gradients,
    ) -> f32 {
        g.zero();
        let g = &mut g.0;
        let b = windows.len();
        let frames = b * WINDOW;
        let side = FRAME_SIDE;
        let plane = side * side;
        let (c1, c2) = (w.conv1.c_out, w.conv2.c_out);
        let (s1, s2) = (side / 2, side / 4);
        let h_len = w.gru.hidden;
        let g3 = 3 * h_len;

        // Forward. Frames are CHW in the batch; frame f of this shard is window f / 4, step f % 4.
        let first_frame = windows.start * WINDOW;
        let input = &batch.frames[first_frame * 3 * plane..][..frames * 3 * plane];
        let map2_len = s2 * s2 * c2;
        self.map2.resize(frames * map2_len, 0.0);
        for start in (0..frames).step_by(CNN_CHUNK) {
            let n = CNN_CHUNK.min(frames - start);
            self.chunk.conv1(w, input, start..start + n);
            w.conv2.apply(
                &self.chunk.patches2,
                n * s2 * s2,
                &mut self.map2[start * map2_len..][..n * map2_len],
            );
        }
        dense_forward(&w.fc, &self.map2, frames, &mut self.features, true);
        dense_forward(
            &w.gru.input,
            &self.features,
            frames,
            &mut self.gates_in,
            false,
        );
        let actions = &batch.actions[first_frame..][..frames];
        for (row, &a) in self.gates_in.chunks_exact_mut(g3).zip(actions) {
            row.iter_mut()
                .zip(&w.gru.action_row)
                .for_each(|(v, &r)| *v += a * r);
        }

        let step_len = b * h_len;
        self.hidden.clear();
        self.hidden.resize((WINDOW + 1) * step_len, 0.0);
        self.zr.resize(WINDOW * 2 * step_len, 0.0);
        self.rh.resize(WINDOW * step_len, 0.0);
        self.candidate.resize(WINDOW * step_len, 0.0);
        for t in 0..WINDOW {
            let (before, after) = self.hidden.split_at_mut((t + 1) * step_len);
            let h = &before[t * step_len..];
            let h_next = &mut after[..step_len];
            let zr = &mut self.zr[t * 2 * step_len..][..2 * step_len];
            affine_rows(h, b, &w.gru.hidden_zr.w, &w.gru.hidden_zr.b, zr);
            let rh = &mut self.rh[t * step_len..][..step_len];
            for win in 0..b {
                let x = &self.gates_in[(win * WINDOW + t) * g3..][..g3];
                let zr = &mut zr[win * 2 * h_len..][..2 * h_len];
                for i in 0..2 * h_len {
                    zr[i] = sigmoid(x[i] + zr[i]);
                }
                for i in 0..h_len {
                    rh[win * h_len + i] = zr[h_len + i] * h[win * h_len + i];
                }
            }
            dense_forward(&w.gru.hidden_n, rh, b, &mut self.scratch, false);
            let candidate = &mut self.candidate[t * step_len..][..step_len];
            for win in 0..b {
                let x = &self.gates_in[(win * WINDOW + t) * g3 + 2 * h_len..][..h_len];
                for i in 0..h_len {
                    let at = win * h_len + i;
                    let n = (x[i] + self.scratch[at]).tanh();
                    let z = zr[win * 2 * h_len + i];
                    candidate[at] = n;
                    h_next[at] = n * (1.0 - z) + z * h[at];
                }
            }
        }
        let last = &self.hidden[WINDOW * step_len..];
        dense_forward(&w.head1, last, b, &mut self.head, true);
        dense_forward(&w.head2, &self.head, b, &mut self.out, false);

        // The loss and its gradient.
        let targets = &batch.targets[windows.start * 4..][..b * 4];
        let calibrated = &batch.track_calibrated[windows.clone()];
        self.d_out.resize(b * 4, 0.0);
        let mut loss = 0.0f32;
        for (win, &calibrated) in calibrated.iter().enumerate() {
            for (d, weight) in loss_weights(calibrated).into_iter().enumerate() {
                let at = win * 4 + d;
                let e = self.out[at] - targets[at];
                loss += weight * e * e;
                self.d_out[at] = 2.0 * weight * e / count;
            }
        }

        // Backward: the head.
        dense_weight_grads(&mut g.head2, &self.head, &self.d_out, b);
        dense_input_grad(&w.head2, &self.d_out, b, &mut self.d_head);
        relu_backward(&mut self.d_head, &self.head);
        dense_weight_grads(&mut g.head1, last, &self.d_head, b);
        dense_input_grad(&w.head1, &self.d_head, b, &mut self.d_hidden);

        // Through the GRU's steps: h' = (1 - z) n + z h, n = tanh(x_n + (r ⊙ h) U_n + b),
        // z, r = σ(x_zr + h U_zr + b).
        self.d_gates_in.resize(frames * g3, 0.0);
        self.d_zr.resize(2 * step_len, 0.0);
        self.d_rh.resize(step_len, 0.0);
        for t in (0..WINDOW).rev() {
            let h = &self.hidden[t * step_len..][..step_len];
            let zr = &self.zr[t * 2 * step_len..][..2 * step_len];
            let candidate = &self.candidate[t * step_len..][..step_len];
            self.d_hidden_prev.resize(step_len, 0.0);
            // The candidate's pre-activation gradient goes in the step's input-gate rows.
            for win in 0..b {
                let dx = &mut self.d_gates_in[(win * WINDOW + t) * g3..][..g3];
                for i in 0..h_len {
                    let at = win * h_len + i;
                    let z = zr[win * 2 * h_len + i];
                    let dh = self.d_hidden[at];
                    let n = candidate[at];
                    dx[2 * h_len + i] = dh * (1.0 - z) * (1.0 - n * n);
                    // The update gate's pre-activation, for now without σ'.
                    dx[i] = dh * (h[at] - n);
                    self.d_hidden_prev[at] = dh * z;
                }
            }
            gather_rows(&self.d_gates_in, b, t, 2 * h_len..g3, &mut self.scratch);
            dense_weight_grads(
                &mut g.gru.hidden_n,
                &self.rh[t * step_len..],
                &self.scratch,
                b,
            );
            gemm(
                mat(&self.scratch, b, h_len),
                mat(&w.gru.hidden_n.w, h_len, h_len).t(),
                0.0,
                &mut self.d_rh,
            );
            for win in 0..b {
                let dx = &mut self.d_gates_in[(win * WINDOW + t) * g3..][..g3];
                let dzr = &mut self.d_zr[win * 2 * h_len..][..2 * h_len];
                for i in 0..h_len {
                    let at = win * h_len + i;
                    let (z, r) = (zr[win * 2 * h_len + i], zr[win * 2 * h_len + h_len + i]);
                    let d_rh = self.d_rh[at];
                    self.d_hidden_prev[at] += d_rh * r;
                    dx[i] *= z * (1.0 - z);
                    dx[h_len + i] = d_rh * h[at] * r * (1.0 - r);
                    dzr[i] = dx[i];
                    dzr[h_len + i] = dx[h_len + i];
                }
            }
            dense_weight_grads(&mut g.gru.hidden_zr, h, &self.d_zr, b);
            gemm(
                mat(&self.d_zr, b, 2 * h_len),
                mat(&w.gru.hidden_zr.w, h_len, 2 * h_len).t(),
                1.0,
                &mut self.d_hidden_prev,
            );
            std::mem::swap(&mut self.d_hidden, &mut self.d_hidden_prev);
        }
        // The hidden transforms' biases and the input transforms' take the same gradient; the
        // input transform's weights see every frame, and its action row the action.
        dense_weight_grads(&mut g.gru.input, &self.features, &self.d_gates_in, frames);
        for (row, &a) in self.d_gates_in.chunks_exact(g3).zip(actions) {
            g.gru
                .action_row
                .iter_mut()
                .zip(row)
                .for_each(|(o, &v)| *o += a * v);
        }
        dense_input_grad(&w.gru.input, &self.d_gates_in, frames, &mut self.d_features);
        relu_backward(&mut self.d_features, &self.features);

        // The CNN.
        dense_weight_grads(&mut g.fc, &self.map2, &self.d_features, frames);
        dense_input_grad(&w.fc, &self.d_features, frames, &mut self.d_map2);
        relu_backward(&mut self.d_map2, &self.map2);
        // conv1's outputs and both layers' patches again, a few frames at a time, while they
        // are in cache: kept from the forward pass they would be ~30 MB per shard.
        for start in (0..frames).step_by(CNN_CHUNK) {
            let n = CNN_CHUNK.min(frames - start);
            let chunk = &mut self.chunk;
            chunk.conv1(w, input, start..start + n);
            let d_map2 = &self.d_map2[start * map2_len..][..n * map2_len];
            let rows2 = n * s2 * s2;
            conv_weight_grads(&mut g.conv2, &chunk.patches2, d_map2, rows2);
            chunk.d_patches2.resize(rows2 * 9 * c1, 0.0);
            gemm(
                mat(d_map2, rows2, c2),
                mat(&w.conv2.w, 9 * c1, c2).t(),
                0.0,
                &mut chunk.d_patches2,
            );
            chunk.d_map1.clear();
            chunk.d_map1.resize(n * s1 * s1 * c1, 0.0);
            for (map, patches) in chunk
                .d_map1
                .chunks_exact_mut(s1 * s1 * c1)
                .zip(chunk.d_patches2.chunks_exact(s2 * s2 * 9 * c1))
            {
                col2im_add(s1, c1, patches, map);
            }
            relu_backward(&mut chunk.d_map1, &chunk.map1);
            // The frames need no gradient: conv1 ends at its weights.
            conv_weight_grads(&mut g.conv1, &chunk.patches1, &chunk.d_map1, n * s1 * s1);
        }
        loss / count
    }
}

/// Columns `cols` of step `t`'s rows of `[frames, width]` (frame = window * 4 + t), packed.
fn gather_rows(m: &[f32], windows: usize, t: usize, cols: Range<usize>, out: &mut Vec<f32>) {
    let width = m.len() / (windows * WINDOW);
    out.clear();
    for win in 0..windows {
        out.extend_from_slice(&m[(win * WINDOW + t) * width..][cols.clone()]);
    }
}

fn conv_weight_grads(conv: &mut HostConv, patches: &[f32], d_out: &[f32], rows: usize) {
    let k = 9 * conv.c_in;
    gemm(
        mat(patches, rows, k).t(),
        mat(d_out, rows, conv.c_out),
        1.0,
        &mut conv.w,
    );
    add_column_sums(&d_out[..rows * conv.c_out], &mut conv.b);
}

impl Gradients {
    fn zeros_like(weights: &HostEstimator) -> Self {
        let mut g = Self(weights.clone());
        g.zero();
        g
    }

    fn zero(&mut self) {
        for v in self.0.weights_mut() {
            v.fill(0.0);
        }
    }

    fn add(&mut self, other: &Gradients) {
        let mut theirs = other.0.weights();
        for mine in self.0.weights_mut() {
            let theirs = theirs.next().expect("same layout");
            mine.iter_mut().zip(theirs).for_each(|(a, b)| *a += b);
        }
    }

    /// In burn's layouts, keyed by `model`'s parameter ids.
    fn to_burn(&self, model: &Estimator, device: &Device) -> GradientsParams {
        let g = &self.0;
        let mut out = GradientsParams::new();
        let mut put = |id: ParamId, v: Vec<f32>, shape: Vec<usize>| match shape.len() {
            1 => out.register::<1>(id, Tensor::from_data(TensorData::new(v, shape), device)),
            2 => out.register::<2>(id, Tensor::from_data(TensorData::new(v, shape), device)),
            4 => out.register::<4>(id, Tensor::from_data(TensorData::new(v, shape), device)),
            d => unreachable!("no {d}-dimensional parameter"),
        };
        let bias_id = |b: &Option<Param<Tensor<1>>>| b.as_ref().map(|p| p.id);
        let (conv1, conv2, fc) = model.layers();
        let (gru, head1, head2) = model.recurrent_layers();
        for (conv, grad) in [(conv1, &g.conv1), (conv2, &g.conv2)] {
            let (c, o) = (grad.c_in, grad.c_out);
            let mut w = vec![0.0; o * c * 9];
            for oi in 0..o {
                for ci in 0..c {
                    for tap in 0..9 {
                        w[(oi * c + ci) * 9 + tap] = grad.w[(tap * c + ci) * o + oi];
                    }
                }
            }
            put(conv.weight.id, w, vec![o, c, 3, 3]);
            if let Some(id) = bias_id(&conv.bias) {
                put(id, grad.b.clone(), vec![o]);
            }
        }
        // The host path's first dense layer takes the map pixel-major; burn's, channel-major.
        let (c2, pixels) = (g.conv2.c_out, (FRAME_SIDE / 4) * (FRAME_SIDE / 4));
        let n = g.fc.n;
        let mut fc_w = vec![0.0; g.fc.k * n];
        for r in 0..g.fc.k {
            let burn_row = (r % c2) * pixels + r / c2;
            fc_w[burn_row * n..][..n].copy_from_slice(g.fc.row(r));
        }
        put(fc.weight.id, fc_w, vec![g.fc.k, n]);
        for (linear, grad) in [(fc, &g.fc), (head1, &g.head1), (head2, &g.head2)] {
            if let Some(id) = bias_id(&linear.bias) {
                put(id, grad.b.clone(), vec![grad.n]);
            }
        }
        for (linear, grad) in [(head1, &g.head1), (head2, &g.head2)] {
            put(linear.weight.id, grad.w.to_vec(), vec![grad.k, grad.n]);
        }
        // The GRU's gates (z | r | n) side by side in the host path's transforms.
        let h = g.gru.hidden;
        let features = g.gru.input.k;
        for (gate, controller) in [&gru.update_gate, &gru.reset_gate, &gru.new_gate]
            .into_iter()
            .enumerate()
        {
            let cols = gate * h..(gate + 1) * h;
            let mut w_in: Vec<f32> = (0..features)
                .flat_map(|r| g.gru.input.row(r)[cols.clone()].to_vec())
                .collect();
            w_in.extend_from_slice(&g.gru.action_row[cols.clone()]);
            let input = &controller.input_transform;
            put(input.weight.id, w_in, vec![features + 1, h]);
            if let Some(id) = bias_id(&input.bias) {
                put(id, g.gru.input.b[cols.clone()].to_vec(), vec![h]);
            }
            let (hidden_layer, hidden_cols) = if gate < 2 {
                (&g.gru.hidden_zr, cols)
            } else {
                (&g.gru.hidden_n, 0..h)
            };
            let w_h: Vec<f32> = (0..h)
                .flat_map(|r| hidden_layer.row(r)[hidden_cols.clone()].to_vec())
                .collect();
            let hidden = &controller.hidden_transform;
            put(hidden.weight.id, w_h, vec![h, h]);
            if let Some(id) = bias_id(&hidden.bias) {
                put(id, hidden_layer.b[hidden_cols].to_vec(), vec![h]);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::batch::masked_mse;
    use crate::estimator::model::EstimatorConfig;
    use crate::estimator::shards::assert_same_gradients;

    /// The loss and every parameter's gradient equal burn's autodiff on the same batch, with
    /// and without masked targets, in one shard and in two, for the paper's architecture and a
    /// resized one.
    #[test]
    fn the_host_gradients_are_burns() {
        let dev = Device::flex().autodiff();
        dev.seed(5);
        for config in EstimatorConfig::test_architectures() {
            let model = config.init(&dev);
            for calibrated in [vec![true; 4], vec![true, false, true, false]] {
                let batch = HostBatch {
                    len: 4,
                    frames: (0..4 * WINDOW * 3 * FRAME_SIDE * FRAME_SIDE)
                        .map(|i| ((i as u32 * 7919 + 1) % 251) as f32 / 250.0)
                        .collect(),
                    actions: (0..4 * WINDOW).map(|i| [0.0, 1.0, 0.5][i % 3]).collect(),
                    targets: (0..16).map(|i| (i as f32 * 0.37).sin() * 0.6).collect(),
                    track_calibrated: calibrated.clone(),
                };
                let tensors = batch.clone().to_tensors(&dev);
                let pred = model.forward(tensors.frames, tensors.actions);
                let whole = masked_mse(pred, tensors.targets, tensors.weights);
                let want_loss = whole.clone().into_scalar::<f32>();
                let want = GradientsParams::from_grads(whole.backward(), &model);
                for shards in [1, 2] {
                    let mut host = HostBackprop::new(&model, shards);
                    let (loss, got) = host.loss_and_grads(&model, &batch, &Device::flex());
                    assert!(
                        (loss - want_loss).abs() <= 1e-5 * want_loss,
                        "{loss} vs burn's {want_loss}"
                    );
                    let compared = assert_same_gradients(&model, &want, &got, 1e-4);
                    // Two convolutions, three dense layers and the GRU's six, weight and bias.
                    assert_eq!(compared, 2 * 2 + 3 * 2 + 6 * 2, "every parameter compared");
                }
            }
        }
    }
}
