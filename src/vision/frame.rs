//! Frame types shared by the renderer, the decoders and the estimator.

use serde::{Deserialize, Serialize};

/// Side of the square frames the estimator consumes.
pub const FRAME_SIDE: usize = 64;
/// Bytes in one 64x64 RGB8 frame.
pub const FRAME_BYTES: usize = FRAME_SIDE * FRAME_SIDE * 3;

/// An 8-bit RGB image, rows top to bottom, pixels interleaved (HWC), no row padding.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Self {
        assert_eq!(data.len(), width * height * 3, "RGB8 buffer size");
        Self {
            width,
            height,
            data,
        }
    }

    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Reads a PNG (any colour type `image` decodes) into RGB8.
    pub fn load_png(path: &std::path::Path) -> anyhow::Result<Self> {
        use anyhow::Context;
        let img = image::open(path)
            .with_context(|| format!("cannot read image {}", path.display()))?
            .into_rgb8();
        let (w, h) = img.dimensions();
        Ok(Self::new(w as usize, h as usize, img.into_raw()))
    }

    pub fn save_png(&self, path: &std::path::Path) -> anyhow::Result<()> {
        use anyhow::Context;
        image::save_buffer(
            path,
            &self.data,
            self.width as u32,
            self.height as u32,
            image::ExtendedColorType::Rgb8,
        )
        .with_context(|| format!("cannot write {}", path.display()))
    }
}

/// A preprocessed estimator input: 64x64 RGB8 (HWC). Stored as bytes to keep datasets small;
/// [`to_chw_f32`] makes the network's 3x64x64 input in [0, 1].
pub type Frame64 = [u8; FRAME_BYTES];

/// Appends `frame` as CHW f32 in [0, 1] (division by 255, as the paper) to `out`.
pub fn to_chw_f32(frame: &[u8], out: &mut Vec<f32>) {
    debug_assert_eq!(frame.len(), FRAME_BYTES);
    const PLANE: usize = FRAME_SIDE * FRAME_SIDE;
    let start = out.len();
    out.resize(start + FRAME_BYTES, 0.0);
    let dst = &mut out[start..];
    for (i, px) in frame.chunks_exact(3).enumerate() {
        dst[i] = px[0] as f32 / 255.0;
        dst[PLANE + i] = px[1] as f32 / 255.0;
        dst[2 * PLANE + i] = px[2] as f32 / 255.0;
    }
}
