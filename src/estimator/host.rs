//! The estimator's streaming inference without tensors: the same network as [`Estimator`],
//! evaluated on one frame at a time on the calling thread, from weights laid out once for it.
//!
//! Why: a node runs the network on one 64x64 frame 30 times a second. Through burn's `flex`
//! backend every op allocates its output and hands its work to rayon workers that have gone to
//! sleep since the last frame: in `bench pipeline` the CNN and the GRU took 0.82 and 0.28 ms
//! (p50) for about 6 M multiply-adds. Batch evaluation stays in burn; a CPU training step's
//! gradients come from this path's weights too ([`backprop`]). The tests hold both to burn's
//! forward and autodiff.
//!
//! What a frame costs here: the two convolutions as im2col + one SGEMM each (matrixmultiply,
//! which picks AVX2/FMA kernels at run time), the dense layers as row accumulations that skip
//! the zeros ReLU leaves, and the GRU's input transform done once per frame, when it arrives
//! (only its action column differs between the windows that reuse it).

use burn::module::Param;
use burn::nn::Linear;
use burn::nn::conv::Conv2d;
use burn::prelude::*;

use super::model::Estimator;
use crate::vision::{FRAME_BYTES, FRAME_SIDE, Frame64};

pub mod backprop;
mod huge_pages;
mod linalg;

use huge_pages::HugePageBuf;
use linalg::{affine_rows, im2col};

/// One frame as the GRU sees it: its CNN features already through the GRU's input transform
/// (the three gates' input weights and biases), action not included. `[3 * hidden]`.
#[derive(Clone, Debug)]
pub struct EncodedFrame(Box<[f32]>);

/// The estimator's weights, laid out for one-frame inference.
#[derive(Clone, Debug)]
pub struct HostEstimator {
    conv1: HostConv,
    conv2: HostConv,
    fc: Dense,
    gru: HostGru,
    head1: Dense,
    head2: Dense,
    scratch: Scratch,
}

/// Buffers reused from frame to frame (the largest are ~150 kB: allocated per frame, glibc would
/// map and unmap them each time).
#[derive(Clone, Debug, Default)]
struct Scratch {
    input: Vec<f32>,
    patches: Vec<f32>,
    map1: Vec<f32>,
    map2: Vec<f32>,
    features: Vec<f32>,
}

impl HostEstimator {
    pub fn new(model: &Estimator) -> Self {
        let (conv1, conv2, fc) = model.layers();
        let (gru, head1, head2) = model.recurrent_layers();
        let conv1 = HostConv::new(conv1);
        let conv2 = HostConv::new(conv2);
        // burn flattens the second map channel-major (c, y, x); this path keeps maps pixel-major
        // (y, x, c), so the rows of the first dense layer are put in that order once.
        let side = FRAME_SIDE / 4;
        let fc = Dense::with_rows_from(fc, |row| {
            let (pixel, c) = (row / conv2.c_out, row % conv2.c_out);
            c * side * side + pixel
        });
        Self {
            conv1,
            conv2,
            fc,
            gru: HostGru::new(gru),
            head1: Dense::new(head1),
            head2: Dense::new(head2),
            scratch: Scratch::default(),
        }
    }

    /// Every weight and bias, in a fixed order (the training gradients share this layout).
    fn weights(&self) -> impl Iterator<Item = &[f32]> {
        let g = &self.gru;
        [
            &self.conv1.w[..],
            &self.conv1.b[..],
            &self.conv2.w[..],
            &self.conv2.b[..],
            &self.fc.w[..],
            &self.fc.b[..],
            &g.input.w[..],
            &g.input.b[..],
            &g.action_row[..],
            &g.hidden_zr.w[..],
            &g.hidden_zr.b[..],
            &g.hidden_n.w[..],
            &g.hidden_n.b[..],
            &self.head1.w[..],
            &self.head1.b[..],
            &self.head2.w[..],
            &self.head2.b[..],
        ]
        .into_iter()
    }

