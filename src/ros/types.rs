//! The message types the recorder, replay, bag reader and Foxglove bridge know, with their full
//! `ros2msg` definitions (dependencies included, in rosbag2's layout) and the type each default
//! topic carries. ros2-client cannot subscribe to a topic of unknown type (it offers no raw
//! reader and no topic-type discovery), so the tools handle these types, all the pipeline uses.

use anyhow::{Result, anyhow};

/// One of the pipeline's message types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RosType {
    Image,
    CompressedImage,
    CameraInfo,
    CartPoleState,
    CartPoleAction,
}

const TIME: &str = "int32 sec\nuint32 nanosec\n";
const HEADER: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const IMAGE: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
                     uint8 is_bigendian\nuint32 step\nuint8[] data\n";
const COMPRESSED_IMAGE: &str = "std_msgs/Header header\nstring format\nuint8[] data\n";
const REGION_OF_INTEREST: &str =
    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n";
const CAMERA_INFO: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
                           string distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\n\
                           float64[12] p\nuint32 binning_x\nuint32 binning_y\n\
                           RegionOfInterest roi\n";
const CARTPOLE_STATE: &str = include_str!("../../msgs/msg/CartPoleState.msg");
const CARTPOLE_ACTION: &str = include_str!("../../msgs/msg/CartPoleAction.msg");

impl RosType {
    pub const ALL: [RosType; 5] = [
        RosType::Image,
        RosType::CompressedImage,
        RosType::CameraInfo,
        RosType::CartPoleState,
        RosType::CartPoleAction,
    ];

    /// Package and type, as ros2-client's `MessageTypeName` wants them.
    pub fn type_name(self) -> (&'static str, &'static str) {
        use super::msgs::type_names as t;
        match self {
            RosType::Image => t::IMAGE,
            RosType::CompressedImage => t::COMPRESSED_IMAGE,
            RosType::CameraInfo => t::CAMERA_INFO,
            RosType::CartPoleState => t::STATE,
            RosType::CartPoleAction => t::ACTION,
        }
    }

    /// `sensor_msgs/msg/Image`: the name bags and Foxglove give the type.
    pub fn schema_name(self) -> String {
        let (pkg, ty) = self.type_name();
        format!("{pkg}/msg/{ty}")
    }

    /// `pkg/msg/Type` or `pkg/Type`.
    pub fn parse(name: &str) -> Option<Self> {
        let short = name.replacen("/msg/", "/", 1);
        Self::ALL.into_iter().find(|t| {
            let (pkg, ty) = t.type_name();
            short == format!("{pkg}/{ty}")
        })
    }

    /// The full definition in rosbag2's layout: the type's own text, then each dependency under
    /// a line of 80 `=` and `MSG: pkg/Type`.
    pub fn definition(self) -> String {
        let (own, deps): (&str, &[(&str, &str)]) = match self {
            RosType::Image => (IMAGE, &[]),
            RosType::CompressedImage => (COMPRESSED_IMAGE, &[]),
            RosType::CameraInfo => (
                CAMERA_INFO,
                &[("sensor_msgs/RegionOfInterest", REGION_OF_INTEREST)],
            ),
            RosType::CartPoleState => (CARTPOLE_STATE, &[]),
            RosType::CartPoleAction => (CARTPOLE_ACTION, &[]),
        };
        let mut out = own.trim_end().to_string() + "\n";
        let header_deps = [
            ("std_msgs/Header", HEADER),
            ("builtin_interfaces/Time", TIME),
        ];
        for (name, text) in header_deps.iter().chain(deps) {
            out += &"=".repeat(80);
            out += &format!("\nMSG: {name}\n{}\n", text.trim_end());
        }
        out
    }

    /// Images (raw or compressed): what a camera publishes.
    pub fn is_image(self) -> bool {
        matches!(self, RosType::Image | RosType::CompressedImage)
    }

    /// The type a topic carries, by the naming the pipeline (and image_transport) uses.
    pub fn for_topic(topic: &str) -> Option<Self> {
        let last = topic.rsplit('/').next().unwrap_or(topic);
        Some(match last {
            "compressed" => RosType::CompressedImage,
            "camera_info" => RosType::CameraInfo,
            l if l.starts_with("image") => RosType::Image,
            l if l.ends_with("state") => RosType::CartPoleState,
            l if l.ends_with("action") => RosType::CartPoleAction,
            _ => return None,
        })
    }
}

/// A topic and the type it carries: `NAME` (the type from the name, as [`RosType::for_topic`]
/// reads it) or `NAME:pkg/msg/Type`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSpec {
    pub topic: String,
    pub ty: RosType,
}

impl std::str::FromStr for TopicSpec {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> Result<Self> {
        let known = || {
            RosType::ALL
                .iter()
                .map(|t| t.schema_name())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let (topic, ty) = match s.split_once(':') {
            Some((topic, ty)) => (
                topic,
                RosType::parse(ty)
                    .ok_or_else(|| anyhow!("unknown message type {ty:?} (known: {})", known()))?,
            ),
            None => (
                s,
                RosType::for_topic(s).ok_or_else(|| {
                    anyhow!("cannot tell the type of topic {s:?} from its name: write {s}:TYPE (known: {})", known())
                })?,
            ),
        };
        anyhow::ensure!(
            topic.starts_with('/'),
            "topic {topic:?} must be absolute (start with /)"
        );
        Ok(TopicSpec {
            topic: topic.to_string(),
            ty,
        })
    }
}

/// A comma-separated list of [`TopicSpec`]s.
pub fn parse_topic_list(s: &str) -> Result<Vec<TopicSpec>> {
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(str::parse)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_list_dependencies_as_rosbag2_does() {
        let d = RosType::CameraInfo.definition();
        assert!(d.starts_with("std_msgs/Header header\n"));
        for dep in [
            "MSG: std_msgs/Header\n",
            "MSG: builtin_interfaces/Time\n",
            "MSG: sensor_msgs/RegionOfInterest\n",
        ] {
            assert!(d.contains(dep), "{dep} missing in\n{d}");
        }
        assert!(d.contains(&format!("{}\nMSG: ", "=".repeat(80))));
        assert!(
            RosType::CartPoleState
                .definition()
                .contains("float64[16] covariance")
        );
    }

    #[test]
    fn topics_name_their_types() {
        let spec: TopicSpec = "/cartpole/image_raw/compressed".parse().unwrap();
        assert_eq!(spec.ty, RosType::CompressedImage);
        let spec: TopicSpec = "/rig/enc:cartpole_msgs/msg/CartPoleState".parse().unwrap();
        assert_eq!(spec.ty, RosType::CartPoleState);
        assert_eq!(
            RosType::for_topic("/cartpole/applied_action"),
            Some(RosType::CartPoleAction)
        );
        assert!("/rig/encoders".parse::<TopicSpec>().is_err());
        assert!("/x:std_msgs/msg/String".parse::<TopicSpec>().is_err());
        assert_eq!(RosType::parse("sensor_msgs/Image"), Some(RosType::Image));
    }
}
