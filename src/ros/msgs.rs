//! Rust mirrors of the messages on the wire: `std_msgs/Header`, `sensor_msgs/Image` and the
//! project's `cartpole_msgs` (see `msgs/msg/*.msg`). Fields are in `.msg` order, because plain
//! CDR is positional; `tests/msgs_drift.rs` parses the `.msg` files and fails when they differ.

use serde::{Deserialize, Serialize};

use crate::sim::State;

/// `builtin_interfaces/Time`.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Wall-clock time now (ROS time without a simulated clock).
    pub fn now() -> Self {
        let d = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        Self {
            sec: d.as_secs() as i32,
            nanosec: d.subsec_nanos(),
        }
    }

    /// Nanoseconds since the epoch to a stamp (whole seconds down, nanoseconds up).
    pub fn from_nanos(ns: i64) -> Self {
        Self {
            sec: ns.div_euclid(1_000_000_000) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }

    pub fn as_nanos(self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    /// Seconds from `self` to `later` (negative when `later` is earlier).
    pub fn seconds_until(self, later: Time) -> f64 {
        (later.as_nanos() - self.as_nanos()) as f64 * 1e-9
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// The `frame_id` of everything the pipeline publishes.
pub const FRAME_ID: &str = "cartpole";

impl Header {
    pub fn new(stamp: Time) -> Self {
        Self {
            stamp,
            frame_id: FRAME_ID.to_string(),
        }
    }
}

/// `sensor_msgs/Image`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    /// Row length in bytes.
    pub step: u32,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

impl Image {
    /// The view the decoder takes.
    /// The frame as RGB8, taking the payload (no copy when it already is tight RGB8).
    pub fn into_rgb(self) -> Result<crate::vision::RgbImage, crate::vision::ImageError> {
        let Image {
            width,
            height,
            encoding,
            is_bigendian,
            step,
            data,
            ..
        } = self;
        crate::vision::decode_owned(width, height, &encoding, is_bigendian != 0, step, data)
    }

    pub fn view(&self) -> crate::vision::ImageView<'_> {
        crate::vision::ImageView {
            width: self.width,
            height: self.height,
            encoding: &self.encoding,
            is_bigendian: self.is_bigendian != 0,
            step: self.step,
            data: &self.data,
        }
    }
}

/// `sensor_msgs/CompressedImage`: what image_transport's `compressed` plugin publishes on
/// `<image_topic>/compressed`. `format` names the codec (`jpeg` or `png`, alone or in
/// image_transport's `rgb8; jpeg compressed bgr8` form).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// `sensor_msgs/CameraInfo`: the pinhole model of the camera beside each image.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    /// Intrinsics, 3x3 row-major.
    pub k: [f64; 9],
    /// Rectification rotation, 3x3 row-major.
    pub r: [f64; 9],
    /// Projection, 3x4 row-major.
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

/// `cartpole_msgs/CartPoleState`: an estimated or true state of step `step` of `episode`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CartPoleState {
    pub header: Header,
    pub step: u64,
    pub episode: u32,
    pub x: f64,
    pub x_dot: f64,
    pub theta: f64,
    pub theta_dot: f64,
    /// Row-major 4x4 over [x, x_dot, theta, theta_dot]; all zero where unknown.
    pub covariance: [f64; 16],
}

impl CartPoleState {
    pub fn new(header: Header, step: u64, episode: u32, s: [f64; 4]) -> Self {
        Self {
            header,
            step,
            episode,
            x: s[0],
            x_dot: s[1],
            theta: s[2],
            theta_dot: s[3],
            covariance: [0.0; 16],
        }
    }

    pub fn to_array(&self) -> [f64; 4] {
        [self.x, self.x_dot, self.theta, self.theta_dot]
    }

    pub fn to_state(&self) -> State {
        State::from_array(self.to_array())
    }
}

/// `cartpole_msgs/CartPoleAction`: a commanded or applied push.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CartPoleAction {
    pub header: Header,
    pub step: u64,
    pub episode: u32,
    pub action: u8,
}

impl CartPoleAction {
    pub const PUSH_LEFT: u8 = 0;
    pub const PUSH_RIGHT: u8 = 1;
}

/// ROS package and type name of each message, as `MessageTypeName` wants them.
pub mod type_names {
    pub const IMAGE: (&str, &str) = ("sensor_msgs", "Image");
    pub const COMPRESSED_IMAGE: (&str, &str) = ("sensor_msgs", "CompressedImage");
    pub const CAMERA_INFO: (&str, &str) = ("sensor_msgs", "CameraInfo");
    pub const STATE: (&str, &str) = ("cartpole_msgs", "CartPoleState");
    pub const ACTION: (&str, &str) = ("cartpole_msgs", "CartPoleAction");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_of_an_action_is_the_documented_layout() {
        // Plain CDR, little endian: Time (8), frame_id (4 + 9 incl. NUL), pad to 8, u64 step,
        // u32 episode, u8 action.
        let msg = CartPoleAction {
            header: Header::new(Time { sec: 1, nanosec: 2 }),
            step: 3,
            episode: 4,
            action: 1,
        };
        let bytes = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&msg).unwrap();
        let mut want = vec![1, 0, 0, 0, 2, 0, 0, 0, 9, 0, 0, 0];
        want.extend_from_slice(b"cartpole\0");
        want.extend_from_slice(&[0, 0, 0]); // align the u64 to 8
        want.extend_from_slice(&3u64.to_le_bytes());
        want.extend_from_slice(&4u32.to_le_bytes());
        want.push(1);
        assert_eq!(bytes, want);
        let back: CartPoleAction = cdr_encoding::from_bytes::<_, byteorder::LittleEndian>(&bytes)
            .unwrap()
            .0;
        assert_eq!(back, msg);
    }
}
