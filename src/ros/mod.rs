//! The ROS 2 side: message structs mirroring `msgs/`, QoS per topic, the three nodes
//! (camera_sim, estimator, controller) as thin adapters around the core, and the all-in-one
//! launcher. Everything speaks real DDS through `ros2-client`.

pub mod camera_sim;
pub mod context;
pub mod controller_node;
pub mod estimator_node;
pub mod launch;
pub mod monitor;
pub mod msgs;
pub mod pairing;
pub mod qos;
pub mod stats;
