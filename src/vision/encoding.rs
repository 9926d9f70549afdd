//! Decoding of `sensor_msgs/Image` payloads into RGB8, with every inconsistency reported as a
//! typed error rather than a panic: the estimator node must survive any camera.

use super::frame::RgbImage;

/// Largest side we accept; anything bigger is a corrupt header, not a camera.
pub const MAX_SIDE: u32 = 16_384;
/// Largest payload we accept (a 16384 x 16384 x 4 image would be 1 GiB).
pub const MAX_BYTES: usize = 256 * 1024 * 1024;

/// The encodings we decode (names as in ROS 2 `sensor_msgs/image_encodings.hpp`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    Rgb8,
    Bgr8,
    Rgba8,
    Bgra8,
    Mono8,
    Mono16,
    Rgb16,
    Bgr16,
}

impl Encoding {
    pub const SUPPORTED: &'static str = "rgb8, bgr8, rgba8, bgra8, mono8, mono16, rgb16, bgr16";

    pub fn parse(name: &str) -> Result<Self, ImageError> {
        Ok(match name {
            "rgb8" | "8UC3" => Encoding::Rgb8,
            "bgr8" => Encoding::Bgr8,
            "rgba8" | "8UC4" => Encoding::Rgba8,
            "bgra8" => Encoding::Bgra8,
            "mono8" | "8UC1" => Encoding::Mono8,
            "mono16" | "16UC1" => Encoding::Mono16,
            "rgb16" => Encoding::Rgb16,
            "bgr16" => Encoding::Bgr16,
            other => return Err(ImageError::UnsupportedEncoding(other.to_string())),
        })
    }

    pub fn bytes_per_pixel(self) -> usize {
        match self {
            Encoding::Mono8 => 1,
            Encoding::Mono16 => 2,
            Encoding::Rgb8 | Encoding::Bgr8 => 3,
            Encoding::Rgba8 | Encoding::Bgra8 => 4,
            Encoding::Rgb16 | Encoding::Bgr16 => 6,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    #[error("unsupported image encoding {0:?} (supported: {supported})", supported = Encoding::SUPPORTED)]
    UnsupportedEncoding(String),
    #[error("image has zero size ({width}x{height})")]
    ZeroSize { width: u32, height: u32 },
    #[error("image size {width}x{height} exceeds the {MAX_SIDE}-pixel limit per side")]
    TooLarge { width: u32, height: u32 },
    #[error("image size {width}x{height} exceeds the limit of {limit} pixels")]
    TooManyPixels { width: u32, height: u32, limit: u64 },
    #[error("is_bigendian = {0} (must be 0 or 1)")]
    BadEndianFlag(u8),
    #[error("row step {step} is smaller than width {width} x {bpp} bytes per pixel")]
    StepTooSmall { step: u32, width: u32, bpp: usize },
    #[error("image data has {actual} bytes but step {step} x height {height} needs {expected}")]
    DataLength {
        actual: usize,
        expected: usize,
        step: u32,
        height: u32,
    },
    #[error(
        "the calibrated window reaches {margin} px past the {width}x{height} image (a calibration of another camera?)"
    )]
    WindowOutside {
        margin: usize,
        width: usize,
        height: usize,
    },
    #[error("unsupported compressed format {0:?} (supported: jpeg, png)")]
    UnsupportedFormat(String),
    #[error("corrupt compressed image ({codec}): {message}")]
    CorruptCompressed { codec: String, message: String },
    #[error("crop {crop:?} does not fit in the {width}x{height} image")]
    CropOutside {
        crop: Crop,
        width: usize,
        height: usize,
    },
}

impl ImageError {
    /// A short, stable name of the problem (the key nodes count rejections under).
    pub fn reason(&self) -> &'static str {
        match self {
            ImageError::UnsupportedEncoding(_) => "unsupported encoding",
            ImageError::ZeroSize { .. } => "zero image size",
            ImageError::TooLarge { .. } => "image too large",
            ImageError::TooManyPixels { .. } => "image over the pixel limit",
            ImageError::BadEndianFlag(_) => "bad is_bigendian flag",
            ImageError::StepTooSmall { .. } => "row step too small",
            ImageError::DataLength { .. } => "data length mismatch",
            ImageError::CropOutside { .. } => "crop outside the image",
            ImageError::UnsupportedFormat(_) => "unsupported compressed format",
            ImageError::WindowOutside { .. } => "calibrated window outside the image",
            ImageError::CorruptCompressed { .. } => "corrupt compressed image",
        }
    }
}

/// A borrowed view of a `sensor_msgs/Image`.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    pub width: u32,
    pub height: u32,
    pub encoding: &'a str,
    pub is_bigendian: bool,
    pub step: u32,
    pub data: &'a [u8],
}