    /// [`Self::weights`], to write.
    fn weights_mut(&mut self) -> impl Iterator<Item = &mut [f32]> {
        let g = &mut self.gru;
        [
            &mut self.conv1.w[..],
            &mut self.conv1.b[..],
            &mut self.conv2.w[..],
            &mut self.conv2.b[..],
            &mut self.fc.w[..],
            &mut self.fc.b[..],
            &mut g.input.w[..],
            &mut g.input.b[..],
            &mut g.action_row[..],
            &mut g.hidden_zr.w[..],
            &mut g.hidden_zr.b[..],
            &mut g.hidden_n.w[..],
            &mut g.hidden_n.b[..],
            &mut self.head1.w[..],
            &mut self.head1.b[..],
            &mut self.head2.w[..],
            &mut self.head2.b[..],
        ]
        .into_iter()
    }

    /// CNN features of one frame, through the GRU's input transform.
    pub fn encode(&mut self, frame: &Frame64) -> EncodedFrame {
        let s = &mut self.scratch;
        s.input.clear();
        s.input.extend(frame.iter().map(|&v| v as f32 / 255.0));
        debug_assert_eq!(s.input.len(), FRAME_BYTES);
        self.conv1
            .forward(&s.input, FRAME_SIDE, &mut s.patches, &mut s.map1);
        self.conv2
            .forward(&s.map1, FRAME_SIDE / 2, &mut s.patches, &mut s.map2);
        s.features.resize(self.fc.n, 0.0);
        self.fc.apply(&s.map2, &mut s.features);
        relu(&mut s.features);
        EncodedFrame(self.gru.encode(&s.features))
    }

    /// The normalised state after the last of `steps` (encoded frame, action input), the GRU run
    /// from a zero state as burn's is.
    pub fn estimate<'a>(&self, steps: impl Iterator<Item = (&'a EncodedFrame, f32)>) -> [f32; 4] {
        let hidden = self.gru.run(steps);
        let mut h1 = vec![0.0; self.head1.n];
        self.head1.apply(&hidden, &mut h1);
        relu(&mut h1);
        let mut out = [0.0; 4];
        self.head2.apply(&h1, &mut out);
        out
    }
}

/// ReLU that keeps a NaN a NaN, as burn's does (`f32::max` would turn it into 0 and hide a
/// broken weight from perception's non-finite check).
fn relu(x: &mut [f32]) {
    // A select, not a conditional store: it vectorises.
    x.iter_mut()
        .for_each(|v| *v = if *v < 0.0 { 0.0 } else { *v });
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("f32 weights")
}

fn bias_of(bias: &Option<Param<Tensor<1>>>, n: usize) -> Vec<f32> {
    bias.as_ref()
        .map(|b| to_vec(b.val()))
        .unwrap_or_else(|| vec![0.0; n])
}

/// A 3x3 convolution with stride 2 and padding 1, on pixel-major maps ([H, W, C] -> [H/2, W/2,
/// O], H = W even), followed by ReLU.
#[derive(Clone, Debug)]
struct HostConv {
    c_in: usize,
    c_out: usize,
    /// `[(ky, kx, c), o]`, the order of a patch's columns.
    w: Vec<f32>,
    b: Vec<f32>,
}

impl HostConv {
    fn new(conv: &Conv2d) -> Self {
        let weight = conv.weight.val();
        let [c_out, c_in, kh, kw] = weight.dims();
        assert_eq!((kh, kw), (3, 3), "3x3 kernels");
        let burn_w = to_vec(weight);
        let mut w = vec![0.0; 9 * c_in * c_out];
        for o in 0..c_out {
            for c in 0..c_in {
                for tap in 0..9 {
                    w[(tap * c_in + c) * c_out + o] = burn_w[(o * c_in + c) * 9 + tap];
                }
            }
        }
        Self {
            c_in,
            c_out,
            w,
            b: bias_of(&conv.bias, c_out),
        }
    }

