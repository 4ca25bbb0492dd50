//! The scanner's pose at each scan of a ROS recording, from odometry or tf.
//!
//! CARMEN logs carry a pose on every laser line; ROS recordings keep it
//! beside the scans: a `nav_msgs/Odometry` topic (the pose of the robot's
//! base in its odometry frame) or the transform tree of `/tf` and
//! `/tf_static`. [`PoseSource`] names which, [`PoseLookup::read`] reads it
//! from the file (a first pass: poses are small, a few megabytes per hour),
//! and [`crate::open_with_poses`] gives every scan the pose at its stamp.
//!
//! # At a scan's stamp
//! Odometry and scans are sampled at different times, so each pose is
//! interpolated between the two samples around the scan's stamp (position
//! linearly, yaw along the shorter arc). A stamp up to [`HOLD_NS`] before the
//! first or after the last sample takes that sample; further out, or between
//! two samples more than [`MAX_GAP_NS`] apart (an odometry outage), the scan
//! has no pose — the filter then treats it as not moving, which is the safe
//! reading of "unknown".
//!
//! # Frames
//! Poses are planar: `(x, y)` in metres and the rotation about `z` of the
//! quaternion, in the fixed frame (`odom`). `--odom-topic` gives the pose of
//! the odometry's child frame (the base), `--tf-frames odom:laser` that of
//! the named frame — the scanner's own when the tree links it (a static
//! `base_link → laser` is composed in), which is what the filter's warp
//! wants: a scanner mounted ahead of the base's centre moves sideways when
//! the base turns on the spot.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use common::geometry::wrap_angle;
use thiserror::Error;

use crate::mcap;
use crate::ros2::{CdrMessage, Odometry, TfMessage, TransformStamped};
use crate::rosbag1::{self, BagError};
use crate::scan::{Pose2, TopicInfo};
use crate::{Format, RecordingError, detect};

/// A scan this close to the first or last pose sample (nanoseconds) takes
/// that sample: a tenth of a second, a few odometry periods.
pub const HOLD_NS: u64 = 100_000_000;
/// Two pose samples further apart than this (nanoseconds) give no pose
/// between them: one second is ten missed messages of the slowest odometry.
pub const MAX_GAP_NS: u64 = 1_000_000_000;

/// Where a recording keeps the scanner's pose.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PoseSource {
    /// A `nav_msgs/Odometry` topic: the pose of its child frame.
    Odometry { topic: String },
    /// The `/tf` and `/tf_static` tree: the pose of `child` in `parent`.
    Tf { parent: String, child: String },
}

/// The ROS 1 type names of the pose messages (ROS 2's are the
/// [`CdrMessage::TYPE_NAME`]s).
const ROS1_ODOMETRY: &str = "nav_msgs/Odometry";
const ROS1_TF: [&str; 2] = ["tf2_msgs/TFMessage", "tf/tfMessage"];
const TF_TOPICS: [&str; 2] = ["/tf", "/tf_static"];

/// Why the poses of a recording cannot be read.
#[derive(Debug, Error)]
pub enum PoseError {
    /// A CARMEN log was given a pose source.
    #[error(
        "Unable to take poses from {path} since it is a CARMEN log, which carries its own pose on every laser line (--odom-topic and --tf-frames are for ROS bags and MCAP)"
    )]
    Carmen { path: PathBuf },
    /// The odometry topic is not in the file.
    #[error(
        "Unable to read odometry from topic `{topic}` of {path} since the file has no such topic (its odometry topics: {available})"
    )]
    NoSuchTopic {
        path: PathBuf,
        topic: String,
        available: String,
    },
    /// The odometry topic carries another type.
    #[error(
        "Unable to read odometry from topic `{topic}` of {path} since it carries `{found}` (expected {expected})"
    )]
    WrongType {
        path: PathBuf,
        topic: String,
        found: String,
        expected: &'static str,
    },
    /// The topic or tree holds no pose at all.
    #[error("Unable to read poses from {path} since {what} holds none")]
    Empty { path: PathBuf, what: String },
    /// The tree never links the two frames.
    #[error(
        "Unable to find the pose of frame `{child}` in `{parent}` in {path} since its transforms never link them (frames seen: {frames})"
    )]
    Unlinked {
        path: PathBuf,
        parent: String,
        child: String,
        frames: String,
    },
    #[error(transparent)]
    Mcap(#[from] mcap::ReadError),
    #[error(transparent)]
    Rosbag1(#[from] BagError),
}

/// Pose samples of one frame in another, sorted by stamp.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseTrack {
    stamps: Vec<u64>,
    poses: Vec<Pose2>,
}