/// A region of interest in pixels: `x`, `y` of the top-left corner, then width and height.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Crop {
    pub x: usize,
    pub y: usize,
    pub width: usize,
    pub height: usize,
}

impl std::str::FromStr for Crop {
    type Err = String;
    /// `X,Y,W,H` in pixels.
    fn from_str(s: &str) -> Result<Self, String> {
        let v: Vec<usize> = s
            .split(',')
            .map(|p| p.trim().parse::<usize>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("crop must be X,Y,W,H in pixels: {e}"))?;
        match v[..] {
            [x, y, width, height] if width > 0 && height > 0 => Ok(Crop {
                x,
                y,
                width,
                height,
            }),
            _ => Err(format!("crop must be X,Y,W,H with W, H > 0, got {s:?}")),
        }
    }
}

/// Checks the header against the payload, then converts to RGB8 (dropping alpha, taking the
/// high byte of 16-bit channels).
pub fn decode(img: &ImageView<'_>) -> Result<RgbImage, ImageError> {
    let (enc, row_bytes) = check(img)?;
    Ok(convert(img, enc, row_bytes))
}

/// The conversion of a checked image.
fn convert(img: &ImageView<'_>, enc: Encoding, row_bytes: usize) -> RgbImage {
    let (w, h) = (img.width, img.height);
    let mut out = Vec::with_capacity(w as usize * h as usize * 3);
    // The high byte of a 16-bit sample: byte 0 when big-endian, byte 1 when little-endian.
    let hi = usize::from(!img.is_bigendian);
    for row in img.data.chunks_exact(img.step as usize) {
        let row = &row[..row_bytes];
        match enc {
            Encoding::Rgb8 => out.extend_from_slice(row),
            Encoding::Bgr8 => row
                .chunks_exact(3)
                .for_each(|p| out.extend([p[2], p[1], p[0]])),
            Encoding::Rgba8 => row
                .chunks_exact(4)
                .for_each(|p| out.extend([p[0], p[1], p[2]])),
            Encoding::Bgra8 => row
                .chunks_exact(4)
                .for_each(|p| out.extend([p[2], p[1], p[0]])),
            Encoding::Mono8 => row.iter().for_each(|&v| out.extend([v, v, v])),
            Encoding::Mono16 => row.chunks_exact(2).for_each(|p| out.extend([p[hi]; 3])),
            Encoding::Rgb16 => row
                .chunks_exact(6)
                .for_each(|p| out.extend([p[hi], p[2 + hi], p[4 + hi]])),
            Encoding::Bgr16 => row
                .chunks_exact(6)
                .for_each(|p| out.extend([p[4 + hi], p[2 + hi], p[hi]])),
        }
    }
    RgbImage::new(w as usize, h as usize, out)
}

/// `decode` for an image whose payload the caller owns: tight RGB8 rows (what our sim and most
/// drivers send) become the RGB image as they are, without a copy of the frame (720 kB at
/// 600x400, and a fresh buffer to fault in); anything else is converted as `decode` does.
/// The header is `ImageView`'s, without the data it would borrow.
pub fn decode_owned(
    width: u32,
    height: u32,
    encoding: &str,
    is_bigendian: bool,
    step: u32,
    data: Vec<u8>,
) -> Result<RgbImage, ImageError> {
    let view = ImageView {
        width,
        height,
        encoding,
        is_bigendian,
        step,
        data: &data,
    };
    let (enc, row_bytes) = check(&view)?;
    if enc == Encoding::Rgb8 && step as usize == row_bytes {
        return Ok(RgbImage::new(width as usize, height as usize, data));
    }
    Ok(convert(&view, enc, row_bytes))
}

