//! From any RGB8 image to the estimator's 64x64 input: optional crop, then area resize
//! (a box filter over the exact source footprint of each output pixel, like OpenCV's INTER_AREA).

use fast_image_resize::{
    FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer,
    images::{Image, ImageRef},
};

use super::encoding::{Crop, ImageError};
use super::frame::{FRAME_BYTES, FRAME_SIDE, Frame64, RgbImage};

/// The estimator's input size, as (width, height).
const FRAME: (usize, usize) = (FRAME_SIDE, FRAME_SIDE);

/// Reusable preprocessing state (the resizer keeps its buffers between frames).
pub struct Preprocessor {
    resizer: Resizer,
    crop: Option<Crop>,
    /// A calibrated camera's view: the region (sub-pixel, possibly reaching past the image,
    /// where edge pixels are repeated) that looks like the reference camera's whole image.
    window: Option<Window>,
    padded: Vec<u8>,
    /// A rolled window's view, upright, at the image's own resolution.
    upright: Vec<u8>,
}

/// A region of an image in pixels, sub-pixel and unbounded: left, top, width, height, and a
/// roll: its sides turned counter-clockwise (as seen) by `roll_deg` about its top-left corner,
/// for a camera rolled about its axis.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Window {
    pub x: f64,
    pub y: f64,
    pub width: f64,
    pub height: f64,
    #[serde(default)]
    pub roll_deg: f64,
}

impl Window {
    /// The image point at window coordinates (`u` along its top side, `v` down its left side),
    /// in pixels of the image.
    pub fn point(&self, u: f64, v: f64) -> (f64, f64) {
        let (sin, cos) = self.roll_deg.to_radians().sin_cos();
        (self.x + u * cos + v * sin, self.y - u * sin + v * cos)
    }

    /// Its four corners in the image (top-left, top-right, bottom-left, bottom-right).
    fn corners(&self) -> [(f64, f64); 4] {
        [
            self.point(0.0, 0.0),
            self.point(self.width, 0.0),
            self.point(0.0, self.height),
            self.point(self.width, self.height),
        ]
    }
}

/// What turns a camera's image into the estimator's 64x64 input: a [`Preprocessor`], or a
/// front end that also learns from the frames it sees (the perception layer's `CameraFront`).
pub trait FrameFront: Send {
    fn to_frame64_into(&mut self, img: &RgbImage, out: &mut Frame64) -> Result<(), ImageError>;

    /// Whether what it makes of a camera's frame changed since the last call (a new window, a
    /// new fit of the wall): the frames before were made another way.
    fn take_view_change(&mut self) -> bool {
        false
    }
}

impl FrameFront for Preprocessor {
    fn to_frame64_into(&mut self, img: &RgbImage, out: &mut Frame64) -> Result<(), ImageError> {
        Preprocessor::to_frame64_into(self, img, out)
    }
}

impl Preprocessor {
    pub fn new(crop: Option<Crop>) -> Self {
        Self {
            resizer: Resizer::new(),
            crop,
            window: None,
            padded: Vec::new(),
            upright: Vec::new(),
        }
    }

    /// Looks through a calibrated window instead of a crop.
    pub fn with_window(mut self, window: Option<Window>) -> Self {
        self.set_window(window);
        self
    }

    /// Looks through `window` from the next frame on (a crop stays where there is none).
    pub fn set_window(&mut self, window: Option<Window>) {
        if window.is_some() {
            self.crop = None;
        }
        self.window = window;
    }

    /// Crop (if set) and area-resize to 64x64 RGB8.
    pub fn to_frame64(&mut self, img: &RgbImage) -> Result<Frame64, ImageError> {
        let mut out = [0u8; FRAME_BYTES];
        self.to_frame64_into(img, &mut out)?;
        Ok(out)
    }