impl PoseTrack {
    /// A track of `(stamp_ns, pose)` samples in any order; of two samples
    /// with one stamp the later in `samples` wins.
    pub fn new(mut samples: Vec<(u64, Pose2)>) -> Self {
        samples.sort_by_key(|(t, _)| *t);
        let mut track = Self::default();
        for (t, p) in samples {
            if track.stamps.last() == Some(&t) {
                *track.poses.last_mut().expect("a pose per stamp") = p;
            } else {
                track.stamps.push(t);
                track.poses.push(p);
            }
        }
        track
    }

    pub fn len(&self) -> usize {
        self.stamps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.stamps.is_empty()
    }

    /// The pose at `stamp_ns` (module docs: interpolated, held near the
    /// ends, none across an outage or outside).
    pub fn pose_at(&self, stamp_ns: u64) -> Option<Pose2> {
        let (first, last) = (*self.stamps.first()?, *self.stamps.last()?);
        if stamp_ns <= first {
            return (first - stamp_ns <= HOLD_NS).then_some(self.poses[0]);
        }
        if stamp_ns >= last {
            return (stamp_ns - last <= HOLD_NS).then(|| self.poses[self.len() - 1]);
        }
        let i = self.stamps.partition_point(|t| *t <= stamp_ns);
        let (t0, t1) = (self.stamps[i - 1], self.stamps[i]);
        if t0 == stamp_ns {
            return Some(self.poses[i - 1]);
        }
        if t1 - t0 > MAX_GAP_NS {
            return None;
        }
        let u = (stamp_ns - t0) as f64 / (t1 - t0) as f64;
        let (a, b) = (self.poses[i - 1], self.poses[i]);
        let turn = wrap_angle(b.yaw - a.yaw);
        Some(Pose2 {
            x: a.x + u * (b.x - a.x),
            y: a.y + u * (b.y - a.y),
            yaw: wrap_angle(a.yaw + u * turn),
        })
    }
}

/// `parent_from_mid · mid_from_child`.
fn compose(parent_from_mid: Pose2, mid_from_child: Pose2) -> Pose2 {
    let (s, c) = parent_from_mid.yaw.sin_cos();
    Pose2 {
        x: parent_from_mid.x + c * mid_from_child.x - s * mid_from_child.y,
        y: parent_from_mid.y + s * mid_from_child.x + c * mid_from_child.y,
        yaw: wrap_angle(parent_from_mid.yaw + mid_from_child.yaw),
    }
}

fn planar(p: &crate::ros2::Pose) -> Pose2 {
    Pose2 {
        x: p.position[0],
        y: p.position[1],
        yaw: p.yaw(),
    }
}

/// The poses of one frame as a recording gives them.
#[derive(Debug, Clone, PartialEq)]
pub enum PoseLookup {
    /// Odometry samples.
    Track(PoseTrack),
    /// A chain of transforms `parent_from_f1, f1_from_f2, …, fn_from_child`;
    /// a static link (from `/tf_static`) holds at every stamp.
    Chain(Vec<(PoseTrack, bool)>),
}