/// The encoding and row length of a header that agrees with its payload.
fn check(img: &ImageView<'_>) -> Result<(Encoding, usize), ImageError> {
    let enc = Encoding::parse(img.encoding)?;
    let (w, h) = (img.width, img.height);
    if w == 0 || h == 0 {
        return Err(ImageError::ZeroSize {
            width: w,
            height: h,
        });
    }
    if w > MAX_SIDE || h > MAX_SIDE {
        return Err(ImageError::TooLarge {
            width: w,
            height: h,
        });
    }
    let bpp = enc.bytes_per_pixel();
    let row_bytes = w as usize * bpp;
    if (img.step as usize) < row_bytes {
        return Err(ImageError::StepTooSmall {
            step: img.step,
            width: w,
            bpp,
        });
    }
    let expected = img.step as usize * h as usize;
    if img.data.len() != expected || expected > MAX_BYTES {
        return Err(ImageError::DataLength {
            actual: img.data.len(),
            expected,
            step: img.step,
            height: h,
        });
    }
    Ok((enc, row_bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view<'a>(enc: &'a str, w: u32, h: u32, step: u32, data: &'a [u8]) -> ImageView<'a> {
        ImageView {
            width: w,
            height: h,
            encoding: enc,
            is_bigendian: false,
            step,
            data,
        }
    }

    #[test]
    fn owned_tight_rgb8_is_taken_as_it_is_and_everything_else_converted() {
        let data = vec![255, 0, 0, 10, 10, 10];
        let ptr = data.as_ptr();
        let rgb = decode_owned(2, 1, "rgb8", false, 6, data).unwrap();
        assert_eq!(rgb.data, [255, 0, 0, 10, 10, 10]);
        assert_eq!(rgb.data.as_ptr(), ptr, "no copy");
        let padded = decode_owned(2, 1, "rgb8", false, 7, vec![255, 0, 0, 10, 10, 10, 99]);
        assert_eq!(padded.unwrap().data, [255, 0, 0, 10, 10, 10]);
        let bgr = decode_owned(2, 1, "bgr8", false, 6, vec![0, 0, 255, 10, 10, 10]);
        assert_eq!(bgr.unwrap().data, [255, 0, 0, 10, 10, 10]);
        assert!(matches!(
            decode_owned(2, 1, "rgb8", false, 6, vec![0; 5]),
            Err(ImageError::DataLength { .. })
        ));
    }

    /// One 2x1 image (red, then a grey of 10) written in each encoding, with one padding byte
    /// at the end of each row.
    #[test]
    fn every_encoding_decodes_to_the_same_rgb() {
        let want = vec![255, 0, 0, 10, 10, 10];
        let cases: Vec<(&str, Vec<u8>)> = vec![
            ("rgb8", vec![255, 0, 0, 10, 10, 10, 99]),
            ("bgr8", vec![0, 0, 255, 10, 10, 10, 99]),
            ("rgba8", vec![255, 0, 0, 7, 10, 10, 10, 7, 99]),
            ("bgra8", vec![0, 0, 255, 7, 10, 10, 10, 7, 99]),
            ("rgb16", vec![0, 255, 0, 0, 0, 0, 0, 10, 0, 10, 0, 10, 99]),
            ("bgr16", vec![0, 0, 0, 0, 0, 255, 0, 10, 0, 10, 0, 10, 99]),
        ];
        for (enc, data) in cases {
            let step = data.len() as u32;
            let got =
                decode(&view(enc, 2, 1, step, &data)).unwrap_or_else(|e| panic!("{enc}: {e}"));
            assert_eq!(got.data, want, "{enc}");
        }
        let mono = decode(&view("mono8", 2, 1, 2, &[255, 10])).unwrap();
        assert_eq!(mono.data, vec![255, 255, 255, 10, 10, 10]);
        let mut be = view("mono16", 1, 1, 2, &[200, 1]);
        be.is_bigendian = true;
        assert_eq!(decode(&be).unwrap().data, vec![200; 3]);
        let le = view("mono16", 1, 1, 2, &[1, 200]);
        assert_eq!(decode(&le).unwrap().data, vec![200; 3]);
    }

    #[test]
    fn bad_headers_are_named() {
        let d = [0u8; 12];
        assert!(
            matches!(decode(&view("yuv422", 2, 2, 6, &d)), Err(ImageError::UnsupportedEncoding(e)) if e == "yuv422")
        );
        assert!(matches!(
            decode(&view("rgb8", 0, 2, 6, &d)),
            Err(ImageError::ZeroSize { .. })
        ));
        assert!(matches!(
            decode(&view("rgb8", 100_000, 100_000, 300_000, &d)),
            Err(ImageError::TooLarge { .. })
        ));
        assert!(matches!(
            decode(&view("rgb8", 2, 2, 5, &d)),
            Err(ImageError::StepTooSmall { .. })
        ));
        assert!(matches!(
            decode(&view("rgb8", 2, 2, 6, &d[..11])),
            Err(ImageError::DataLength {
                actual: 11,
                expected: 12,
                ..
            })
        ));
        assert!(matches!(
            decode(&view("rgb8", 2, 2, 6, &[0u8; 13])),
            Err(ImageError::DataLength { .. })
        ));
        let msg = decode(&view("yuv422", 2, 2, 6, &d))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("yuv422") && msg.contains("rgb8"), "{msg}");
    }

    #[test]
    fn crop_parses() {
        assert_eq!(
            "1,2,30,40".parse::<Crop>().unwrap(),
            Crop {
                x: 1,
                y: 2,
                width: 30,
                height: 40
            }
        );
        assert!("1,2,0,40".parse::<Crop>().is_err());
        assert!("1,2,3".parse::<Crop>().is_err());
    }
}
