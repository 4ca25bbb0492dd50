//! `deeptrack-ros2`: the pipeline as a ROS 2 node, without a ROS 2
//! installation. It subscribes a `sensor_msgs/msg/LaserScan` topic and
//! publishes each scan on an instance's `scan` topic (optionally with the
//! pose of a `nav_msgs/msg/Odometry` topic), and publishes the filter's
//! answers as `nav_msgs/msg/OccupancyGrid` (and, optionally, the exact
//! probabilities as `std_msgs/msg/Float32MultiArray`), stamped and framed
//! as the scan they answer. docs/ROS2.md says how to use it with a robot.
//!
//! * [`dds`] — ROS 2's names, QoS and wire format over RustDDS
//! * [`bridge`] — the two directions, their counters and latencies
//! * [`probabilities`] — the full-precision grid's message
//!
//! Its own crate and binary rather than a `deeptrack` subcommand, so that
//! the launcher's default build does not compile a DDS stack.

pub mod bridge;
pub mod dds;
pub mod probabilities;
