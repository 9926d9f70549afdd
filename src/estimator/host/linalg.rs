//! The host path's kernels: matrix products as SGEMMs (matrixmultiply picks AVX2/FMA kernels at
//! run time) on row-major buffers or their transposes, and the 3x3 / stride 2 / padding 1 patch
//! layout of its convolutions, both ways.

/// A row-major matrix, or (`t`) the transpose of one.
#[derive(Clone, Copy)]
pub(super) struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    t: bool,
}

pub(super) fn mat(data: &[f32], rows: usize, cols: usize) -> Mat<'_> {
    // Checked in release builds too: `gemm`'s unsafe call relies on it.
    assert!(data.len() >= rows * cols, "{} < {rows}x{cols}", data.len());
    Mat {
        data,
        rows,
        cols,
        t: false,
    }
}

impl<'a> Mat<'a> {
    pub fn t(self) -> Mat<'a> {
        Mat { t: !self.t, ..self }
    }

    /// Logical shape and (row, column) strides.
    fn shape(&self) -> (usize, usize, isize, isize) {
        let ld = self.cols as isize;
        if self.t {
            (self.cols, self.rows, 1, ld)
        } else {
            (self.rows, self.cols, ld, 1)
        }
    }
}

/// `out = x W + b` for `rows` rows of `x` (`[rows, k]`), `W` row-major `[k, b.len()]`.
pub(super) fn affine_rows(x: &[f32], rows: usize, w: &[f32], b: &[f32], out: &mut [f32]) {
    let (k, n) = (w.len() / b.len(), b.len());
    let out = &mut out[..rows * n];
    for row in out.chunks_exact_mut(n) {
        row.copy_from_slice(b);
    }
    gemm(mat(x, rows, k), mat(w, k, n), 1.0, out);
}

/// `c = a b + beta c`, `c` row-major `[a's rows, b's columns]`.
pub(super) fn gemm(a: Mat, b: Mat, beta: f32, c: &mut [f32]) {
    let (m, k, rsa, csa) = a.shape();
    let (k2, n, rsb, csb) = b.shape();
    assert_eq!(k, k2, "inner dimensions");
    assert!(c.len() >= m * n, "output {} < {m}x{n}", c.len());
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the strides address within each slice (checked above and in `mat`).
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.data.as_ptr(),
            rsa,
            csa,
            b.data.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// The 3x3, stride 2, padding 1 patches of one `side`² map of `c` channels: rows (i, j),
/// columns (ky, kx, c), as [`HostConv`]'s weights are ordered. `pixel(y, x, dst)` writes input
/// pixel (y, x)'s channels.
pub(super) fn im2col(
    side: usize,
    c: usize,
    patches: &mut [f32],
    mut pixel: impl FnMut(usize, usize, &mut [f32]),
) {
    let out_side = side / 2;
    let k = 9 * c;
    for i in 0..out_side {
        for j in 0..out_side {
            let patch = &mut patches[(i * out_side + j) * k..][..k];
            for ky in 0..3 {
                for kx in 0..3 {
                    let dst = &mut patch[(ky * 3 + kx) * c..][..c];
                    // Row and column -1 are the padding (even sizes never read the far side's).
                    match ((2 * i + ky).checked_sub(1), (2 * j + kx).checked_sub(1)) {
                        (Some(y), Some(x)) => pixel(y, x, dst),
                        _ => dst.fill(0.0),
                    }
                }
            }
        }
    }
}

/// The inverse of [`im2col`] for gradients: each patch column added back to the pixel it read.
pub(super) fn col2im_add(side: usize, c: usize, patches: &[f32], map: &mut [f32]) {
    let out_side = side / 2;
    let k = 9 * c;
    for i in 0..out_side {
        for j in 0..out_side {
            let patch = &patches[(i * out_side + j) * k..][..k];
            for ky in 0..3 {
                let Some(y) = (2 * i + ky).checked_sub(1) else {
                    continue;
                };
                for kx in 0..3 {
                    let Some(x) = (2 * j + kx).checked_sub(1) else {
                        continue;
                    };
                    map[(y * side + x) * c..][..c]
                        .iter_mut()
                        .zip(&patch[(ky * 3 + kx) * c..][..c])
                        .for_each(|(m, g)| *m += g);
                }
            }
        }
    }
}