impl PoseLookup {
    /// Reads `source` from the recording at `path`.
    pub fn read(path: &Path, source: &PoseSource) -> Result<Self, PoseError> {
        let format = detect(path).map_err(|e| match e {
            RecordingError::Mcap(e) => PoseError::Mcap(e),
            RecordingError::Rosbag1(e) => PoseError::Rosbag1(e),
            // `detect` only reads the file's first bytes.
            other => PoseError::Empty {
                path: path.to_owned(),
                what: other.to_string(),
            },
        })?;
        if format == Format::Carmen {
            return Err(PoseError::Carmen {
                path: path.to_owned(),
            });
        }
        match source {
            PoseSource::Odometry { topic } => {
                odometry_track(path, format, topic).map(PoseLookup::Track)
            }
            PoseSource::Tf { parent, child } => tf_chain(path, format, parent, child),
        }
    }

    /// The pose at `stamp_ns`, if every link has one.
    pub fn pose_at(&self, stamp_ns: u64) -> Option<Pose2> {
        match self {
            PoseLookup::Track(t) => t.pose_at(stamp_ns),
            PoseLookup::Chain(links) => {
                let mut out = Pose2 {
                    x: 0.0,
                    y: 0.0,
                    yaw: 0.0,
                };
                for (track, is_static) in links {
                    let link = match is_static {
                        true => *track.poses.last()?,
                        false => track.pose_at(stamp_ns)?,
                    };
                    out = compose(out, link);
                }
                Some(out)
            }
        }
    }
}

/// Every message of `M` on `topics` (ROS 2 type in MCAP, `ros1_types` in a
/// bag), with its topic.
fn read_messages<M: CdrMessage>(
    path: &Path,
    format: Format,
    topics: &[&str],
    ros1_types: &[&str],
) -> Result<Vec<(String, M)>, PoseError> {
    Ok(match format {
        Format::Mcap => mcap::topic_messages::<M>(path, topics)?.0,
        _ => rosbag1::topic_messages::<M>(path, topics, ros1_types)?.0,
    })
}

fn list_topics(path: &Path, format: Format) -> Result<Vec<TopicInfo>, PoseError> {
    Ok(match format {
        Format::Mcap => mcap::topics(path)?.0,
        _ => rosbag1::topics(path)?.0,
    })
}

fn odometry_track(path: &Path, format: Format, topic: &str) -> Result<PoseTrack, PoseError> {
    let (ros2_type, ros1_types): (&str, &[&str]) = (Odometry::TYPE_NAME, &[ROS1_ODOMETRY]);
    let is_odometry =
        |t: &TopicInfo| t.type_name == ros2_type || ros1_types.contains(&&*t.type_name);
    let all = list_topics(path, format)?;
    match all.iter().find(|t| t.topic == topic) {
        None => {
            let odometry: Vec<&str> = all
                .iter()
                .filter(|t| is_odometry(t))
                .map(|t| t.topic.as_str())
                .collect();
            return Err(PoseError::NoSuchTopic {
                path: path.to_owned(),
                topic: topic.to_owned(),
                available: match odometry.is_empty() {
                    true => "none".to_owned(),
                    false => odometry.join(", "),
                },
            });
        }
        Some(t) if !is_odometry(t) => {
            return Err(PoseError::WrongType {
                path: path.to_owned(),
                topic: topic.to_owned(),
                found: t.type_name.clone(),
                expected: match format {
                    Format::Mcap => "nav_msgs/msg/Odometry in cdr",
                    _ => ROS1_ODOMETRY,
                },
            });
        }
        Some(_) => {}
    }
    let messages = read_messages::<Odometry>(path, format, &[topic], ros1_types)?;
    let track = PoseTrack::new(
        messages
            .iter()
            .filter_map(|(_, m)| Some((m.header.stamp.to_ns()?, planar(&m.pose))))
            .collect(),
    );
    if track.is_empty() {
        return Err(PoseError::Empty {
            path: path.to_owned(),
            what: format!("topic `{topic}`"),
        });
    }
    Ok(track)
}

/// One frame's link to its parent.
struct Link {
    parent: String,
    samples: Vec<(u64, Pose2)>,
    is_static: bool,
}