    fn forward(&self, input: &[f32], side: usize, patches: &mut Vec<f32>, out: &mut Vec<f32>) {
        let c = self.c_in;
        debug_assert_eq!(input.len(), side * side * c);
        let rows = (side / 2) * (side / 2);
        patches.resize(rows * 9 * c, 0.0);
        im2col(side, c, patches, |y, x, dst| {
            dst.copy_from_slice(&input[(y * side + x) * c..][..c])
        });
        out.resize(rows * self.c_out, 0.0);
        self.apply(patches, rows, out);
    }

    /// `relu(patches W + b)` for `rows` patches laid out as [`im2col`] writes them, into `out`
    /// (`rows` x `c_out`).
    fn apply(&self, patches: &[f32], rows: usize, out: &mut [f32]) {
        affine_rows(patches, rows, &self.w, &self.b, out);
        relu(&mut out[..rows * self.c_out]);
    }
}

/// A dense layer, `x W + b` with W row-major `[k, n]` as burn's `Linear` stores it.
#[derive(Clone, Debug)]
struct Dense {
    k: usize,
    n: usize,
    /// On huge pages when large: the first dense layer's rows are read scattered, cold.
    w: HugePageBuf,
    b: Vec<f32>,
}

impl Dense {
    fn new(linear: &Linear) -> Self {
        Self::with_rows_from(linear, |row| row)
    }

    /// The layer with its input rows reordered: row r is burn's row `burn_row(r)`.
    fn with_rows_from(linear: &Linear, burn_row: impl Fn(usize) -> usize) -> Self {
        let weight = linear.weight.val();
        let [k, n] = weight.dims();
        let w = to_vec(weight);
        Self {
            k,
            n,
            w: HugePageBuf::from_rows(k * n, (0..k).map(|r| &w[burn_row(r) * n..][..n])),
            b: bias_of(&linear.bias, n),
        }
    }

    /// The columns `cols` of this layer as a layer of their own.
    fn columns(&self, cols: std::ops::Range<usize>) -> Self {
        Self {
            k: self.k,
            n: cols.len(),
            w: HugePageBuf::from_rows(
                self.k * cols.len(),
                self.w.chunks_exact(self.n).map(|row| &row[cols.clone()]),
            ),
            b: self.b[cols].to_vec(),
        }
    }

    /// Input row `r` of the weights.
    fn row(&self, r: usize) -> &[f32] {
        &self.w[r * self.n..][..self.n]
    }

    fn apply(&self, x: &[f32], out: &mut [f32]) {
        debug_assert_eq!((x.len(), out.len()), (self.k, self.n));
        out.copy_from_slice(&self.b);
        accumulate_rows(x, &self.w, out);
    }
}

/// `out += x W` (W row-major `[x.len(), out.len()]`), one weight row per input, skipping the
/// zero inputs (after ReLU, most of the first dense layer's).
fn accumulate_rows(x: &[f32], w: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features the function is compiled for.
        return unsafe { accumulate_rows_avx2(x, w, out) };
    }
    let n = out.len();
    for (&xi, row) in x.iter().zip(w.chunks_exact(n)) {
        if xi != 0.0 {
            out.iter_mut().zip(row).for_each(|(o, &wv)| *o += xi * wv);
        }
    }
}

/// Non-zero inputs whose weight rows are requested ahead of their turn in
/// [`accumulate_rows_avx2`].
#[cfg(target_arch = "x86_64")]
const ROWS_AHEAD: usize = 4;

