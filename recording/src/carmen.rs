//! CARMEN logs: the laser lines `FLASER`, `RLASER` and `ROBOTLASER1`, from
//! plain text or gzip (`.gz`, detected by its magic bytes).
//!
//! A log is text, one message per line, fields separated by spaces; `#`
//! lines are comments and other messages (`PARAM`, `ODOM`, `SYNC`, ...)
//! are skipped. The laser lines:
//!
//! ```text
//! FLASER n r1 .. rn  x y theta  odom_x odom_y odom_theta  timestamp host logger_timestamp
//! RLASER (the same)
//! ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode
//!             n r1 .. rn  m e1 .. em  laser_x laser_y laser_theta  robot_x robot_y robot_theta
//!             tv rv forward_safety side_safety turn_axis  timestamp host logger_timestamp
//! ```
//!
//! `x y theta` (`laser_*` in `ROBOTLASER1`) is the laser's pose in the
//! log's world frame and becomes [`RecordedScan::pose`]; the odometry
//! (`odom_*`, `robot_*`) is kept beside it in [`CarmenScan::odometry`], for
//! ego-motion. `timestamp` (seconds, read exactly to the nanosecond) is the
//! scan's stamp.
//!
//! # Geometry
//!
//! `ROBOTLASER1` states it. `FLASER`/`RLASER` do not; they take CARMEN's
//! own guess from the beam count (its `carmen_laser_guess_angle_increment`):
//! 180 or 181 beams at 1°, 360 or 361 at 0.5°, 400 or 401 at 0.25°, any
//! other count spread evenly over 180° (`π / (n − 1)`). Beam 0 points at
//! −90° for `FLASER` (a front laser sweeping right to left) and at +90°
//! for `RLASER` (a rear laser: the same sweep rotated by π).
//! The maximum range is the log's `PARAM robot_front_laser_max` /
//! `robot_rear_laser_max` when it precedes the line, else 81.9 m (a SICK
//! LMS's overflow value).
//!
//! # REP 117
//!
//! CARMEN has no special values: a reading at or beyond the maximum range
//! is the device's "no return" and becomes `+inf`; a reading of 0 or below
//! is invalid and becomes NaN. `range_min` is 0.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use flate2::read::MultiGzDecoder;
use thiserror::Error;

pub use crate::scan::ReadEnd;
use crate::scan::{Pose2, RecordedScan, ScanGeometry, TopicError, TopicInfo, choose_scan_topic};

/// The laser messages this reader reads.
pub const LASER_MESSAGES: [&str; 3] = ["FLASER", "RLASER", "ROBOTLASER1"];

/// The maximum range of `FLASER`/`RLASER` when the log sets none, metres.
pub const DEFAULT_MAX_RANGE: f32 = 81.9;

/// The two bytes a gzip stream starts with.
const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];

/// Why a CARMEN log cannot be read.
#[derive(Debug, Error)]
pub enum CarmenError {
    /// The file cannot be opened or read (a damaged gzip stream included).
    #[error("Unable to read the CARMEN log {path} since {source}")]
    Io { path: PathBuf, source: io::Error },
    /// A laser line is malformed: a field that is not a number, a beam
    /// count that does not match the values on the line.
    #[error("Unable to read line {line} of {path} ({message}) since {problem}")]
    Line {
        path: PathBuf,
        line: u64,
        message: String,
        problem: String,
    },
    /// No scan message could be chosen.
    #[error(transparent)]
    Topic(Box<TopicError>),
}

/// One laser line: the scan and the odometry recorded with it.
#[derive(Debug, Clone, PartialEq)]
pub struct CarmenScan {
    /// The scan, its `frame_id` the message name and its pose the laser's.
    pub scan: RecordedScan,
    /// The robot's odometry pose (`odom_*` of `FLASER`/`RLASER`, `robot_*`
    /// of `ROBOTLASER1`).
    pub odometry: Pose2,
}

/// Parses a decimal `seconds[.fraction]` timestamp exactly to nanoseconds.
fn parse_stamp(text: &str) -> Option<u64> {
    let (sec, frac) = text.split_once('.').unwrap_or((text, ""));
    if sec.is_empty() || !sec.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    if !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let mut nanos: u64 = 0;
    for i in 0..9 {
        let digit = frac.as_bytes().get(i).map_or(0, |b| (b - b'0') as u64);
        nanos = nanos * 10 + digit;
    }
    sec.parse::<u64>()
        .ok()?
        .checked_mul(1_000_000_000)?
        .checked_add(nanos)
}

/// CARMEN's guess of the increment between `n` beams (module docs).
fn guess_increment(n: usize) -> f32 {
    use std::f64::consts::PI;
    match n {
        180 | 181 => (PI / 180.0) as f32,
        360 | 361 => (PI / 360.0) as f32,
        400 | 401 => (PI / 720.0) as f32,
        n => (PI / (n.max(2) - 1) as f64) as f32,
    }
}