    pub fn to_frame64_into(&mut self, img: &RgbImage, out: &mut Frame64) -> Result<(), ImageError> {
        let (w, h) = (img.width, img.height);
        if w == 0 || h == 0 {
            return Err(ImageError::ZeroSize {
                width: w as u32,
                height: h as u32,
            });
        }
        let mut options = ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::Box));
        if let Some(c) = self.crop {
            if c.x + c.width > w || c.y + c.height > h {
                return Err(ImageError::CropOutside {
                    crop: c,
                    width: w,
                    height: h,
                });
            }
            options = options.crop(c.x as f64, c.y as f64, c.width as f64, c.height as f64);
        }
        if w == FRAME_SIDE && h == FRAME_SIDE && self.crop.is_none() && self.window.is_none() {
            out.copy_from_slice(&img.data);
            return Ok(());
        }
        if let Some(win) = self.window.filter(|w| w.roll_deg != 0.0) {
            if upright_reduced(
                &win,
                img,
                &mut self.resizer,
                &mut self.padded,
                &mut self.upright,
                out,
            )? {
                return Ok(());
            }
            // A small window: turned upright by bilinear sampling at about one sample per image
            // pixel, then area-resized like any frame.
            let (uw, uh) = upright(&win, img, &mut self.upright)?;
            resize_into(
                &mut self.resizer,
                &self.upright,
                (uw, uh),
                &options,
                out,
                FRAME,
            );
            return Ok(());
        }
        if let Some(win) = self.window {
            return area_resize_window(&win, img, &mut self.resizer, &mut self.padded, out, FRAME);
        }
        resize_into(&mut self.resizer, &img.data, (w, h), &options, out, FRAME);
        Ok(())
    }
}

/// Area-resizes the RGB8 image `data` (`w` x `h`) to the `ow` x `oh` `out`, as `options` say.
fn resize_into(
    resizer: &mut Resizer,
    data: &[u8],
    (w, h): (usize, usize),
    options: &ResizeOptions,
    out: &mut [u8],
    (ow, oh): (usize, usize),
) {
    let src = ImageRef::new(w as u32, h as u32, data, PixelType::U8x3)
        .expect("the source holds width x height x 3 bytes");
    let mut dst = Image::from_slice_u8(ow as u32, oh as u32, out, PixelType::U8x3)
        .expect("the destination holds ow x oh x 3 bytes");
    resizer
        .resize(&src, &mut dst, options)
        .expect("pixel types match and sizes are non-zero");
}

/// Area-resizes the (unrolled) region `win` of `img` to `ow` x `oh` into `out`, repeating edge
/// pixels where the region reaches past the image.
fn area_resize_window(
    win: &Window,
    img: &RgbImage,
    resizer: &mut Resizer,
    padded: &mut Vec<u8>,
    out: &mut [u8],
    (ow, oh): (usize, usize),
) -> Result<(), ImageError> {
    let (w, h) = (img.width, img.height);
    let margin = [
        -win.x,
        -win.y,
        win.x + win.width - w as f64,
        win.y + win.height - h as f64,
    ]
    .into_iter()
    .fold(0.0f64, f64::max)
    .ceil() as usize;
    let (mut data, mut sw, mut sh) = (&img.data[..], w, h);
    if margin > 0 {
        let (pw, ph) = (w + 2 * margin, h + 2 * margin);
        if margin > w.max(h) {
            return Err(ImageError::WindowOutside {
                margin,
                width: w,
                height: h,
            });
        }
        padded.resize(pw * ph * 3, 0);
        // Row by row: the image row copied whole, its end pixels repeated into the margins.
        for (y, row) in padded.chunks_exact_mut(pw * 3).enumerate() {
            let sy = y.saturating_sub(margin).min(h - 1);
            let src = &img.data[sy * w * 3..][..w * 3];
            let (left, rest) = row.split_at_mut(margin * 3);
            let (middle, right) = rest.split_at_mut(w * 3);
            middle.copy_from_slice(src);
            left.chunks_exact_mut(3)
                .for_each(|px| px.copy_from_slice(&src[..3]));
            right
                .chunks_exact_mut(3)
                .for_each(|px| px.copy_from_slice(&src[(w - 1) * 3..]));
        }
        (data, sw, sh) = (&padded[..], pw, ph);
    }
    let m = margin as f64;
    let options = ResizeOptions::new()
        .resize_alg(ResizeAlg::Convolution(FilterType::Box))
        .crop(win.x + m, win.y + m, win.width, win.height);
    resize_into(resizer, data, (sw, sh), &options, out, (ow, oh));
    Ok(())
}

/// Samples per output pixel and axis when a rolled window is turned upright at reduced size.
/// Measured through the eight gymnasium cameras' calibrated (rolled) windows: 4 leaves the
/// any-camera estimator's RMSE % where the exact path has it (theta 2.45 / theta_dot 2.93 on
/// average, against 2.55 / 2.92); 2 is 1.7x faster again but costs theta_dot 0.07.
const UPRIGHT_SUPERSAMPLING: usize = 4;