/// [`accumulate_rows`] compiled for AVX2 with fused multiply-adds (the default x86-64 target
/// vectorises 4 lanes wide, without FMA), requesting the weight rows of the next non-zero
/// inputs from memory while it works on this one. The first dense layer's ~470 non-zero inputs
/// (of 8,192) read 470 scattered rows of its 4 MB, which other processes push out of the caches
/// between frames. With the weights on huge pages (`Dense::w`) the requests take ~0.02 ms off
/// the layer's 0.11 (docs/benchmarks.md, "The first dense layer on huge pages"); the sums are
/// the same, bit for bit.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn accumulate_rows_avx2(x: &[f32], w: &[f32], out: &mut [f32]) {
    let n = out.len();
    // x[..scanned] has been looked at for rows to request; `requested` of those rows, all at or
    // after the current input, are not yet added.
    let (mut scanned, mut requested) = (0, 0);
    for (i, &xi) in x.iter().enumerate() {
        if xi == 0.0 {
            continue;
        }
        while requested < ROWS_AHEAD && scanned < x.len() {
            if x[scanned] != 0.0 {
                prefetch(&w[scanned * n..][..n]);
                requested += 1;
            }
            scanned += 1;
        }
        // Row i was the first of the requested ones.
        requested -= 1;
        out.iter_mut()
            .zip(&w[i * n..][..n])
            .for_each(|(o, &wv)| *o = xi.mul_add(wv, *o));
    }
}

/// Asks for the cache lines of `data` without waiting for them.
#[cfg(target_arch = "x86_64")]
fn prefetch(data: &[f32]) {
    use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
    const LINE: usize = 64;
    let start = data.as_ptr() as usize;
    let end = start + std::mem::size_of_val(data);
    for line in (start & !(LINE - 1)..end).step_by(LINE) {
        // SAFETY: a prefetch is a hint that never faults; every line holds some of `data`.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(line as *const i8) };
    }
}

/// burn's GRU (`reset_after` false, sigmoid gates, tanh candidate, no clipping):
/// z = σ(x Wz + h Uz), r = σ(x Wr + h Ur), n = tanh(x Wn + (r ⊙ h) Un), h' = (1 - z) n + z h,
/// each transform with its bias.
#[derive(Clone, Debug)]
struct HostGru {
    hidden: usize,
    /// The three gates' input transforms (z | r | n) over the frame's features.
    input: Dense,
    /// The input weights' last row: the action input.
    action_row: Vec<f32>,
    /// The hidden transforms of the update and reset gates (z | r).
    hidden_zr: Dense,
    /// The candidate's hidden transform.
    hidden_n: Dense,
}

impl HostGru {
    fn new(gru: &burn::nn::gru::Gru) -> Self {
        assert!(
            !gru.reset_after && gru.clip.is_none(),
            "the estimator's GRU"
        );
        let gates = [&gru.update_gate, &gru.reset_gate, &gru.new_gate];
        let join = |part: fn(&burn::nn::GateController) -> &Linear| {
            let layers: Vec<Dense> = gates.iter().map(|g| Dense::new(part(g))).collect();
            let (k, n) = (layers[0].k, layers.iter().map(|l| l.n).sum());
            let rows = (0..k).flat_map(|r| layers.iter().map(move |l| l.row(r)));
            let b = layers.iter().flat_map(|l| l.b.clone()).collect();
            Dense {
                k,
                n,
                w: HugePageBuf::from_rows(k * n, rows),
                b,
            }
        };
        let input = join(|g| &g.input_transform);
        let hidden_all = join(|g| &g.hidden_transform);
        let hidden = gru.d_hidden;
        let features = input.k - 1;
        let action_row = input.row(features).to_vec();
        let input = Dense {
            k: features,
            n: input.n,
            w: HugePageBuf::copy_of(&input.w[..features * input.n]),
            b: input.b,
        };
        Self {
            hidden,
            input,
            action_row,
            hidden_zr: hidden_all.columns(0..2 * hidden),
            hidden_n: hidden_all.columns(2 * hidden..3 * hidden),
        }
    }

    fn encode(&self, features: &[f32]) -> Box<[f32]> {
        let mut out = vec![0.0; self.input.n];
        self.input.apply(features, &mut out);
        out.into_boxed_slice()
    }

