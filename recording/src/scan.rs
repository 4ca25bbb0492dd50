//! The format-agnostic scan every reader yields, and its conversion into
//! the pipeline's [`ScanMsg`].

use std::path::{Path, PathBuf};

use common::msg::{MAX_BEAMS, ScanMsg, ScanPose};
use thiserror::Error;

use crate::ros2::{Header, LaserScan, Time};

/// How one scan's beams are laid out (the geometry fields of a ROS
/// `LaserScan`). Each recorded scan carries its own: a recording may
/// change scanner settings midway.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanGeometry {
    /// Number of beams, equal to the scan's `ranges.len()`.
    pub beam_count: usize,
    /// Bearing of beam 0, radians, counter-clockwise from the scanner's `+x`.
    pub angle_min: f32,
    /// Bearing step between beams, radians.
    pub angle_increment: f32,
    /// Shortest valid range, metres.
    pub range_min: f32,
    /// Longest valid range, metres.
    pub range_max: f32,
    /// Time between two scans, seconds (0 when unknown).
    pub scan_time: f32,
    /// Time between two beams, seconds (0 when unknown).
    pub time_increment: f32,
}

/// A planar pose: metres and radians, in whatever fixed frame the
/// recording gives (CARMEN's world frame, for example).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// One scan read from a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedScan {
    /// When the scan was taken, nanoseconds in the recording's clock
    /// (`header.stamp`, a CARMEN timestamp).
    pub stamp_ns: u64,
    /// The scanner's frame (`header.frame_id`; CARMEN: the message name).
    pub frame_id: String,
    pub geometry: ScanGeometry,
    /// Ranges, metres, REP 117 values as recorded (`+inf` no return,
    /// NaN invalid); `geometry.beam_count` of them.
    pub ranges: Vec<f32>,
    /// Where the scanner was, when the format records it (CARMEN).
    pub pose: Option<Pose2>,
}

/// Why a recorded scan cannot become a [`ScanMsg`].
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ToScanMsgError {
    /// More beams than a [`ScanMsg`] carries, or none.
    #[error(
        "Unable to convert scan {index} since it has {beams} beams (a scan message carries 1..={MAX_BEAMS})"
    )]
    BeamCount { index: u64, beams: usize },
}

/// Why a ROS `LaserScan` is not a usable scan (its readers name the file
/// and message around this).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LaserScanError {
    /// `intensities` is neither empty nor one per range.
    #[error("it has {ranges} ranges but {intensities} intensities (beam count mismatch)")]
    IntensityCount { ranges: usize, intensities: usize },
    /// `angle_min..angle_max` at `angle_increment` does not span the ranges.
    #[error(
        "it has {ranges} ranges but angle_min {angle_min} .. angle_max {angle_max} at increment {angle_increment} spans {spanned:.1} beams (beam count mismatch)"
    )]
    AngleSpan {
        ranges: usize,
        angle_min: f32,
        angle_max: f32,
        angle_increment: f32,
        spanned: f64,
    },
    /// The stamp is before the epoch or has `nanosec ≥ 10⁹`.
    #[error("its stamp {sec} s {nanosec} ns is not a time after the epoch")]
    Stamp { sec: i32, nanosec: u32 },
}