fn tf_chain(
    path: &Path,
    format: Format,
    parent: &str,
    child: &str,
) -> Result<PoseLookup, PoseError> {
    let messages = read_messages::<TfMessage>(path, format, &TF_TOPICS, &ROS1_TF)?;
    if messages.is_empty() {
        return Err(PoseError::Empty {
            path: path.to_owned(),
            what: "/tf and /tf_static".to_owned(),
        });
    }
    // Frame ids are compared without a leading '/' (ROS 1's tf prefixed them).
    let name = |s: &str| s.trim_start_matches('/').to_owned();
    let mut links: HashMap<String, Link> = HashMap::new();
    for (topic, m) in &messages {
        let is_static = topic == "/tf_static";
        for TransformStamped {
            header,
            child_frame_id,
            transform,
        } in &m.transforms
        {
            let link = links.entry(name(child_frame_id)).or_insert_with(|| Link {
                parent: name(&header.frame_id),
                samples: Vec::new(),
                is_static,
            });
            // A frame has one parent in a tf tree; a second is ignored.
            if link.parent != name(&header.frame_id) {
                continue;
            }
            if let Some(t) = header.stamp.to_ns() {
                link.samples.push((t, planar(transform)));
            }
        }
    }
    let (parent, child) = (name(parent), name(child));
    let mut chain = Vec::new();
    let mut frame = child.clone();
    while frame != parent {
        let Some(link) = links.remove(&frame) else {
            let mut frames: BTreeSet<String> = messages
                .iter()
                .flat_map(|(_, m)| &m.transforms)
                .flat_map(|t| [name(&t.header.frame_id), name(&t.child_frame_id)])
                .collect();
            frames.remove("");
            return Err(PoseError::Unlinked {
                path: path.to_owned(),
                parent,
                child,
                frames: frames.into_iter().collect::<Vec<_>>().join(", "),
            });
        };
        frame = link.parent;
        chain.push((PoseTrack::new(link.samples), link.is_static));
    }
    chain.reverse();
    Ok(PoseLookup::Chain(chain))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64, yaw: f64) -> Pose2 {
        Pose2 { x, y, yaw }
    }

    #[test]
    fn poses_interpolate_hold_near_the_ends_and_stop_at_outages() {
        let track = PoseTrack::new(vec![
            (2_000_000_000, p(2.0, 0.0, 3.0)),
            (1_000_000_000, p(0.0, 2.0, -3.0)),
            (4_000_000_000, p(0.0, 0.0, 0.0)),
        ]);
        assert_eq!(track.len(), 3);
        let mid = track.pose_at(1_500_000_000).unwrap();
        assert!((mid.x - 1.0).abs() < 1e-12 && (mid.y - 1.0).abs() < 1e-12);
        // −3 → 3 turns 0.28 rad clockwise through ±π, not 6 rad around.
        assert!(
            (mid.yaw.abs() - (std::f64::consts::PI)).abs() < 0.15,
            "{}",
            mid.yaw
        );
        assert_eq!(track.pose_at(950_000_000), Some(p(0.0, 2.0, -3.0)));
        assert_eq!(track.pose_at(850_000_000), None);
        assert_eq!(track.pose_at(2_000_000_000), Some(p(2.0, 0.0, 3.0)));
        assert_eq!(track.pose_at(3_000_000_000), None, "2 s apart is an outage");
        assert_eq!(track.pose_at(4_100_000_000), Some(p(0.0, 0.0, 0.0)));
        assert_eq!(track.pose_at(4_100_000_001), None);
        assert_eq!(PoseTrack::default().pose_at(0), None);
    }

    #[test]
    fn a_chain_composes_parent_to_child() {
        let odom_from_base = PoseTrack::new(vec![(0, p(1.0, 0.0, std::f64::consts::FRAC_PI_2))]);
        let base_from_laser = PoseTrack::new(vec![(0, p(0.5, 0.0, 0.0))]);
        let chain = PoseLookup::Chain(vec![(odom_from_base, false), (base_from_laser, true)]);
        let laser = chain.pose_at(50_000_000).unwrap();
        assert!((laser.x - 1.0).abs() < 1e-12 && (laser.y - 0.5).abs() < 1e-12);
        assert!((laser.yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(chain.pose_at(500_000_000), None, "the dynamic link ends");
    }
}
