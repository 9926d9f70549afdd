//! From any RGB8 image to the estimator's 64x64 input: optional crop, then area resize
//! (a box filter over the exact source footprint of each output pixel, like OpenCV's INTER_AREA).

use fast_image_resize::{
    FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer,
    images::{Image, ImageRef},
};

use super::encoding::{Crop, ImageError};
use super::frame::{FRAME_BYTES, FRAME_SIDE, Frame64, RgbImage};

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
        if window.is_some() {
            self.crop = None;
        }
        self.window = window;
        self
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
        let (mut data, mut sw, mut sh) = (&img.data[..], w, h);
        if let Some(win) = self.window.filter(|w| w.roll_deg != 0.0) {
            // Turned upright by bilinear sampling at about one sample per image pixel, then
            // area-resized like any frame.
            let (uw, uh) = upright(&win, img, &mut self.upright)?;
            (data, sw, sh) = (&self.upright[..], uw, uh);
        } else if let Some(win) = self.window {
            // Pad by repeating edge pixels where the window reaches past the image.
            let margin = [
                -win.x,
                -win.y,
                win.x + win.width - w as f64,
                win.y + win.height - h as f64,
            ]
            .into_iter()
            .fold(0.0f64, f64::max)
            .ceil() as usize;
            if margin > 0 {
                let (pw, ph) = (w + 2 * margin, h + 2 * margin);
                if margin > w.max(h) {
                    return Err(ImageError::WindowOutside {
                        margin,
                        width: w,
                        height: h,
                    });
                }
                self.padded.resize(pw * ph * 3, 0);
                for y in 0..ph {
                    let sy = y.saturating_sub(margin).min(h - 1);
                    for x in 0..pw {
                        let sx = x.saturating_sub(margin).min(w - 1);
                        let (d, s) = ((y * pw + x) * 3, (sy * w + sx) * 3);
                        self.padded[d..d + 3].copy_from_slice(&img.data[s..s + 3]);
                    }
                }
                (data, sw, sh) = (&self.padded[..], pw, ph);
            }
            let m = margin as f64;
            options = options.crop(win.x + m, win.y + m, win.width, win.height);
        }
        let src = ImageRef::new(sw as u32, sh as u32, data, PixelType::U8x3)
            .expect("RgbImage holds width x height x 3 bytes");
        let mut dst =
            Image::from_slice_u8(FRAME_SIDE as u32, FRAME_SIDE as u32, out, PixelType::U8x3)
                .expect("Frame64 holds 64 x 64 x 3 bytes");
        self.resizer
            .resize(&src, &mut dst, &options)
            .expect("pixel types match and sizes are non-zero");
        Ok(())
    }
}

/// Samples a rolled `win` of `img` upright into `out` (edge pixels repeated past the image);
/// returns its size.
fn upright(win: &Window, img: &RgbImage, out: &mut Vec<u8>) -> Result<(usize, usize), ImageError> {
    let (w, h) = (img.width, img.height);
    let corners = [
        (0.0, 0.0),
        (win.width, 0.0),
        (0.0, win.height),
        (win.width, win.height),
    ];
    let margin = corners
        .iter()
        .map(|&(u, v)| {
            let (x, y) = win.point(u, v);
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