/// The fields of one line after its message name.
struct Fields<'a> {
    tokens: Vec<&'a str>,
    next: usize,
}

impl<'a> Fields<'a> {
    fn take(&mut self, what: &str) -> Result<&'a str, String> {
        let t = self
            .tokens
            .get(self.next)
            .ok_or_else(|| format!("it ends before its {what} (field {})", self.next + 1))?;
        self.next += 1;
        Ok(t)
    }

    fn f64(&mut self, what: &str) -> Result<f64, String> {
        let t = self.take(what)?;
        t.parse()
            .map_err(|_| format!("its {what} (field {}) is `{t}`, not a number", self.next))
    }

    fn f32(&mut self, what: &str) -> Result<f32, String> {
        Ok(self.f64(what)? as f32)
    }

    fn count(&mut self, what: &str) -> Result<usize, String> {
        let t = self.take(what)?;
        let n: usize = t
            .parse()
            .map_err(|_| format!("its {what} (field {}) is `{t}`, not a count", self.next))?;
        // A count beyond the fields left cannot be right (and must not
        // size an allocation).
        let left = self.tokens.len() - self.next;
        if n > left {
            return Err(format!(
                "it declares {n} {what} but only {left} fields follow (beam count mismatch)"
            ));
        }
        Ok(n)
    }

    /// Checks that exactly `n` fields are left, given what they are.
    fn expect_left(&self, n: usize, what: &str) -> Result<(), String> {
        let left = self.tokens.len() - self.next;
        if left != n {
            return Err(format!(
                "{left} fields follow its {what} where {n} are due (beam count mismatch)"
            ));
        }
        Ok(())
    }

    fn pose(&mut self, what: &str) -> Result<Pose2, String> {
        Ok(Pose2 {
            x: self.f64(what)?,
            y: self.f64(what)?,
            yaw: self.f64(what)?,
        })
    }

    fn stamp(&mut self) -> Result<u64, String> {
        let t = self.take("timestamp")?;
        parse_stamp(t).ok_or_else(|| format!("its timestamp `{t}` is not seconds since the epoch"))
    }

    /// `timestamp host logger_timestamp`, the end of every line.
    fn trailer(&mut self) -> Result<u64, String> {
        let stamp = self.stamp()?;
        self.take("host")?;
        self.f64("logger timestamp")?;
        if self.next != self.tokens.len() {
            return Err(format!(
                "it has {} fields where its beam count implies {} (beam count mismatch)",
                self.tokens.len(),
                self.next
            ));
        }
        Ok(stamp)
    }
}

/// REP 117 values of a CARMEN reading (module docs).
fn rep117(r: f32, max_range: f32) -> f32 {
    if r >= max_range {
        f32::INFINITY
    } else if r > 0.0 {
        r
    } else {
        f32::NAN
    }
}

/// Parses one laser line (`name` its message) given the maximum range of
/// `FLASER`/`RLASER`.
fn parse_laser(name: &str, rest: &str, old_max: f32) -> Result<CarmenScan, String> {
    let mut f = Fields {
        tokens: rest.split_ascii_whitespace().collect(),
        next: 0,
    };
    let robot = name == "ROBOTLASER1";
    let (angle_min, angle_increment, max_range) = if robot {
        f.take("laser type")?;
        let start = f.f32("start angle")?;
        f.f32("field of view")?;
        let res = f.f32("angular resolution")?;
        let max = f.f32("maximum range")?;
        f.take("accuracy")?;
        f.take("remission mode")?;
        (start, res, max)
    } else {
        let start = if name == "FLASER" {
            -std::f32::consts::FRAC_PI_2
        } else {
            std::f32::consts::FRAC_PI_2
        };
        (start, f32::NAN, old_max)
    };
    let n = f.count("readings")?;
    if !robot {
        // n readings, laser pose, odometry, timestamp host logger_timestamp.
        f.expect_left(n + 9, &format!("{n} readings count"))?;
    }
    let ranges = (0..n)
        .map(|_| f.f32("reading").map(|r| rep117(r, max_range)))
        .collect::<Result<Vec<f32>, String>>()?;
    let angle_increment = if robot {
        angle_increment
    } else {
        guess_increment(n)
    };
    let (pose, odometry) = if robot {
        let m = f.count("remissions")?;
        // m remissions, two poses, five velocities and safeties, the trailer.
        f.expect_left(m + 14, &format!("{m} remissions count"))?;
        for _ in 0..m {
            f.f64("remission")?;
        }
        let laser = f.pose("laser pose")?;
        let robot = f.pose("robot pose")?;
        for what in ["tv", "rv", "forward safety", "side safety", "turn axis"] {
            f.f64(what)?;
        }
        (laser, robot)
    } else {
        (f.pose("laser pose")?, f.pose("odometry")?)
    };
    let stamp_ns = f.trailer()?;
    Ok(CarmenScan {
        scan: RecordedScan {
            stamp_ns,
            frame_id: name.to_owned(),
            geometry: ScanGeometry {
                beam_count: n,
                angle_min,
                angle_increment,
                range_min: 0.0,
                range_max: max_range,
                scan_time: 0.0,
                time_increment: 0.0,
            },
            ranges,
            pose: Some(pose),
        },
        odometry,
    })
}

