//! Property-based fuzzing (proptest, in CI) of what a node takes from the wire: image decoding
//! plus preprocessing on arbitrary headers and payloads, compressed (JPEG, PNG) images mangled,
//! cut and mislabelled, and CDR deserialisation of every message type from arbitrary bytes. The property: never a panic; either a value or a typed error.
//! `PROPTEST_CASES` sets the runs per target (default below).

use byteorder::LittleEndian;
use cartpole::ros::msgs::{CameraInfo, CartPoleAction, CartPoleState, CompressedImage, Image};
use cartpole::vision::{
    Codec, Crop, ImageView, Preprocessor, decode, decode_compressed, encode_compressed,
};
use proptest::prelude::*;

const ENCODINGS: &[&str] = &[
    "rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16", "rgb16", "bgr16", "8UC3", "yuv422", "",
    "rgb8\0", "RGB8",
];

fn cases(default: u32) -> ProptestConfig {
    let n = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default);
    ProptestConfig {
        cases: n,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(cases(4000))]

    #[test]
    fn decoding_and_preprocessing_never_panic(
        width in prop_oneof![0u32..80, Just(u32::MAX), Just(100_000)],
        height in prop_oneof![0u32..80, Just(u32::MAX), Just(100_000)],
        enc in 0..ENCODINGS.len(),
        big_endian in any::<bool>(),
        step_delta in -8i64..16,
        len_delta in -16i64..16,
        fill in any::<u8>(),
        crop in proptest::option::of((0usize..90, 0usize..90, 1usize..90, 1usize..90)),
    ) {
        let bpp = [3u32, 3, 4, 4, 1, 2, 6, 6, 3, 2, 3, 3, 3][enc];
        let step = (width as i64 * bpp as i64 + step_delta).clamp(0, u32::MAX as i64) as u32;
        // The payload is what the header implies, give or take, but never huge.
        let len = (step as i64).saturating_mul(height as i64).saturating_add(len_delta).clamp(0, 1 << 20) as usize;
        let data = vec![fill; len];
        let view = ImageView { width, height, encoding: ENCODINGS[enc], is_bigendian: big_endian, step, data: &data };
        if let Ok(rgb) = decode(&view) {
            prop_assert_eq!(rgb.data.len(), rgb.width * rgb.height * 3);
            let crop = crop.map(|(x, y, w, h)| Crop { x, y, width: w, height: h });
            let mut pre = Preprocessor::new(crop);
            let _ = pre.to_frame64(&rgb);
        }
    }

    #[test]
    fn cdr_deserialisation_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let _ = cdr_encoding::from_bytes::<Image, LittleEndian>(&bytes);
        let _ = cdr_encoding::from_bytes::<CartPoleState, LittleEndian>(&bytes);
        let _ = cdr_encoding::from_bytes::<CartPoleAction, LittleEndian>(&bytes);
        let _ = cdr_encoding::from_bytes::<CompressedImage, LittleEndian>(&bytes);
        let _ = cdr_encoding::from_bytes::<CameraInfo, LittleEndian>(&bytes);
        let _ = cartpole::ros::cdr::decode::<Image>(&bytes);
    }

    /// A valid JPEG or PNG with bytes flipped, cut short, or under another format string: a
    /// value or a named error, never a panic; and a decoded image goes on through the resize.
    #[test]
    fn mangled_compressed_images_never_panic(
        png in any::<bool>(),
        w in 1u32..48,
        h in 1u32..48,
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..12),
        cut in any::<usize>(),
        format in prop_oneof![Just("jpeg"), Just("png"), Just("rgb8; jpeg compressed bgr8"), Just("theora"), Just("")],
    ) {
        let codec = if png { Codec::Png } else { Codec::Jpeg };
        let pixels: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
        let mut bytes = encode_compressed(codec, 75, w, h, &pixels).unwrap();
        for (at, v) in flips {
            let n = bytes.len();
            bytes[at % n] = v;
        }
        bytes.truncate(cut % (bytes.len() + 1));
        match decode_compressed(format, &bytes) {
            Ok(rgb) => {
                prop_assert_eq!(rgb.data.len(), rgb.width * rgb.height * 3);
                let _ = Preprocessor::new(None).to_frame64(&rgb);
            }
            Err(e) => prop_assert!(!e.reason().is_empty()),
        }
    }

    #[test]
    fn cdr_of_a_mangled_valid_image_never_panics(
        flips in proptest::collection::vec((0usize..200, any::<u8>()), 1..8),
        cut in 0usize..200,
    ) {
        let img = Image { height: 4, width: 4, encoding: "rgb8".into(), step: 12, data: vec![7; 48], ..Image::default() };
        let mut bytes = cdr_encoding::to_vec::<_, LittleEndian>(&img).unwrap();
        for (at, v) in flips {
            let n = bytes.len();
            bytes[at % n] = v;
        }
        bytes.truncate(cut.max(1));
        if let Ok((back, _)) = cdr_encoding::from_bytes::<Image, LittleEndian>(&bytes) {
            let _ = decode(&back.view());
        }
    }
}
