//! The messages a recording gives a moving scanner's pose in:
//! `nav_msgs/msg/Odometry` (what a robot base publishes on `/odom`) and
//! `tf2_msgs/msg/TFMessage` (`/tf`, `/tf_static`). Each reads and writes
//! both ROS 2 CDR and — through a ROS 1 [`CdrReader`]/[`CdrWriter`] — ROS 1
//! serialization, whose layout differs only in the header (`seq`, unsigned
//! seconds) and in having no alignment; ROS 1's `nav_msgs/Odometry` and
//! `tf2_msgs/TFMessage` (or the older `tf/tfMessage`) have the same fields.

use super::{CdrMessage, HEADER, Header, POINT, POSE, Pose, QUATERNION, TIME};
use crate::cdr::{CdrError, CdrReader, CdrWriter};

const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
const POSE_WITH_COVARIANCE: (&str, &str) = (
    "geometry_msgs/PoseWithCovariance",
    "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
);
const TWIST_WITH_COVARIANCE: (&str, &str) = (
    "geometry_msgs/TwistWithCovariance",
    "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
);
const TWIST: (&str, &str) = (
    "geometry_msgs/Twist",
    "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
);
const TRANSFORM_STAMPED: (&str, &str) = (
    "geometry_msgs/TransformStamped",
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
);
const TRANSFORM: (&str, &str) = (
    "geometry_msgs/Transform",
    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
);

fn write_f64s(w: &mut CdrWriter, values: &[f64]) {
    for v in values {
        w.f64(*v);
    }
}

fn read_f64s<const N: usize>(
    r: &mut CdrReader<'_>,
    field: &'static str,
) -> Result<[f64; N], CdrError> {
    let mut out = [0.0; N];
    for v in &mut out {
        *v = r.f64(field)?;
    }
    Ok(out)
}

fn write_pose(w: &mut CdrWriter, p: &Pose) {
    write_f64s(w, &p.position);
    write_f64s(w, &p.orientation);
}

fn read_pose(
    r: &mut CdrReader<'_>,
    position: &'static str,
    orientation: &'static str,
) -> Result<Pose, CdrError> {
    Ok(Pose {
        position: read_f64s(r, position)?,
        orientation: read_f64s(r, orientation)?,
    })
}

/// `nav_msgs/msg/Odometry`: the pose of `child_frame_id` (the robot's base)
/// in `header.frame_id` (the odometry frame) at `header.stamp`, with its
/// twist. Covariances travel unchanged.
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: Pose,
    pub pose_covariance: [f64; 36],
    /// Linear then angular velocity, in `child_frame_id`.
    pub twist: [f64; 6],
    pub twist_covariance: [f64; 36],
}

impl Odometry {
    /// An odometry message with only the pose set (zero twist and covariances).
    pub fn planar(header: Header, child_frame_id: &str, x: f64, y: f64, yaw: f64) -> Self {
        Self {
            header,
            child_frame_id: child_frame_id.to_owned(),
            pose: Pose::planar(x, y, yaw),
            pose_covariance: [0.0; 36],
            twist: [0.0; 6],
            twist_covariance: [0.0; 36],
        }
    }
}

impl CdrMessage for Odometry {
    const TYPE_NAME: &'static str = "nav_msgs/msg/Odometry";
    const DEFINITION: &'static str = "# This represents an estimate of a position and velocity in free space.\n\
std_msgs/Header header\n\
string child_frame_id\n\
geometry_msgs/PoseWithCovariance pose\n\
geometry_msgs/TwistWithCovariance twist\n";
    const DEPENDENCIES: &'static [(&'static str, &'static str)] = &[
        HEADER,
        TIME,
        POSE_WITH_COVARIANCE,
        POSE,
        POINT,
        QUATERNION,
        TWIST_WITH_COVARIANCE,
        TWIST,
        VECTOR3,
    ];

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.child_frame_id);
        write_pose(w, &self.pose);
        write_f64s(w, &self.pose_covariance);
        write_f64s(w, &self.twist);
        write_f64s(w, &self.twist_covariance);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            child_frame_id: r.string("child_frame_id")?,
            pose: read_pose(r, "pose.pose.position", "pose.pose.orientation")?,
            pose_covariance: read_f64s(r, "pose.covariance")?,
            twist: read_f64s(r, "twist.twist")?,
            twist_covariance: read_f64s(r, "twist.covariance")?,
        })
    }
}

