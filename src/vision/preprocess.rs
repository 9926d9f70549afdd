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
}

/// A region of an image in pixels, sub-pixel and unbounded: left, top, width, height.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Window {
    pub x: f64,
    pub y: f64,
    pub width: f64,
    pub height: f64,
}

impl Preprocessor {
    pub fn new(crop: Option<Crop>) -> Self {
        Self {
            resizer: Resizer::new(),
            crop,
            window: None,
            padded: Vec::new(),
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
        if let Some(win) = self.window {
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
