//! The estimator's two convolutions (3x3, stride 2, padding 1) as im2col + one matmul, in NHWC.
//!
//! Why: profiling training on burn's `flex` backend (`perf record` over `cartpole
//! train-estimator`, and `cartpole bench train-step`) put most of a step in `Conv2d`, above all
//! its weight gradient, which burn computes as a second convolution whose kernel is the whole
//! 32x32 output map. Written as nine strided slices, one concatenation and one matmul, the
//! forward and both gradients are plain GEMMs. The parameters stay burn `Conv2d`'s
//! (`[out, in, 3, 3]` + bias), so models train and load either way.

use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::ops::PadMode;

/// `conv` (3x3, stride 2, padding 1) on `x`: [N, H, W, C] -> [N, H/2, W/2, O] (H, W even).
pub fn conv3x3_s2_nhwc(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [n, h, w, c] = x.dims();
    debug_assert!(h % 2 == 0 && w % 2 == 0, "even input sizes");
    let weight = conv.weight.val();
    let o = weight.dims()[0];
    let (oh, ow) = (h / 2, w / 2);
    // Output row i reads input rows 2i-1, 2i, 2i+1: with even H the bottom padding row is never
    // read, so only the top and left are padded.
    let padded = x.pad([(1, 0), (1, 0), (0, 0)], PadMode::Constant(0.0));
    let (ph, pw) = (h + 1, w + 1);
    let index = patch_index(n, ph, pw, &padded.device());
    // One gather of pixel rows builds every patch: its gradient is one scatter-add.
    let rows = padded.reshape([n * ph * pw, c]);
    // Columns ordered (ky, kx, c), matching the weight permuted to [ky, kx, C, O].
    let patches = rows.select(0, index).reshape([n * oh * ow, 9 * c]);
    let w_mat = weight.permute([2, 3, 1, 0]).reshape([9 * c, o]);
    let mut out = patches.matmul(w_mat);
    if let Some(b) = &conv.bias {
        out = out + b.val().unsqueeze_dim(0);
    }
    out.reshape([n, oh, ow, o])
}

/// Index tensors by (batch, padded height, padded width) and device, most recent last. The index
/// depends on nothing else, and rebuilding it is a host loop and an upload on every call: per
/// frame when streaming, 1.2 M entries per training step.
type IndexCache = Vec<((usize, usize, usize), Device, Tensor<1, Int>)>;

thread_local! {
    static PATCH_INDEX: std::cell::RefCell<IndexCache> = const { std::cell::RefCell::new(Vec::new()) };
}

/// The gather index for a padded [N, PH, PW] grid (stride 2, 3x3 taps), built once per shape.
fn patch_index(n: usize, ph: usize, pw: usize, device: &Device) -> Tensor<1, Int> {
    const KEEP: usize = 8;
    PATCH_INDEX.with_borrow_mut(|cache| {
        let key = (n, ph, pw);
        if let Some(i) = cache.iter().position(|(k, d, _)| *k == key && d == device) {
            let hit = cache.remove(i);
            let index = hit.2.clone();
            cache.push(hit);
            return index;
        }
        let (oh, ow) = ((ph - 1) / 2, (pw - 1) / 2);
        let index = Tensor::<1, Int>::from_data(
            TensorData::new(patch_rows(n, ph, pw, oh, ow), [n * oh * ow * 9]),
            device,
        );
        if cache.len() == KEEP {
            cache.remove(0);
        }
        cache.push((key, device.clone(), index.clone()));
        index
    })
}

/// For each output pixel (n, i, j) and tap (ky, kx), in that order, the row of the padded
/// [N, PH, PW] pixel grid it reads: (2i + ky, 2j + kx).
fn patch_rows(n: usize, ph: usize, pw: usize, oh: usize, ow: usize) -> Vec<i64> {
    let mut idx = Vec::with_capacity(n * oh * ow * 9);
    for b in 0..n {
        for i in 0..oh {
            for j in 0..ow {
                for ky in 0..3 {
                    let base = (b * ph + 2 * i + ky) * pw + 2 * j;
                    idx.extend((0..3).map(|kx| (base + kx) as i64));
                }
            }
        }
    }
    idx
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::PaddingConfig2d;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::Distribution;

    #[test]
    fn equals_burns_conv2d_forward_and_gradients() {
        let device = Device::flex().autodiff();
        device.seed(3);
        let conv = Conv2dConfig::new([5, 7], [3, 3])
            .with_stride([2, 2])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&device);
        let x: Tensor<4> =
            Tensor::random([2, 5, 12, 10], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let reference = conv.forward(x.clone());
        let ours = conv3x3_s2_nhwc(&conv, x.clone().permute([0, 2, 3, 1])).permute([0, 3, 1, 2]);
        assert_eq!(ours.dims(), reference.dims());
        let diff = (ours.clone() - reference.clone())
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(diff < 1e-5, "forward differs by {diff}");
        // A second call takes the cached index and gives the same result.
        let again = conv3x3_s2_nhwc(&conv, x.clone().permute([0, 2, 3, 1])).permute([0, 3, 1, 2]);
        let same = (again - ours.clone()).abs().max().into_scalar::<f32>();
        assert_eq!(same, 0.0);

        // Same loss through both: the gradients of the input, weight and bias agree.
        let probe: Tensor<4> = Tensor::random(reference.dims(), Distribution::Default, &device);
        let g_ref = (reference * probe.clone()).sum().backward();
        let g_ours = (ours * probe).sum().backward();
        let close = |a: Tensor<4>, b: Tensor<4>, what: &str| {
            let d = (a - b).abs().max().into_scalar::<f32>();
            assert!(d < 1e-4, "{what} gradient differs by {d}");
        };
        close(x.grad(&g_ref).unwrap(), x.grad(&g_ours).unwrap(), "input");
        close(
            conv.weight.val().grad(&g_ref).unwrap(),
            conv.weight.val().grad(&g_ours).unwrap(),
            "weight",
        );
        let b = conv.bias.as_ref().unwrap().val();
        let db = (b.grad(&g_ref).unwrap() - b.grad(&g_ours).unwrap())
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(db < 1e-4, "bias gradient differs by {db}");
    }
}