/// `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in
/// `header.frame_id` (`parent_from_child`) at `header.stamp`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    /// Translation and rotation, in the layout of a pose.
    pub transform: Pose,
}

/// `tf2_msgs/msg/TFMessage`: a batch of transforms.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// The least bytes one `TransformStamped` takes (ROS 1: header 16 with an
/// empty frame id, child 4, transform 56), to bound a sequence's count.
const MIN_TRANSFORM_BYTES: usize = 76;

impl CdrMessage for TfMessage {
    const TYPE_NAME: &'static str = "tf2_msgs/msg/TFMessage";
    const DEFINITION: &'static str = "geometry_msgs/TransformStamped[] transforms\n";
    const DEPENDENCIES: &'static [(&'static str, &'static str)] = &[
        TRANSFORM_STAMPED,
        HEADER,
        TIME,
        TRANSFORM,
        VECTOR3,
        QUATERNION,
    ];

    fn write(&self, w: &mut CdrWriter) {
        w.count(self.transforms.len());
        for t in &self.transforms {
            t.header.write(w);
            w.string(&t.child_frame_id);
            write_pose(w, &t.transform);
        }
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let n = r.count("transforms", MIN_TRANSFORM_BYTES, 4)?;
        let mut transforms = Vec::with_capacity(n);
        for _ in 0..n {
            transforms.push(TransformStamped {
                header: Header::read(r)?,
                child_frame_id: r.string("transforms.child_frame_id")?,
                transform: read_pose(
                    r,
                    "transforms.transform.translation",
                    "transforms.transform.rotation",
                )?,
            });
        }
        Ok(Self { transforms })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::Time;

    fn header(ns: u64, frame: &str) -> Header {
        Header {
            stamp: Time::from_ns(ns),
            frame_id: frame.to_owned(),
        }
    }

    #[test]
    fn odometry_and_tf_round_trip_in_cdr_and_ros1() {
        let mut odom = Odometry::planar(header(5_000_000_123, "odom"), "base_link", 1.5, -2.0, 0.7);
        odom.twist = [0.5, 0.0, 0.0, 0.0, 0.0, 0.1];
        odom.pose_covariance[0] = 0.01;
        let tf = TfMessage {
            transforms: vec![
                TransformStamped {
                    header: header(7, "odom"),
                    child_frame_id: "base_link".into(),
                    transform: Pose::planar(3.0, 4.0, -1.0),
                },
                TransformStamped {
                    header: header(8, "base_link"),
                    child_frame_id: "laser".into(),
                    transform: Pose::planar(0.2, 0.0, 0.0),
                },
            ],
        };
        assert_eq!(Odometry::decode(&odom.encode()).unwrap(), odom);
        assert_eq!(TfMessage::decode(&tf.encode()).unwrap(), tf);
        for (bytes, which) in [
            (
                {
                    let mut w = CdrWriter::ros1();
                    odom.write(&mut w);
                    w.into_bytes()
                },
                "odom",
            ),
            (
                {
                    let mut w = CdrWriter::ros1();
                    tf.write(&mut w);
                    w.into_bytes()
                },
                "tf",
            ),
        ] {
            let mut r = CdrReader::ros1("ros1", &bytes);
            if which == "odom" {
                // 4 seq + 8 stamp + 8 "odom" + 13 "base_link" + 7·8 + 78·8.
                assert_eq!(bytes.len(), 4 + 8 + 8 + 13 + 56 + 78 * 8);
                assert_eq!(Odometry::read(&mut r).unwrap(), odom);
            } else {
                assert_eq!(TfMessage::read(&mut r).unwrap(), tf);
            }
            r.finish().unwrap();
        }
    }

    #[test]
    fn a_transform_count_past_the_message_is_refused() {
        let mut w = CdrWriter::new();
        w.count(1_000_000);
        let err = TfMessage::decode(&w.into_bytes()).unwrap_err();
        assert!(
            matches!(
                err,
                CdrError::BadCount {
                    field: "transforms",
                    ..
                }
            ),
            "{err}"
        );
    }
}
