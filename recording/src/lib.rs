//! Recorded laser scans: the file formats of issue 14.
//!
//! * [`ros2`] — ROS 2 messages in CDR ([`cdr`]): `sensor_msgs/msg/LaserScan`,
//!   `nav_msgs/msg/OccupancyGrid` and the project's `deeptrack_msgs/msg/*`.
//! * [`mcap`] — writing and reading MCAP recordings of them.
//! * [`rosbag1`] — reading `sensor_msgs/LaserScan` from ROS 1 `.bag` files.
//! * [`carmen`] — reading CARMEN logs (`FLASER`, `RLASER`, `ROBOTLASER1`).
//! * [`open`] — any of them, detected by content, as one stream of
//!   [`RecordedScan`]s that each keep their own geometry; [`topics`] lists
//!   what a file holds; [`decode::GridScans`] decodes them onto a grid.
//! * [`poses`] — a ROS recording's scanner poses from odometry or tf
//!   ([`open_with_poses`]; CARMEN lines carry their own), chosen by the
//!   flags of [`cli::PoseArgs`].
//!
//! Every reader streams the file in order, so a file cut short (a recorder
//! killed, a copy interrupted) yields what is complete and then says where
//! it stopped ([`ReadEnd::Truncated`]); damaged content is a one-line error
//! naming the file, the offset or message and what was expected.

pub mod carmen;
pub mod cdr;
pub mod cli;
pub mod decode;
pub mod mcap;
pub mod poses;
pub mod ros2;
pub mod rosbag1;
pub mod scan;

use std::fs::File;
use std::io::{self, Read};
use std::path::{Path, PathBuf};

use thiserror::Error;

pub use scan::{
    LaserScanError, Pose2, ReadEnd, RecordedScan, ScanGeometry, ToScanMsgError, TopicError,
    TopicInfo,
};

/// The recording formats [`open`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// MCAP with ROS 2 `sensor_msgs/msg/LaserScan` in CDR.
    Mcap,
    /// ROS 1 bag 2.0 with `sensor_msgs/LaserScan`.
    Rosbag1,
    /// CARMEN log, plain or gzip.
    Carmen,
}

impl Format {
    pub fn name(self) -> &'static str {
        match self {
            Format::Mcap => "MCAP",
            Format::Rosbag1 => "ROS 1 bag",
            Format::Carmen => "CARMEN log",
        }
    }
}