impl RecordedScan {
    /// The scan of a ROS `LaserScan`, or why its beam count and angles disagree.
    ///
    /// The beam count is `ranges.len()`; `intensities`, when present, must
    /// match it, and `angle_max` must lie within 1.5 increments of the last
    /// beam's bearing (drivers differ on whether `angle_max` is the last
    /// beam's bearing or one increment past it).
    pub fn from_laser_scan(scan: &LaserScan) -> Result<Self, LaserScanError> {
        let n = scan.ranges.len();
        if !scan.intensities.is_empty() && scan.intensities.len() != n {
            return Err(LaserScanError::IntensityCount {
                ranges: n,
                intensities: scan.intensities.len(),
            });
        }
        if n > 0 && scan.angle_increment != 0.0 {
            let spanned =
                (scan.angle_max as f64 - scan.angle_min as f64) / scan.angle_increment as f64 + 1.0;
            if !spanned.is_finite() || (spanned - n as f64).abs() > 1.5 {
                return Err(LaserScanError::AngleSpan {
                    ranges: n,
                    angle_min: scan.angle_min,
                    angle_max: scan.angle_max,
                    angle_increment: scan.angle_increment,
                    spanned,
                });
            }
        }
        let stamp = scan.header.stamp;
        let stamp_ns = stamp.to_ns().ok_or(LaserScanError::Stamp {
            sec: stamp.sec,
            nanosec: stamp.nanosec,
        })?;
        Ok(Self {
            stamp_ns,
            frame_id: scan.header.frame_id.clone(),
            geometry: ScanGeometry {
                beam_count: n,
                angle_min: scan.angle_min,
                angle_increment: scan.angle_increment,
                range_min: scan.range_min,
                range_max: scan.range_max,
                scan_time: scan.scan_time,
                time_increment: scan.time_increment,
            },
            ranges: scan.ranges.clone(),
            pose: None,
        })
    }

    /// The scan as a ROS `LaserScan` (no intensities; `angle_max` the last
    /// beam's bearing).
    pub fn to_laser_scan(&self) -> LaserScan {
        let g = &self.geometry;
        LaserScan {
            header: Header {
                stamp: Time::from_ns(self.stamp_ns),
                frame_id: self.frame_id.clone(),
            },
            angle_min: g.angle_min,
            angle_max: g.angle_min + g.angle_increment * (g.beam_count.max(1) - 1) as f32,
            angle_increment: g.angle_increment,
            time_increment: g.time_increment,
            scan_time: g.scan_time,
            range_min: g.range_min,
            range_max: g.range_max,
            ranges: self.ranges.clone(),
            intensities: Vec::new(),
        }
    }

    /// The recorded form of a pipeline scan (what `record` writes).
    pub fn from_scan_msg(msg: &ScanMsg, frame_id: &str) -> Self {
        let ranges = msg.ranges().to_vec();
        Self {
            stamp_ns: msg.stamp_ns,
            frame_id: frame_id.to_owned(),
            geometry: ScanGeometry {
                beam_count: ranges.len(),
                angle_min: msg.angle_min,
                angle_increment: msg.angle_increment,
                range_min: msg.range_min,
                range_max: msg.range_max,
                scan_time: msg.scan_time,
                time_increment: msg.time_increment,
            },
            ranges,
            pose: None,
        }
    }

    /// Fills `out` (a message loaned in shared memory, say) with this scan,
    /// the `index`-th of its recording, under sequence number `seq`.
    ///
    /// REP 117: a finite reading below `range_min` — a device's "0 = no
    /// return" included — is invalid (NaN), since it says nothing about
    /// where the beam ended; everything else is copied bit for bit.
    /// `episode` and `flags` are left for the caller.
    pub fn to_scan_msg(
        &self,
        index: u64,
        seq: u64,
        out: &mut ScanMsg,
    ) -> Result<(), ToScanMsgError> {
        let beams = self.ranges.len();
        if beams == 0 || beams > MAX_BEAMS {
            return Err(ToScanMsgError::BeamCount { index, beams });
        }
        let g = &self.geometry;
        out.seq = seq;
        out.stamp_ns = self.stamp_ns;
        out.beam_count = beams as u32;
        out.angle_min = g.angle_min;
        out.angle_increment = g.angle_increment;
        out.range_min = g.range_min;
        out.range_max = g.range_max;
        out.scan_time = g.scan_time;
        out.time_increment = g.time_increment;
        out.pose = self
            .pose
            .map_or(ScanPose::NONE, |p| ScanPose::new(p.x, p.y, p.yaw));
        for (slot, r) in out.ranges.iter_mut().zip(&self.ranges) {
            *slot = if r.is_finite() && *r < g.range_min {
                f32::NAN
            } else {
                *r
            };
        }
        Ok(())
    }
}

