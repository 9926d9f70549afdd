//! The ROS 2 side: message structs mirroring `msgs/`, QoS per topic, the nodes (camera_sim,
//! estimator, controller, recorder, replay, Foxglove bridge) as thin adapters around the core,
//! MCAP bags in rosbag2's layout, and the all-in-one launcher. Everything speaks real DDS
//! through `ros2-client`.

pub mod bag;
pub mod bag_dataset;
pub mod bag_estimate;
pub mod camera_sim;
pub mod cdr;
pub mod clock;
pub mod context;
pub mod controller_node;
pub mod diagnostics;
pub mod estimate_stream;
pub mod estimator_node;
pub mod follow;
pub mod foxglove_bridge;
pub mod guard;
pub mod inbox;
pub mod keystore;
pub mod launch;
pub mod middleware;
pub mod monitor;
pub mod msgs;
pub mod names;
pub mod pairing;
pub mod params;
pub mod qos;
pub mod recorder;
pub mod replay;
pub mod ros_args;
pub mod rosout;
pub mod security;
pub mod stats;
pub mod tap;
pub mod timeline;
pub mod types;
#[cfg(feature = "zenoh")]
pub mod zenoh_router;
