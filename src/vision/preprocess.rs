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
}

impl Preprocessor {
    pub fn new(crop: Option<Crop>) -> Self {
        Self {
            resizer: Resizer::new(),
            crop,
        }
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
        if w == FRAME_SIDE && h == FRAME_SIDE && self.crop.is_none() {
            out.copy_from_slice(&img.data);
            return Ok(());
        }
        let src = ImageRef::new(w as u32, h as u32, &img.data, PixelType::U8x3)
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