/// Opens a log, decompressing it if it is gzip.
fn open_text(path: &Path) -> Result<Box<dyn BufRead>, CarmenError> {
    let io_err = |source| CarmenError::Io {
        path: path.to_owned(),
        source,
    };
    let mut file = BufReader::with_capacity(1 << 16, File::open(path).map_err(io_err)?);
    let gzip = file.fill_buf().map_err(io_err)?.starts_with(&GZIP_MAGIC);
    Ok(if gzip {
        Box::new(BufReader::with_capacity(1 << 16, MultiGzDecoder::new(file)))
    } else {
        Box::new(file)
    })
}

/// Reads a log's lines, tracking line numbers and offsets (in the
/// decompressed text).
struct LineReader {
    path: PathBuf,
    text: Box<dyn BufRead>,
    line: String,
    line_no: u64,
    offset: u64,
    front_max: f32,
    rear_max: f32,
    end: Option<ReadEnd>,
}

impl LineReader {
    fn open(path: &Path) -> Result<Self, CarmenError> {
        Ok(Self {
            path: path.to_owned(),
            text: open_text(path)?,
            line: String::new(),
            line_no: 0,
            offset: 0,
            front_max: DEFAULT_MAX_RANGE,
            rear_max: DEFAULT_MAX_RANGE,
            end: None,
        })
    }

    /// The next laser line (skipping others), or `None` at the end.
    fn next_laser(&mut self) -> Result<Option<CarmenScan>, CarmenError> {
        while self.end.is_none() {
            self.line.clear();
            let start = self.offset;
            let read = match self.text.read_line(&mut self.line) {
                Ok(n) => n,
                // A gzip stream cut short: what came before it stands.
                Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => {
                    self.end = Some(ReadEnd::Truncated {
                        offset: start,
                        file_len: self.offset,
                    });
                    return Ok(None);
                }
                Err(e) if e.kind() == io::ErrorKind::InvalidData => {
                    return Err(CarmenError::Line {
                        path: self.path.clone(),
                        line: self.line_no + 1,
                        message: "?".into(),
                        problem: format!("it is not text ({e})"),
                    });
                }
                Err(source) => {
                    return Err(CarmenError::Io {
                        path: self.path.clone(),
                        source,
                    });
                }
            };
            if read == 0 {
                self.end = Some(ReadEnd::Complete);
                return Ok(None);
            }
            self.offset += read as u64;
            self.line_no += 1;
            let complete = self.line.ends_with('\n');
            let text = self.line.trim();
            let (name, rest) = text.split_once(' ').unwrap_or((text, ""));
            if name == "PARAM" {
                let mut it = rest.split_ascii_whitespace();
                let (key, value) = (it.next(), it.next().and_then(|v| v.parse::<f32>().ok()));
                match (key, value) {
                    (Some("robot_front_laser_max"), Some(v)) if v > 0.0 => self.front_max = v,
                    (Some("robot_rear_laser_max"), Some(v)) if v > 0.0 => self.rear_max = v,
                    _ => {}
                }
                continue;
            }
            if !LASER_MESSAGES.contains(&name) {
                continue;
            }
            let max = if name == "RLASER" {
                self.rear_max
            } else {
                self.front_max
            };
            match parse_laser(name, rest, max) {
                Ok(scan) => return Ok(Some(scan)),
                // A last line cut off mid-write is where the log stops.
                Err(_) if !complete => {
                    self.end = Some(ReadEnd::Truncated {
                        offset: start,
                        file_len: self.offset,
                    });
                    return Ok(None);
                }
                Err(problem) => {
                    return Err(CarmenError::Line {
                        path: self.path.clone(),
                        line: self.line_no,
                        message: name.to_owned(),
                        problem,
                    });
                }
            }
        }
        Ok(None)
    }
}