    /// The hidden state after `steps`, from zero.
    fn run<'a>(&self, steps: impl Iterator<Item = (&'a EncodedFrame, f32)>) -> Vec<f32> {
        let h_len = self.hidden;
        let mut h = vec![0.0f32; h_len];
        let mut zr = vec![0.0f32; 2 * h_len];
        let mut rh = vec![0.0f32; h_len];
        let mut n = vec![0.0f32; h_len];
        for (frame, action) in steps {
            let x = |i: usize| frame.0[i] + action * self.action_row[i];
            self.hidden_zr.apply(&h, &mut zr);
            for i in 0..h_len {
                zr[i] = sigmoid(x(i) + zr[i]);
                zr[h_len + i] = sigmoid(x(h_len + i) + zr[h_len + i]);
                rh[i] = zr[h_len + i] * h[i];
            }
            self.hidden_n.apply(&rh, &mut n);
            for i in 0..h_len {
                let candidate = (x(2 * h_len + i) + n[i]).tanh();
                let z = zr[i];
                h[i] = candidate * (1.0 - z) + z * h[i];
            }
        }
        h
    }
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::model::EstimatorConfig;

    /// burn's forward on one window against this path's, on random weights and frames.
    #[test]
    fn the_host_path_computes_burns_forward() {
        let device = Device::flex();
        device.seed(11);
        for config in EstimatorConfig::test_architectures() {
            let model = config.init(&device);
            let mut host = HostEstimator::new(&model);
            let frames: Vec<Frame64> = (0..4u32)
                .map(|f| std::array::from_fn(|i| ((i as u32 * 7919 + f * 104_729) % 251) as u8))
                .collect();
            let actions = [1.0f32, 0.0, 1.0, 0.5];
            let want = model.forward_window(&device, &frames, &actions);
            let encoded: Vec<EncodedFrame> = frames.iter().map(|f| host.encode(f)).collect();
            let got = host.estimate(encoded.iter().zip(actions));
            for d in 0..4 {
                assert!(
                    (got[d] - want[d]).abs() <= 1e-5 * (1.0 + want[d].abs()),
                    "dim {d}: {got:?} vs burn's {want:?}"
                );
            }
        }
    }

    /// Requesting rows ahead changes no bit: the AVX2 path against the same fused sums in
    /// order, on inputs from all-zero to dense, zeros at either end, and rows of odd widths.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn rows_requested_ahead_give_the_same_sums() {
        if !(std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")) {
            eprintln!("no AVX2/FMA here: nothing to compare");
            return;
        }
        let value = |i: usize| ((i * 7919) % 1009) as f32 / 1009.0 - 0.5;
        for (k, n) in [(8192, 128), (300, 64), (37, 13), (5, 4)] {
            let w: Vec<f32> = (0..k * n).map(value).collect();
            for every in [0, 1, 2, 17, 1000] {
                let x: Vec<f32> = (0..k)
                    .map(|i| match every {
                        0 => 0.0,
                        _ if i % every == every - 1 => value(i * 3),
                        _ => 0.0,
                    })
                    .collect();
                let mut want: Vec<f32> = (0..n).map(value).collect();
                let mut got = want.clone();
                for (&xi, row) in x.iter().zip(w.chunks_exact(n)) {
                    if xi != 0.0 {
                        want.iter_mut()
                            .zip(row)
                            .for_each(|(o, &wv)| *o = xi.mul_add(wv, *o));
                    }
                }
                // SAFETY: the CPU has the features (checked above).
                unsafe { accumulate_rows_avx2(&x, &w, &mut got) };
                let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "k {k}, n {n}, every {every}");
            }
        }
    }

    /// A NaN weight shows in the estimate (perception refuses it), as it does through burn.
    #[test]
    fn a_nan_weight_is_not_hidden_by_relu() {
        let device = Device::flex();
        let mut host = HostEstimator::new(&EstimatorConfig::new().init(&device));
        host.conv1.b.fill(f32::NAN);
        let frame: Frame64 = [128; FRAME_BYTES];
        let encoded = host.encode(&frame);
        let out = host.estimate(std::iter::repeat_n((&encoded, 1.0), 4));
        assert!(out.iter().all(|v| v.is_nan()), "{out:?}");
    }
}
