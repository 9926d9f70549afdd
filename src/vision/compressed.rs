//! `sensor_msgs/CompressedImage` payloads (image_transport's `compressed` transport): JPEG and
//! PNG to RGB8 and back. The header is read before any pixel is allocated, so a forged size
//! is refused as cheaply as the raw decoder refuses it; corrupt or truncated data is an error,
//! never a panic.

use std::io::Cursor;

use image::{ExtendedColorType, ImageEncoder, ImageFormat, ImageReader, Limits};

use super::encoding::{ImageError, MAX_BYTES, MAX_SIDE};
use super::frame::RgbImage;

/// The codecs we decode.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Codec {
    Jpeg,
    Png,
}

impl Codec {
    /// From a `format` field: `jpeg`, `png`, or image_transport's `rgb8; jpeg compressed bgr8`.
    /// `compressedDepth` (a depth-image header before the PNG) is not a colour image.
    pub fn parse(format: &str) -> Result<Self, ImageError> {
        let lower = format.to_ascii_lowercase();
        let unsupported = || ImageError::UnsupportedFormat(format.to_string());
        if lower.contains("compresseddepth") {
            return Err(unsupported());
        }
        let mut codecs = lower
            .split(|c: char| c == ';' || c.is_whitespace())
            .filter_map(|t| match t {
                "jpeg" | "jpg" => Some(Codec::Jpeg),
                "png" => Some(Codec::Png),
                _ => None,
            });
        codecs.next().ok_or_else(unsupported)
    }

    fn image_format(self) -> ImageFormat {
        match self {
            Codec::Jpeg => ImageFormat::Jpeg,
            Codec::Png => ImageFormat::Png,
        }
    }

    /// The `format` string image_transport writes for an rgb8 image in this codec.
    pub fn format_string(self) -> &'static str {
        match self {
            Codec::Jpeg => "rgb8; jpeg compressed bgr8",
            Codec::Png => "rgb8; png compressed bgr8",
        }
    }
}

fn corrupt(codec: Codec, e: image::ImageError) -> ImageError {
    ImageError::CorruptCompressed {
        codec: format!("{codec:?}").to_lowercase(),
        message: e.to_string(),
    }
}

/// A compressed image's width and height, read from its header only (checked against the
/// per-side limit).
pub fn compressed_dimensions(format: &str, data: &[u8]) -> Result<(u32, u32), ImageError> {
    let codec = Codec::parse(format)?;
    let (width, height) = ImageReader::with_format(Cursor::new(data), codec.image_format())
        .into_dimensions()
        .map_err(|e| corrupt(codec, e))?;
    if width == 0 || height == 0 {
        return Err(ImageError::ZeroSize { width, height });
    }
    if width > MAX_SIDE || height > MAX_SIDE {
        return Err(ImageError::TooLarge { width, height });
    }
    Ok((width, height))
}

/// Decodes a compressed image to RGB8 (grey and alpha images are converted).
pub fn decode_compressed(format: &str, data: &[u8]) -> Result<RgbImage, ImageError> {
    let codec = Codec::parse(format)?;
    compressed_dimensions(format, data)?;
    let mut reader = ImageReader::with_format(Cursor::new(data), codec.image_format());
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_BYTES as u64);
    reader.limits(limits);
    let rgb = reader.decode().map_err(|e| corrupt(codec, e))?.into_rgb8();
    let (w, h) = rgb.dimensions();
    Ok(RgbImage::new(w as usize, h as usize, rgb.into_raw()))
}

/// Encodes RGB8 pixels; `quality` (1..=100) is JPEG's and ignored for PNG.
pub fn encode_compressed(
    codec: Codec,
    quality: u8,
    width: u32,
    height: u32,
    rgb: &[u8],
) -> Result<Vec<u8>, image::ImageError> {
    let mut out = Vec::new();
    match codec {
        Codec::Jpeg => {
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
                .write_image(rgb, width, height, ExtendedColorType::Rgb8)?
        }
        Codec::Png => image::codecs::png::PngEncoder::new(&mut out).write_image(
            rgb,
            width,
            height,
            ExtendedColorType::Rgb8,
        )?,
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn picture(w: usize, h: usize) -> Vec<u8> {
        (0..w * h * 3)
            .map(|i| ((i / 3) % w * 255 / w) as u8)
            .collect()
    }

    #[test]
    fn formats_follow_image_transport() {
        assert_eq!(Codec::parse("jpeg").unwrap(), Codec::Jpeg);
        assert_eq!(
            Codec::parse("rgb8; jpeg compressed bgr8").unwrap(),
            Codec::Jpeg
        );
        assert_eq!(
            Codec::parse("bgr8; png compressed bgr8").unwrap(),
            Codec::Png
        );
        assert!(matches!(
            Codec::parse("16UC1; compressedDepth png"),
            Err(ImageError::UnsupportedFormat(_))
        ));
        assert!(matches!(
            Codec::parse("theora"),
            Err(ImageError::UnsupportedFormat(_))
        ));
    }

    #[test]
    fn png_round_trips_exactly_and_jpeg_closely() {
        let (w, h) = (40, 30);
        let px = picture(w, h);
        let png = encode_compressed(Codec::Png, 0, w as u32, h as u32, &px).unwrap();
        let back = decode_compressed("png", &png).unwrap();
        assert_eq!((back.width, back.height), (w, h));
        assert_eq!(back.data, px);
        let jpg = encode_compressed(Codec::Jpeg, 90, w as u32, h as u32, &px).unwrap();
        let back = decode_compressed(Codec::Jpeg.format_string(), &jpg).unwrap();
        let worst = back
            .data
            .iter()
            .zip(&px)
            .map(|(a, b)| a.abs_diff(*b))
            .max()
            .unwrap();
        assert!(worst < 40, "JPEG q90 off by {worst}");
    }

    #[test]
    fn corrupt_truncated_and_forged_data_are_named_errors() {
        let px = picture(16, 16);
        let jpg = encode_compressed(Codec::Jpeg, 75, 16, 16, &px).unwrap();
        for data in [
            &jpg[..jpg.len() / 2],
            &jpg[..3],
            &[][..],
            b"not an image at all",
        ] {
            let err = decode_compressed("jpeg", data).unwrap_err();
            assert_eq!(err.reason(), "corrupt compressed image", "{err}");
        }
        let png = encode_compressed(Codec::Png, 0, 16, 16, &px).unwrap();
        assert!(decode_compressed("png", &png[..png.len() - 20]).is_err());
        // A PNG header that claims 100000 x 100000 pixels.
        let mut forged = png.clone();
        forged[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        forged[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        let err = decode_compressed("png", &forged).unwrap_err();
        assert!(
            matches!(
                err,
                ImageError::TooLarge { .. } | ImageError::CorruptCompressed { .. }
            ),
            "{err}"
        );
        // JPEG bytes under a PNG format string are corrupt PNG.
        assert!(decode_compressed("png", &jpg).is_err());
    }
}
