//! Recorded laser scans: the file formats of issue 14.
//!
//! * [`ros2`] — ROS 2 messages in CDR (`sensor_msgs/msg/LaserScan`,
//!   `nav_msgs/msg/OccupancyGrid`, the project's `deeptrack_msgs/msg/*`).
//! * [`mcap`] — writing and reading MCAP recordings of them.
//! * [`rosbag1`] — reading `sensor_msgs/LaserScan` from ROS 1 `.bag` files.
//! * [`carmen`] — reading CARMEN logs (`FLASER`, `RLASER`, `ROBOTLASER1`).
//! * [`open`] — any of them by content, as one stream of [`RecordedScan`]s.

pub mod cdr;
pub mod mcap;
pub mod ros2;
pub mod scan;

pub use scan::{Pose2, RecordedScan, ScanGeometry, ToScanMsgError};