/// Why a recording cannot be opened or read.
#[derive(Debug, Error)]
pub enum RecordingError {
    /// The file cannot be opened or read.
    #[error("Unable to read the recording {path} since {source}")]
    Io { path: PathBuf, source: io::Error },
    /// The content is none of the known formats.
    #[error(
        "Unable to read {path} since it is no known recording format (expected MCAP, a ROS 1 bag 2.0 or a CARMEN log; it starts with {found:02x?})"
    )]
    UnknownFormat { path: PathBuf, found: Vec<u8> },
    #[error(transparent)]
    Mcap(#[from] mcap::ReadError),
    #[error(transparent)]
    Rosbag1(#[from] rosbag1::BagError),
    #[error(transparent)]
    Carmen(#[from] carmen::CarmenError),
    #[error(transparent)]
    Poses(#[from] poses::PoseError),
}

/// Detects the format of `path`: a `.mcap` or `.bag` extension names it
/// (so a damaged magic is reported against that format), otherwise the
/// first bytes do (MCAP magic `\x89MCAP0\r\n`, `#ROSBAG V2.0\n`, CARMEN
/// text, gzip-compressed or not).
pub fn detect(path: &Path) -> Result<Format, RecordingError> {
    let io_err = |source| RecordingError::Io {
        path: path.to_owned(),
        source,
    };
    match path.extension().and_then(|e| e.to_str()) {
        Some("mcap") => return Ok(Format::Mcap),
        Some("bag") => return Ok(Format::Rosbag1),
        _ => {}
    }
    let mut head = Vec::with_capacity(16);
    File::open(path)
        .map_err(io_err)?
        .take(16)
        .read_to_end(&mut head)
        .map_err(io_err)?;
    if head.starts_with(mcap::MAGIC) {
        return Ok(Format::Mcap);
    }
    if head.starts_with(b"#ROSBAG") {
        return Ok(Format::Rosbag1);
    }
    match carmen::head(path, 4096) {
        Ok(text) if carmen::looks_like_carmen(&text) => Ok(Format::Carmen),
        _ => Err(RecordingError::UnknownFormat {
            path: path.to_owned(),
            found: head,
        }),
    }
}

enum Inner {
    Mcap(mcap::McapScans),
    Rosbag1(rosbag1::BagScans),
    Carmen(carmen::CarmenScans),
}

/// The scans of one topic of a recording, whatever its format.
pub struct ScanReader {
    inner: Inner,
    /// Where each scan's pose comes from, when not from the scan itself.
    poses: Option<poses::PoseLookup>,
    /// Scans read so far that `poses` had no pose for.
    unposed: u64,
}

/// Opens a recording and chooses its scan topic: `topic`, or the file's
/// only one (several are an error naming them).
pub fn open(path: &Path, topic: Option<&str>) -> Result<ScanReader, RecordingError> {
    let inner = match detect(path)? {
        Format::Mcap => Inner::Mcap(mcap::McapScans::open(path, topic)?),
        Format::Rosbag1 => Inner::Rosbag1(rosbag1::BagScans::open(path, topic)?),
        Format::Carmen => Inner::Carmen(carmen::CarmenScans::open(path, topic)?),
    };
    Ok(ScanReader {
        inner,
        poses: None,
        unposed: 0,
    })
}

/// [`open`], each scan given its pose from `poses` (read from the file
/// first; [`poses::PoseLookup::pose_at`] its stamp) when one is named.
pub fn open_with_poses(
    path: &Path,
    topic: Option<&str>,
    poses: Option<&poses::PoseSource>,
) -> Result<ScanReader, RecordingError> {
    let lookup = poses
        .map(|source| poses::PoseLookup::read(path, source))
        .transpose()?;
    let mut reader = open(path, topic)?;
    reader.poses = lookup;
    Ok(reader)
}

/// Lists the topics of a recording and how its read ended.
pub fn topics(path: &Path) -> Result<(Format, Vec<TopicInfo>, ReadEnd), RecordingError> {
    let format = detect(path)?;
    let (topics, end) = match format {
        Format::Mcap => mcap::topics(path)?,
        Format::Rosbag1 => rosbag1::topics(path)?,
        Format::Carmen => carmen::topics(path)?,
    };
    Ok((format, topics, end))
}

impl ScanReader {
    pub fn format(&self) -> Format {
        match self.inner {
            Inner::Mcap(_) => Format::Mcap,
            Inner::Rosbag1(_) => Format::Rosbag1,
            Inner::Carmen(_) => Format::Carmen,
        }
    }

    /// The topic being read.
    pub fn topic(&self) -> &str {
        match &self.inner {
            Inner::Mcap(r) => r.topic(),
            Inner::Rosbag1(r) => r.topic(),
            Inner::Carmen(r) => r.topic(),
        }
    }

    /// How many scans read so far the pose source had no pose for (outside
    /// its time span or in an outage: [`poses`]); 0 without a source.
    pub fn unposed(&self) -> u64 {
        self.unposed
    }

    /// How the read ended, once the iterator has returned `None` without
    /// an error: [`ReadEnd::Truncated`] is worth telling the user.
    pub fn end(&self) -> Option<ReadEnd> {
        match &self.inner {
            Inner::Mcap(r) => r.end(),
            Inner::Rosbag1(r) => r.end(),
            Inner::Carmen(r) => r.end(),
        }
    }
}

impl Iterator for ScanReader {
    type Item = Result<RecordedScan, RecordingError>;

    /// The next scan; after an error, `None`.
    fn next(&mut self) -> Option<Self::Item> {
        let next = match &mut self.inner {
            Inner::Mcap(r) => r.next().map(|s| s.map_err(Into::into)),
            Inner::Rosbag1(r) => r.next().map(|s| s.map_err(Into::into)),
            Inner::Carmen(r) => r.next().map(|s| s.map(|c| c.scan).map_err(Into::into)),
        };
        match (next, &self.poses) {
            (Some(Ok(mut scan)), Some(lookup)) => {
                scan.pose = lookup.pose_at(scan.stamp_ns);
                self.unposed += u64::from(scan.pose.is_none());
                Some(Ok(scan))
            }
            (next, _) => next,
        }
    }
}