/// A rolled `win` of `img`, turned upright, into the 64x64 `out` at half the exact path's cost
/// or less: the window's bounding box is area-resized to an intermediate image of
/// `UPRIGHT_SUPERSAMPLING` pixels per output pixel (the same scale on both axes, so the roll
/// stays a rotation), the window is sampled upright from it bilinearly at that density, and each
/// output pixel averages its samples. Returns false, doing nothing, when the window is too small
/// for that (a side under `UPRIGHT_SUPERSAMPLING` x 64 image pixels): then the exact path runs.
fn upright_reduced(
    win: &Window,
    img: &RgbImage,
    resizer: &mut Resizer,
    padded: &mut Vec<u8>,
    reduced: &mut Vec<u8>,
    out: &mut Frame64,
) -> Result<bool, ImageError> {
    let samples = UPRIGHT_SUPERSAMPLING * FRAME_SIDE;
    // Image pixels per intermediate pixel.
    let scale = win.width.min(win.height) / samples as f64;
    if scale <= 1.0 {
        return Ok(false);
    }
    // The bounding box, one intermediate pixel wider on each side for the bilinear taps.
    let (mut x0, mut y0, mut x1, mut y1) = (f64::INFINITY, f64::INFINITY, f64::MIN, f64::MIN);
    for (x, y) in win.corners() {
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    let (x0, y0, x1, y1) = (x0 - scale, y0 - scale, x1 + scale, y1 + scale);
    let (rw, rh) = (((x1 - x0) / scale).ceil(), ((y1 - y0) / scale).ceil());
    let region = Window {
        x: x0,
        y: y0,
        width: rw * scale,
        height: rh * scale,
        roll_deg: 0.0,
    };
    let (rw, rh) = (rw as usize, rh as usize);
    reduced.resize(rw * rh * 3, 0);
    area_resize_window(&region, img, resizer, padded, reduced, (rw, rh))?;
    // Sample (a, b) sits at window coordinates ((a + 0.5) su, (b + 0.5) sv); in intermediate
    // pixels (relative to pixel centres) a row starts at its first sample and steps by a
    // constant, as in `upright`.
    let (su, sv) = (win.width / samples as f64, win.height / samples as f64);
    let (sin, cos) = win.roll_deg.to_radians().sin_cos();
    let (step_x, step_y) = ((su * cos / scale) as f32, (-su * sin / scale) as f32);
    let (max_x, max_y) = (rw as isize - 1, rh as isize - 1);
    let k = UPRIGHT_SUPERSAMPLING;
    let per_cell = (k * k) as f32;
    // One output row's sums, over its k rows of samples.
    let mut sums = [[0.0f32; 3]; FRAME_SIDE];
    for b in 0..samples {
        let (x, y) = win.point(0.5 * su, (b as f64 + 0.5) * sv);
        // Shifted positive, so truncation is the floor (no libm call per sample); the bounding
        // box keeps every position above -1.
        const OFFSET: f32 = 16.0;
        let (mut x, mut y) = (
            ((x - x0) / scale - 0.5) as f32 + OFFSET,
            ((y - y0) / scale - 0.5) as f32 + OFFSET,
        );
        for a in 0..samples {
            let (xt, yt) = (x as isize, y as isize);
            let (fx, fy) = (x - xt as f32, y - yt as f32);
            let (xi, yi) = (xt - OFFSET as isize, yt - OFFSET as isize);
            let xa = xi.clamp(0, max_x) as usize;
            let xb = (xi + 1).clamp(0, max_x) as usize;
            let ya = yi.clamp(0, max_y) as usize * rw;
            let yb = (yi + 1).clamp(0, max_y) as usize * rw;
            let (ta, tb) = (
                &reduced[(ya + xa) * 3..][..3],
                &reduced[(ya + xb) * 3..][..3],
            );
            let (tc, td) = (
                &reduced[(yb + xa) * 3..][..3],
                &reduced[(yb + xb) * 3..][..3],
            );
            let cell = &mut sums[a / k];
            for c in 0..3 {
                let top = ta[c] as f32 + (tb[c] as f32 - ta[c] as f32) * fx;
                let bottom = tc[c] as f32 + (td[c] as f32 - tc[c] as f32) * fx;
                cell[c] += top + (bottom - top) * fy;
            }
            x += step_x;
            y += step_y;
        }
        if b % k == k - 1 {
            let row = &mut out[(b / k) * FRAME_SIDE * 3..][..FRAME_SIDE * 3];
            for (px, cell) in row.chunks_exact_mut(3).zip(&mut sums) {
                for (o, v) in px.iter_mut().zip(cell.iter_mut()) {
                    *o = (*v / per_cell).round() as u8;
                    *v = 0.0;
                }
            }
        }
    }
    Ok(true)
}

/// Samples a rolled `win` of `img` upright into `out` (edge pixels repeated past the image);
/// returns its size.
fn upright(win: &Window, img: &RgbImage, out: &mut Vec<u8>) -> Result<(usize, usize), ImageError> {
    let (w, h) = (img.width, img.height);
    let margin = win
        .corners()
        .into_iter()
        .map(|(x, y)| {
            [-x, -y, x - w as f64, y - h as f64]
                .into_iter()
                .fold(0.0f64, f64::max)
        })
        .fold(0.0f64, f64::max)
        .ceil() as usize;
    if margin > w.max(h) || !(win.width >= 1.0 && win.height >= 1.0) {
        return Err(ImageError::WindowOutside {
            margin,
            width: w,
            height: h,
        });
    }
    let (ow, oh) = (win.width.round() as usize, win.height.round() as usize);
    let (su, sv) = (win.width / ow as f64, win.height / oh as f64);
    let (sin, cos) = win.roll_deg.to_radians().sin_cos();
    out.resize(ow * oh * 3, 0);
    // One sample's step along a row, in image pixels (each row starts at `Window::point`);
    // positions are relative to pixel centres (at +0.5), so a sample's integer part is its
    // top-left tap.
    let (step_x, step_y) = ((su * cos) as f32, (-su * sin) as f32);
    let (wi, hi) = (w as i32, h as i32);
    let data = &img.data[..];
    const OFFSET: f32 = 8192.0;
    for j in 0..oh {
        let v = (j as f64 + 0.5) * sv;
        let (x, y) = win.point(0.5 * su, v);
        // Shifted positive, so truncation is the floor (no libm call per sample); the margin
        // check above keeps every position above -OFFSET.
        let (mut x, mut y) = ((x - 0.5) as f32 + OFFSET, (y - 0.5) as f32 + OFFSET);
        let row = &mut out[j * ow * 3..(j + 1) * ow * 3];
        for px in row.chunks_exact_mut(3) {
            let (xt, yt) = (x as i32, y as i32);
            // Weights in 1/256ths: the interpolation in integers.
            let fx = ((x - xt as f32) * 256.0) as u32;
            let fy = ((y - yt as f32) * 256.0) as u32;
            let (x0, y0) = (xt - OFFSET as i32, yt - OFFSET as i32);
            // The taps, edge pixels repeated outside the image (inside: the clamps change nothing).
            let xa = x0.clamp(0, wi - 1) as usize;
            let xb = (x0 + 1).clamp(0, wi - 1) as usize;
            let ya = y0.clamp(0, hi - 1) as usize * w;
            let yb = (y0 + 1).clamp(0, hi - 1) as usize * w;
            let (a, b, c, d) = ((ya + xa) * 3, (ya + xb) * 3, (yb + xa) * 3, (yb + xb) * 3);
            let (ta, tb) = (&data[a..a + 3], &data[b..b + 3]);
            let (tc, td) = (&data[c..c + 3], &data[d..d + 3]);
            for k in 0..3 {
                let top = ta[k] as u32 * (256 - fx) + tb[k] as u32 * fx;
                let bottom = tc[k] as u32 * (256 - fx) + td[k] as u32 * fx;
                px[k] = ((top * (256 - fy) + bottom * fy + (1 << 15)) >> 16) as u8;
            }
            x += step_x;
            y += step_y;
        }
    }
    Ok((ow, oh))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_image_stays_uniform() {
        let img = RgbImage::new(600, 400, [10u8, 20, 30].repeat(600 * 400));
        let f = Preprocessor::new(None).to_frame64(&img).unwrap();
        assert!(f.chunks_exact(3).all(|p| p == [10, 20, 30]));
    }

    #[test]
    fn area_resize_averages_blocks() {
        // 128x128 with the left half black, right half white: 64x64 keeps the split exactly.
        let mut data = vec![0u8; 128 * 128 * 3];
        for y in 0..128 {
            for x in 64..128 {
                data[(y * 128 + x) * 3..][..3].copy_from_slice(&[255; 3]);
            }
        }
        let f = Preprocessor::new(None)
            .to_frame64(&RgbImage::new(128, 128, data))
            .unwrap();
        assert_eq!(&f[..3], &[0, 0, 0]);
        assert_eq!(&f[(63) * 3..][..3], &[255, 255, 255]);
        assert_eq!(&f[31 * 3..][..3], &[0, 0, 0]);
        assert_eq!(&f[32 * 3..][..3], &[255, 255, 255]);
    }

    /// A 600x400 scene with edges at every scale: a checker wall, a dark bar and a thin line.
    fn scene() -> RgbImage {
        let (w, h) = (600, 400);
        let mut data = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let checker = if (x / 37 + y / 23) % 2 == 0 { 200 } else { 90 };
                let px = if (280..330).contains(&y) && (250..300).contains(&x) {
                    [0, 0, 0]
                } else if y == 300 {
                    [10, 10, 10]
                } else if (x as i64 - 2 * y as i64 + 100).abs() < 4 {
                    [202, 152, 101]
                } else {
                    [checker, checker + 30, 255 - checker]
                };
                data[(y * w + x) * 3..][..3].copy_from_slice(&px);
            }
        }
        RgbImage::new(w, h, data)
    }

    fn mean_difference(a: &Frame64, b: &Frame64) -> f64 {
        a.iter()
            .zip(b.iter())
            .map(|(&x, &y)| (x as f64 - y as f64).abs())
            .sum::<f64>()
            / a.len() as f64
    }

    /// The exact path: upright at one sample per image pixel, then the area resize.
    fn exact_upright(win: &Window, img: &RgbImage) -> Frame64 {
        let mut upright_px = Vec::new();
        let (uw, uh) = upright(win, img, &mut upright_px).unwrap();
        Preprocessor::new(None)
            .to_frame64(&RgbImage::new(uw, uh, upright_px))
            .unwrap()
    }

    /// Bounds measured on this high-contrast scene (a 110-level checker edge every 3-6 output
    /// pixels): the reduced path blurs an edge by up to about one intermediate pixel more than
    /// the exact one.
    #[test]
    fn a_rolled_window_at_reduced_size_matches_the_exact_sampling() {
        let img = scene();
        let win = |roll_deg| Window {
            x: -4.1,
            y: 16.0,
            width: 584.8,
            height: 389.9,
            roll_deg,
        };
        let through = |w: Window| {
            Preprocessor::new(None)
                .with_window(Some(w))
                .to_frame64(&img)
                .unwrap()
        };
        // Barely rolled, both paths against the area resize of the unrolled window (1.74 and
        // 1.07 levels when measured).
        let area = through(win(0.0));
        let fast = through(win(0.001));
        assert!(mean_difference(&fast, &area) < 2.0);
        assert!(mean_difference(&exact_upright(&win(0.001), &img), &area) < 1.5);
        for roll_deg in [-2.0, 0.4, 1.55] {
            let d = mean_difference(
                &through(win(roll_deg)),
                &exact_upright(&win(roll_deg), &img),
            );
            // 2.12-2.24 levels when measured.
            assert!(d < 2.5, "roll {roll_deg}: mean difference {d:.2} levels");
        }
    }

    #[test]
    fn a_small_rolled_window_is_sampled_exactly() {
        let img = scene();
        let win = Window {
            x: 200.0,
            y: 150.0,
            width: 120.0,
            height: 100.0,
            roll_deg: 1.0,
        };
        let got = Preprocessor::new(None)
            .with_window(Some(win))
            .to_frame64(&img)
            .unwrap();
        assert_eq!(got, exact_upright(&win, &img));
    }

    #[test]
    fn crop_must_fit() {
        let img = RgbImage::new(10, 10, vec![0; 300]);
        let mut p = Preprocessor::new(Some(Crop {
            x: 5,
            y: 5,
            width: 6,
            height: 2,
        }));
        assert!(matches!(
            p.to_frame64(&img),
            Err(ImageError::CropOutside { .. })
        ));
        let mut p = Preprocessor::new(Some(Crop {
            x: 5,
            y: 5,
            width: 5,
            height: 5,
        }));
        assert!(p.to_frame64(&img).is_ok());
    }
}
