//! Camera frames in, estimator inputs out: decoding of `sensor_msgs/Image` encodings, crop,
//! area resize to 64x64 and normalisation.

pub mod compressed;
pub mod encoding;
pub mod frame;
pub mod preprocess;

pub use compressed::{Codec, compressed_dimensions, decode_compressed, encode_compressed};
pub use encoding::{Crop, Encoding, ImageError, ImageView, MAX_SIDE, decode, decode_owned};
pub use frame::{FRAME_BYTES, FRAME_SIDE, Frame64, RgbImage, to_chw_f32};
pub use preprocess::{FrameFront, Preprocessor, Window};