/// One topic of a recording (CARMEN: one message name).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    pub topic: String,
    /// The message type (`sensor_msgs/msg/LaserScan`, `sensor_msgs/LaserScan`,
    /// `FLASER`, ...), empty when the file names none.
    pub type_name: String,
    /// How its messages are serialized (`cdr`, `ros1`, `carmen`).
    pub message_encoding: String,
    /// Messages on it (up to the truncation point of a truncated file).
    pub message_count: u64,
}

/// Why no scan topic of a recording could be chosen.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TopicError {
    /// The chosen topic is not in the file.
    #[error(
        "Unable to read topic `{topic}` from {path} since the file has no such topic (its scan topics: {available}; file {end})"
    )]
    NoSuchTopic {
        path: PathBuf,
        topic: String,
        available: String,
        end: ReadEnd,
    },
    /// The chosen topic carries something other than scans.
    #[error(
        "Unable to read scans from topic `{topic}` of {path} since it carries `{found}` (expected {expected})"
    )]
    WrongType {
        path: PathBuf,
        topic: String,
        found: String,
        expected: &'static str,
    },
    /// No topic was chosen and the file has no scan topic.
    #[error(
        "Unable to read scans from {path} since it has no {expected} topic (its topics: {available}; file {end})"
    )]
    NoScanTopic {
        path: PathBuf,
        expected: &'static str,
        available: String,
        end: ReadEnd,
    },
    /// No topic was chosen and the file has several scan topics.
    #[error("Unable to choose a scan topic of {path} since it has several ({topics}): name one")]
    SeveralScanTopics { path: PathBuf, topics: String },
}

fn list<'a>(names: impl Iterator<Item = &'a TopicInfo>, with_type: bool) -> String {
    let names: Vec<String> = names
        .map(|t| match with_type {
            true => format!("{} ({})", t.topic, t.type_name),
            false => t.topic.clone(),
        })
        .collect();
    match names.is_empty() {
        true => "none".to_owned(),
        false => names.join(", "),
    }
}

/// The topic to read scans from: `topic` when given (it must be a scan
/// topic), else the file's only scan topic. `is_scan` tells scan topics,
/// `expected` names what they carry; `end` (how listing `topics` ended)
/// is quoted when none is found, since a file cut short may have lost it.
pub fn choose_scan_topic(
    path: &Path,
    topic: Option<&str>,
    (topics, end): (&[TopicInfo], ReadEnd),
    is_scan: impl Fn(&TopicInfo) -> bool,
    expected: &'static str,
) -> Result<String, TopicError> {
    let scans = || topics.iter().filter(|t| is_scan(t));
    match topic {
        Some(topic) => match topics.iter().find(|t| t.topic == topic) {
            None => Err(TopicError::NoSuchTopic {
                path: path.to_owned(),
                topic: topic.to_owned(),
                available: list(scans(), false),
                end,
            }),
            Some(t) if !is_scan(t) => Err(TopicError::WrongType {
                path: path.to_owned(),
                topic: topic.to_owned(),
                found: format!("{} in {}", t.type_name, t.message_encoding),
                expected,
            }),
            Some(t) => Ok(t.topic.clone()),
        },
        None => match scans().count() {
            0 => Err(TopicError::NoScanTopic {
                path: path.to_owned(),
                expected,
                available: list(topics.iter(), true),
                end,
            }),
            1 => Ok(scans().map(|t| t.topic.clone()).collect()),
            _ => Err(TopicError::SeveralScanTopics {
                path: path.to_owned(),
                topics: list(scans(), false),
            }),
        },
    }
}

/// How a read ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadEnd {
    /// The file is whole (it reached the data end or footer record).
    Complete,
    /// The file stops early (a recorder killed or a copy cut short):
    /// everything before byte `offset` of `file_len` was read, the record
    /// starting there is incomplete or missing. (A gzip CARMEN log counts
    /// both in decompressed text.)
    Truncated { offset: u64, file_len: u64 },
}

impl std::fmt::Display for ReadEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReadEnd::Complete => write!(f, "complete"),
            ReadEnd::Truncated { offset, file_len } => write!(
                f,
                "truncated at byte {offset} of {file_len}: every complete record before it was read"
            ),
        }
    }
}