/// Lists the laser messages of a log with their counts (reading it
/// through), and how it ended.
pub fn topics(path: &Path) -> Result<(Vec<TopicInfo>, ReadEnd), CarmenError> {
    let mut lines = LineReader::open(path)?;
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    while let Some(scan) = lines.next_laser()? {
        *counts.entry(scan.scan.frame_id).or_insert(0) += 1;
    }
    let topics = counts
        .into_iter()
        .map(|(name, message_count)| TopicInfo {
            topic: name.clone(),
            type_name: name,
            message_encoding: "carmen".to_owned(),
            message_count,
        })
        .collect();
    Ok((topics, lines.end.unwrap_or(ReadEnd::Complete)))
}

/// The scans of one laser message (`FLASER`, `RLASER` or `ROBOTLASER1`)
/// of a CARMEN log, in file order.
pub struct CarmenScans {
    lines: LineReader,
    topic: String,
    failed: bool,
}

impl CarmenScans {
    /// Opens `path` and chooses the laser message `topic`, or its only one.
    pub fn open(path: &Path, topic: Option<&str>) -> Result<Self, CarmenError> {
        let (mut all, end) = topics(path)?;
        // A chosen message the log lacks, or one that is no laser, is named as such.
        if let Some(t) = topic.filter(|t| !all.iter().any(|i| i.topic == *t))
            && !LASER_MESSAGES.contains(&t)
            && has_message(path, t)?
        {
            all.push(TopicInfo {
                topic: t.to_owned(),
                type_name: t.to_owned(),
                message_encoding: "carmen".to_owned(),
                message_count: 0,
            });
        }
        let topic = choose_scan_topic(
            path,
            topic,
            (&all, end),
            |t| LASER_MESSAGES.contains(&t.type_name.as_str()),
            "FLASER, RLASER or ROBOTLASER1",
        )
        .map_err(|e| CarmenError::Topic(Box::new(e)))?;
        Ok(Self {
            lines: LineReader::open(path)?,
            topic,
            failed: false,
        })
    }

    /// The message being read.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// How the read ended, once the iterator has returned `None` (not after an error).
    pub fn end(&self) -> Option<ReadEnd> {
        self.lines.end
    }
}

/// Whether any line of the log is the message `name`.
fn has_message(path: &Path, name: &str) -> Result<bool, CarmenError> {
    let mut text = open_text(path)?;
    let mut line = String::new();
    loop {
        line.clear();
        match text.read_line(&mut line) {
            Ok(0) => return Ok(false),
            Ok(_) if line.split_ascii_whitespace().next() == Some(name) => return Ok(true),
            Ok(_) => {}
            Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(false),
            Err(source) => {
                return Err(CarmenError::Io {
                    path: path.to_owned(),
                    source,
                });
            }
        }
    }
}

impl Iterator for CarmenScans {
    type Item = Result<CarmenScan, CarmenError>;

    /// The next scan; after an error, `None`.
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            match self.lines.next_laser() {
                Ok(Some(scan)) if scan.scan.frame_id != self.topic => continue,
                Ok(scan) => return scan.map(Ok),
                Err(e) => {
                    self.failed = true;
                    return Some(Err(e));
                }
            }
        }
    }
}

/// Whether `head` (a file's first bytes, decompressed) looks like a CARMEN
/// log: its first non-empty line is a comment or starts with an
/// upper-case message name.
pub fn looks_like_carmen(head: &[u8]) -> bool {
    let text = String::from_utf8_lossy(head);
    text.lines()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .is_some_and(|l| {
            l.starts_with('#')
                || l.split(' ').next().is_some_and(|w| {
                    w.len() >= 3
                        && w.bytes()
                            .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit())
                })
        })
}

/// The first bytes of a log, decompressed if it is gzip (for format detection).
pub fn head(path: &Path, n: usize) -> Result<Vec<u8>, CarmenError> {
    let mut buf = Vec::with_capacity(n);
    open_text(path)?
        .take(n as u64)
        .read_to_end(&mut buf)
        .map_err(|source| CarmenError::Io {
            path: path.to_owned(),
            source,
        })?;
    Ok(buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_are_exact_to_the_nanosecond() {
        assert_eq!(
            parse_stamp("1071078718.462310"),
            Some(1_071_078_718_462_310_000)
        );
        assert_eq!(parse_stamp("5"), Some(5_000_000_000));
        assert_eq!(parse_stamp("1.0000000019"), Some(1_000_000_001));
        assert_eq!(parse_stamp("-1.5"), None);
        assert_eq!(parse_stamp("1e9"), None);
    }

    #[test]
    fn carmen_increments_follow_its_guess() {
        assert_eq!(guess_increment(181), (std::f64::consts::PI / 180.0) as f32);
        assert_eq!(guess_increment(360), (std::f64::consts::PI / 360.0) as f32);
        assert_eq!(guess_increment(91), (std::f64::consts::PI / 90.0) as f32);
    }
}
