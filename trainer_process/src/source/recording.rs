//! Training windows drawn from recorded real scans (`--source recording
//! FILE…`): MCAP, ROS 1 bags and CARMEN logs, through `recording::open`.
//!
//! Each recording is read once, every scan decoded onto the training grid by
//! the filter's rule (the input) and, when the loss's target is decoded apart
//! (`--target-occupied behind`), by the target rule
//! ([`TargetOccupied::decode`]), exactly as [`super::sim`] decodes the
//! simulated scans. A scan the decoder refuses becomes an all-unobserved
//! frame, as the filter would leave it, and is counted.
//!
//! **Split.** The last `validation_fraction` of each recording's frames is
//! held back as one whole time span (never interleaved frames, so nothing
//! the trainer learns from sits between two held-back frames); training
//! windows of `seq_len` consecutive frames are drawn uniformly from the rest
//! of every recording long enough to hold one. [`RecordingSource::held_back`]
//! gives the held-back windows for scoring a checkpoint.
//!
//! **Memory.** Decoded frames are kept as one byte per cell (bit 0 visible,
//! bit 1 occupied, bits 2–3 the same by the target rule) and expanded into
//! the batch's float grids on draw: the seven legtracker bags at 80×80 cells
//! are ≈ 16 MB, not 250 MB of floats.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, Occupancy, VISIBLE};
use network::loss::TargetOccupied;
use network::warp::OdometryPose;
use rand::Rng;
use recording::RecordingError;
use recording::decode::GridScans;
use recording::poses::PoseSource;
use recording::ros2::Truth;
use thiserror::Error;

use crate::gate::HeldBack;

const INPUT_VISIBLE: u8 = 1;
const INPUT_OCCUPIED: u8 = 2;
const TARGET_VISIBLE: u8 = 4;
const TARGET_OCCUPIED: u8 = 8;
const TRUTH_OCCUPIED: u8 = 16;

/// Why the recordings cannot be used for training.
#[derive(Debug, Error)]
pub enum RecordingSourceError {
    /// A recording cannot be opened or read.
    #[error(transparent)]
    Read(#[from] RecordingError),
    /// `--validation-fraction` outside `[0, 1)`.
    #[error("Unable to hold back a fraction {0} of each recording since it must be within [0, 1)")]
    Fraction(f64),
    /// `--mode supervised` on a recording without ground truth for every scan.
    #[error(
        "Unable to train --mode supervised on {path} since {why} (only a simulated run recorded by `deeptrack record` carries deeptrack_msgs/msg/Truth for every scan)"
    )]
    NoTruth { path: PathBuf, why: String },
    /// The recorded truth is on another grid than the training grid.
    #[error(
        "Unable to train --mode supervised on {path} since its truth is a {found} grid and the grid flags give {expected}"
    )]
    TruthGrid {
        path: PathBuf,
        found: String,
        expected: String,
    },
    /// No recording has a training span of `seq_len` frames.
    #[error(
        "Unable to draw {seq_len}-step training windows since no recording has that many frames before its held-back span (longest: {longest} frames)"
    )]
    TooShort { seq_len: usize, longest: usize },
}

/// One recording, decoded.
#[derive(Debug)]
struct Decoded {
    path: PathBuf,
    /// `grid.cells()` bytes per frame, frames in recorded order.
    frames: Vec<u8>,
    /// The scanner's pose of every frame, as recorded (CARMEN logs carry
    /// one on every laser line); `None` where the recording has none or
    /// the decoder refused the scan (not moving, as the filter, which
    /// never steps on a refused scan).
    poses: Vec<Option<OdometryPose>>,
    len: usize,
    /// Frames before the held-back span.
    train_len: usize,
}

/// Which window of which recording one training sequence is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowDraw {
    pub recording: usize,
    pub start: usize,
}

/// What was read, for the trainer's first log line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingSummary {
    pub recordings: usize,
    pub frames: usize,
    pub train_frames: usize,
    pub held_back_frames: usize,
    pub refused_scans: u64,
    /// Recordings whose training span is shorter than one window.
    pub too_short: Vec<PathBuf>,
}

impl std::fmt::Display for RecordingSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} recordings, {} frames ({} for training, {} held back), {} scans refused by the decoder",
            self.recordings,
            self.frames,
            self.train_frames,
            self.held_back_frames,
            self.refused_scans
        )?;
        for p in &self.too_short {
            write!(f, "; {} is too short to train on", p.display())?;
        }
        Ok(())
    }
}

/// Training windows from recordings, split into training and held-back spans.
#[derive(Debug)]
pub struct RecordingSource {
    grid: GridSpec,
    recordings: Vec<Decoded>,
    /// Indices of the recordings that hold a training window.
    trainable: Vec<usize>,
    seq_len: usize,
    summary: RecordingSummary,
}

impl RecordingSource {
    /// Reads and decodes `paths` (scan topic `topic`, or each file's only
    /// one), holding back the last `validation_fraction` of each; targets
    /// are decoded by `target_occupied` when it sets them apart from the
    /// input, and with `supervised` every scan's recorded truth is kept
    /// (paired by stamp; a recording without it is refused).
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        paths: &[PathBuf],
        topic: Option<&str>,
        grid: GridSpec,
        seq_len: usize,
        validation_fraction: f64,
        target_occupied: TargetOccupied,
        supervised: bool,
        log: impl FnMut(String),
    ) -> Result<Self, RecordingSourceError> {
        Self::load_with_poses(
            paths,
            topic,
            None,
            grid,
            seq_len,
            validation_fraction,
            target_occupied,
            supervised,
            log,
        )
    }

    /// [`RecordingSource::load`] with each scan's pose from `poses`
    /// (`--odom-topic`, `--tf-frames`) instead of the scans' own.
    #[allow(clippy::too_many_arguments)]
    pub fn load_with_poses(
        paths: &[PathBuf],
        topic: Option<&str>,
        poses: Option<&PoseSource>,
        grid: GridSpec,
        seq_len: usize,
        validation_fraction: f64,
        target_occupied: TargetOccupied,
        supervised: bool,
        mut log: impl FnMut(String),
    ) -> Result<Self, RecordingSourceError> {
        if !(0.0..1.0).contains(&validation_fraction) {
            return Err(RecordingSourceError::Fraction(validation_fraction));
        }
        let mut recordings = Vec::new();
        let mut refused_scans = 0;
        for path in paths {
            let truth = supervised
                .then(|| truth_by_stamp(path, &grid))
                .transpose()?;
            let (decoded, refused) = decode(
                path,
                topic,
                poses,
                &grid,
                validation_fraction,
                target_occupied,
                truth.as_ref(),
                &mut log,
            )?;
            refused_scans += refused;
            recordings.push(decoded);
        }
        let trainable: Vec<usize> = (0..recordings.len())
            .filter(|&i| recordings[i].train_len >= seq_len)
            .collect();
        if trainable.is_empty() {
            return Err(RecordingSourceError::TooShort {
                seq_len,
                longest: recordings.iter().map(|r| r.train_len).max().unwrap_or(0),
            });
        }
        let summary = RecordingSummary {
            recordings: recordings.len(),
            frames: recordings.iter().map(|r| r.len).sum(),
            train_frames: recordings.iter().map(|r| r.train_len).sum(),
            held_back_frames: recordings.iter().map(|r| r.len - r.train_len).sum(),
            refused_scans,
            too_short: recordings
                .iter()
                .filter(|r| r.train_len < seq_len)
                .map(|r| r.path.clone())
                .collect(),
        };
        Ok(Self {
            grid,
            recordings,
            trainable,
            seq_len,
            summary,
        })
    }

    pub fn summary(&self) -> &RecordingSummary {
        &self.summary
    }

    pub fn grid(&self) -> &GridSpec {
        &self.grid
    }

    /// Draws the next training window: a recording (uniformly among those
    /// long enough), then a start within its training span.
    pub fn draw<R: Rng>(&self, rng: &mut R) -> WindowDraw {
        let recording = self.trainable[rng.random_range(0..self.trainable.len())];
        let last_start = self.recordings[recording].train_len - self.seq_len;
        WindowDraw {
            recording,
            start: rng.random_range(0..=last_start),
        }
    }

    /// The held-back span's consecutive, non-overlapping windows of
    /// `seq_len` frames, recording by recording.
    pub fn held_back(&self, seq_len: usize) -> Vec<WindowDraw> {
        let mut windows = Vec::new();
        for (recording, r) in self.recordings.iter().enumerate() {
            let mut start = r.train_len;
            while seq_len > 0 && start + seq_len <= r.len {
                windows.push(WindowDraw { recording, start });
                start += seq_len;
            }
        }
        windows
    }

    /// The first `window` frames of each recording's held-back span, each
    /// recording a piece of its own: the snapshot gate's frames.
    pub fn held_back_frames(&self, window: usize) -> HeldBack {
        let mut held = HeldBack {
            frames: Vec::new(),
            poses: Vec::new(),
            pieces: Vec::new(),
            generation: 0,
        };
        for (recording, r) in self.recordings.iter().enumerate() {
            let start = held.frames.len();
            let len = (r.len - r.train_len).min(window);
            if len == 0 {
                continue;
            }
            held.frames
                .resize(start + len, Observation::empty(&self.grid));
            held.poses.resize(start + len, None);
            let draw = WindowDraw {
                recording,
                start: r.train_len,
            };
            self.fill(
                draw,
                &mut held.frames[start..],
                None,
                None,
                Some(&mut held.poses[start..]),
            );
            held.pieces.push(start..start + len);
        }
        held
    }

    /// Expands window `draw` into `observations` (one per frame, as many as
    /// given) and, if given, the targets (decoded by the rule `load` was
    /// given; only meaningful when it sets them apart), the truth (only
    /// meaningful when `load` was `supervised`) and the scanner's poses.
    pub fn fill(
        &self,
        draw: WindowDraw,
        observations: &mut [Observation],
        mut targets: Option<&mut [Observation]>,
        mut truth: Option<&mut [Occupancy]>,
        poses: Option<&mut [Option<OdometryPose>]>,
    ) {
        let r = &self.recordings[draw.recording];
        if let Some(poses) = poses {
            poses.copy_from_slice(&r.poses[draw.start..][..poses.len()]);
        }
        let cells = self.grid.cells();
        for (t, observation) in observations.iter_mut().enumerate() {
            let frame = &r.frames[(draw.start + t) * cells..][..cells];
            expand(frame, INPUT_VISIBLE, INPUT_OCCUPIED, observation);
            if let Some(targets) = targets.as_deref_mut() {
                expand(frame, TARGET_VISIBLE, TARGET_OCCUPIED, &mut targets[t]);
            }
            if let Some(truth) = truth.as_deref_mut() {
                for (cell, &b) in truth[t].as_slice_mut().iter_mut().zip(frame) {
                    *cell = f32::from(u8::from(b & TRUTH_OCCUPIED != 0));
                }
            }
        }
    }
}

/// Writes the two bits of each cell's byte into the visible and occupied planes.
fn expand(frame: &[u8], visible_bit: u8, occupied_bit: u8, out: &mut Observation) {
    let cells = frame.len();
    let (visible, occupied) = out.as_slice_mut().split_at_mut(cells);
    for ((v, o), &b) in visible.iter_mut().zip(occupied).zip(frame) {
        *v = f32::from(u8::from(b & visible_bit != 0));
        *o = f32::from(u8::from(b & occupied_bit != 0));
    }
}

/// Packs an observation's planes into bits of `frame`.
fn pack(observation: &Observation, visible_bit: u8, occupied_bit: u8, frame: &mut [u8]) {
    let cells = frame.len();
    let (visible, occupied) = observation.as_slice().split_at(cells);
    for ((b, &v), &o) in frame.iter_mut().zip(visible).zip(occupied) {
        if v >= 0.5 {
            *b |= visible_bit;
        }
        if o >= 0.5 {
            *b |= occupied_bit;
        }
    }
}

/// The recorded ground truth of an MCAP file (`deeptrack_msgs/msg/Truth`),
/// each raster by its stamp, checked to lie on `grid`.
fn truth_by_stamp(
    path: &Path,
    grid: &GridSpec,
) -> Result<HashMap<u64, Vec<u8>>, RecordingSourceError> {
    let no_truth = |why: String| RecordingSourceError::NoTruth {
        path: path.to_owned(),
        why,
    };
    if recording::detect(path)? != recording::Format::Mcap {
        return Err(no_truth("it is not an MCAP file".into()));
    }
    let (truths, _) = recording::mcap::messages::<Truth>(path).map_err(RecordingError::from)?;
    if truths.is_empty() {
        return Err(no_truth("it holds no deeptrack_msgs/msg/Truth".into()));
    }
    let mut by_stamp = HashMap::with_capacity(truths.len());
    for truth in truths {
        let found = truth.geometry.spec().ok();
        if found.as_ref() != Some(grid) {
            return Err(RecordingSourceError::TruthGrid {
                path: path.to_owned(),
                found: found.map_or_else(|| "invalid".into(), |g| describe(&g)),
                expected: describe(grid),
            });
        }
        let stamp = truth.header.stamp.to_ns().unwrap_or(0);
        by_stamp.insert(stamp, truth.cells);
    }
    Ok(by_stamp)
}

/// `WxH of R m cells, robot at row R, col C`.
fn describe(g: &GridSpec) -> String {
    format!(
        "{}x{} of {} m cells with the robot at row {}, col {}",
        g.width, g.height, g.resolution, g.robot_row, g.robot_col
    )
}

/// Reads and decodes one recording; returns it and the scans refused.
#[allow(clippy::too_many_arguments)]
fn decode(
    path: &Path,
    topic: Option<&str>,
    poses: Option<&PoseSource>,
    grid: &GridSpec,
    validation_fraction: f64,
    target_occupied: TargetOccupied,
    truth: Option<&HashMap<u64, Vec<u8>>>,
    log: &mut impl FnMut(String),
) -> Result<(Decoded, u64), RecordingSourceError> {
    let mut reader = recording::open_with_poses(path, topic, poses)?;
    let mut scans = GridScans::new(grid);
    let (mut input, mut target) = (Observation::empty(grid), Observation::empty(grid));
    let cells = grid.cells();
    let mut frames = Vec::new();
    let mut poses = Vec::new();
    let mut refused = 0u64;
    for (index, scan) in (0u64..).zip(reader.by_ref()) {
        let scan = scan?;
        let start = frames.len();
        frames.resize(start + cells, 0u8);
        if let Some(truth) = truth {
            let raster =
                truth
                    .get(&scan.stamp_ns)
                    .ok_or_else(|| RecordingSourceError::NoTruth {
                        path: path.to_owned(),
                        why: format!("scan {index} (stamp {} ns) has no truth", scan.stamp_ns),
                    })?;
            for (b, &t) in frames[start..].iter_mut().zip(raster) {
                if t != 0 {
                    *b |= TRUTH_OCCUPIED;
                }
            }
        }
        let decoded = scans
            .load(&scan, index)
            .map_err(|e| e.to_string())
            .and_then(|(msg, d)| {
                d.decode(msg.ranges(), &mut input)
                    .map_err(|e| e.to_string())?;
                if target_occupied.separate_targets() {
                    target_occupied
                        .decode(d, msg.ranges(), &mut target)
                        .map_err(|e| e.to_string())?;
                }
                Ok(())
            });
        poses.push(match (&decoded, scan.pose) {
            (Ok(()), Some(p)) => Some(OdometryPose {
                x: p.x,
                y: p.y,
                yaw: p.yaw,
            }),
            _ => None,
        });
        match decoded {
            Ok(()) => {
                let frame = &mut frames[start..];
                pack(&input, INPUT_VISIBLE, INPUT_OCCUPIED, frame);
                if target_occupied.separate_targets() {
                    pack(&target, TARGET_VISIBLE, TARGET_OCCUPIED, frame);
                }
            }
            Err(why) => {
                if refused == 0 {
                    log(format!(
                        "{}: scan {index} refused ({why}); refused scans train as unobserved frames",
                        path.display()
                    ));
                }
                refused += 1;
            }
        }
    }
    if let Some(end @ recording::ReadEnd::Truncated { .. }) = reader.end() {
        log(format!("{}: {end}", path.display()));
    }
    let len = frames.len() / cells;
    let held = (len as f64 * validation_fraction).ceil() as usize;
    Ok((
        Decoded {
            path: path.to_owned(),
            frames,
            poses,
            len,
            train_len: len - held.min(len),
        },
        refused,
    ))
}

// The planes the bits stand for, named once.
const _: () = assert!(VISIBLE == 0 && OCCUPIED == 1);

#[cfg(test)]
mod tests {
    use std::fmt::Write as _;

    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    use super::*;

    fn grid() -> GridSpec {
        GridSpec {
            width: 16,
            height: 16,
            resolution: 1.0,
            robot_row: 13,
            robot_col: 8,
        }
    }

    /// A CARMEN log of `scans` 180° scans; scan `i` sees a wall at
    /// `2 + i % 5` metres, so every frame tells which scan it came from.
    fn write_log(path: &Path, scans: usize) {
        let mut text = String::from("PARAM robot_front_laser_max 8.0\n");
        for i in 0..scans {
            let _ = write!(text, "FLASER 180");
            for _ in 0..180 {
                let _ = write!(text, " {}", 2 + i % 5);
            }
            let _ = writeln!(text, " 0 0 0 0 0 0 {i}.0 host {i}.0");
        }
        std::fs::write(path, text).unwrap();
    }

    fn temp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("dt-recsrc-{}-{name}", std::process::id()))
    }

    #[test]
    fn held_back_spans_are_whole_tails_and_windows_never_reach_them() {
        let (a, b) = (temp("a.log"), temp("b.log"));
        write_log(&a, 50);
        write_log(&b, 12);
        let mut lines = Vec::new();
        let source = RecordingSource::load(
            &[a.clone(), b.clone()],
            None,
            grid(),
            10,
            0.2,
            TargetOccupied::Behind,
            false,
            |l| lines.push(l),
        )
        .unwrap();
        let s = source.summary();
        assert_eq!((s.recordings, s.frames), (2, 62));
        // ceil(0.2 · 50) = 10 and ceil(0.2 · 12) = 3 frames held back.
        assert_eq!((s.train_frames, s.held_back_frames), (40 + 9, 10 + 3));
        assert_eq!(s.too_short, vec![b.clone()]);
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        for _ in 0..500 {
            let d = source.draw(&mut rng);
            assert_eq!(d.recording, 0, "b has no 10-frame training span");
            assert!(d.start + 10 <= 40, "{d:?} reaches the held-back span");
        }
        assert_eq!(
            source.held_back(5),
            vec![
                WindowDraw {
                    recording: 0,
                    start: 40
                },
                WindowDraw {
                    recording: 0,
                    start: 45
                },
            ]
        );
        let _ = std::fs::remove_file(&a);
        let _ = std::fs::remove_file(&b);
    }

    #[test]
    fn windows_expand_to_what_the_decoder_makes_of_each_scan() {
        let path = temp("c.log");
        write_log(&path, 20);
        let g = grid();
        let source = RecordingSource::load(
            std::slice::from_ref(&path),
            None,
            g,
            4,
            0.0,
            TargetOccupied::Behind,
            false,
            |_| {},
        )
        .unwrap();
        let mut observations = vec![Observation::empty(&g); 4];
        let mut targets = vec![Observation::empty(&g); 4];
        source.fill(
            WindowDraw {
                recording: 0,
                start: 7,
            },
            &mut observations,
            Some(&mut targets),
            None,
            None,
        );
        // Frame 7 + t is scan 7 + t, decoded directly.
        let mut scans = recording::open(&path, None).unwrap();
        let scan = scans.nth(8).unwrap().unwrap();
        let mut grid_scans = GridScans::new(&g);
        let (msg, decoder) = grid_scans.load(&scan, 8).unwrap();
        let (mut input, mut behind) = (Observation::empty(&g), Observation::empty(&g));
        decoder.decode(msg.ranges(), &mut input).unwrap();
        decoder.decode_behind(msg.ranges(), &mut behind).unwrap();
        assert_eq!(observations[1].as_slice(), input.as_slice());
        assert_eq!(targets[1].as_slice(), behind.as_slice());
        // Consecutive frames differ (walls at different ranges).
        assert_ne!(observations[0].as_slice(), observations[1].as_slice());
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn windows_carry_each_scans_pose_and_none_for_a_refused_scan() {
        let path = temp("poses.log");
        let mut text = String::from("PARAM robot_front_laser_max 8.0\n");
        for i in 0..6 {
            // Scan 3 has more beams than a scan message carries: refused.
            let beams = if i == 3 { 3000 } else { 180 };
            let _ = write!(text, "FLASER {beams}");
            for _ in 0..beams {
                let _ = write!(text, " 3");
            }
            let (x, y, yaw) = (0.5 * f64::from(i), -0.25 * f64::from(i), 0.1 * f64::from(i));
            let _ = writeln!(text, " {x} {y} {yaw} 0 0 0 {i}.0 host {i}.0");
        }
        std::fs::write(&path, text).unwrap();
        let g = grid();
        let source = RecordingSource::load(
            std::slice::from_ref(&path),
            None,
            g,
            6,
            0.0,
            TargetOccupied::Official,
            false,
            |_| {},
        )
        .unwrap();
        assert_eq!(source.summary().refused_scans, 1);
        let mut observations = vec![Observation::empty(&g); 5];
        let mut poses = vec![None; 5];
        source.fill(
            WindowDraw {
                recording: 0,
                start: 1,
            },
            &mut observations,
            None,
            None,
            Some(&mut poses),
        );
        let xs: Vec<Option<f64>> = poses.iter().map(|p| p.map(|p| p.x)).collect();
        assert_eq!(xs, [Some(0.5), Some(1.0), None, Some(2.0), Some(2.5)]);
        assert_eq!(poses[0].map(|p| (p.y, p.yaw)), Some((-0.25, 0.1)));
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn bad_fractions_and_short_recordings_are_refused() {
        let path = temp("d.log");
        write_log(&path, 5);
        let e = RecordingSource::load(
            std::slice::from_ref(&path),
            None,
            grid(),
            10,
            0.0,
            TargetOccupied::Official,
            false,
            |_| {},
        )
        .unwrap_err();
        assert!(e.to_string().contains("longest: 5 frames"), "{e}");
        let e = RecordingSource::load(
            std::slice::from_ref(&path),
            None,
            grid(),
            2,
            1.0,
            TargetOccupied::Official,
            false,
            |_| {},
        )
        .unwrap_err();
        assert!(e.to_string().contains("within [0, 1)"), "{e}");
        let missing = temp("missing.bag");
        let e = RecordingSource::load(
            &[missing],
            None,
            grid(),
            2,
            0.1,
            TargetOccupied::Official,
            false,
            |_| {},
        )
        .unwrap_err();
        assert!(e.to_string().contains("missing.bag"), "{e}");
        let _ = std::fs::remove_file(&path);
    }

    /// An MCAP file of `scans` CARMEN-like scans (180 beams over 180°) with
    /// a truth raster per scan whose cell `i % cells` is the one occupied.
    fn write_mcap_with_truth(path: &Path, scans: usize, g: &GridSpec) {
        use recording::mcap::{McapWriter, WriterOptions};
        use recording::ros2::{Header, Time};
        let mut writer = McapWriter::create(path, &WriterOptions::default()).unwrap();
        for i in 0..scans {
            let stamp_ns = 1_000_000_000 + i as u64 * 100_000_000;
            let scan = recording::RecordedScan {
                stamp_ns,
                frame_id: "laser".into(),
                geometry: recording::ScanGeometry {
                    beam_count: 180,
                    angle_min: -std::f32::consts::FRAC_PI_2,
                    angle_increment: std::f32::consts::PI / 180.0,
                    range_min: 0.1,
                    range_max: 8.0,
                    scan_time: 0.0,
                    time_increment: 0.0,
                },
                ranges: vec![3.0 + (i % 3) as f32; 180],
                pose: None,
            };
            writer.write_scan("/scan", &scan).unwrap();
            let mut cells = vec![0u8; g.cells()];
            cells[i % g.cells()] = 1;
            let truth = Truth {
                header: Header {
                    stamp: Time::from_ns(stamp_ns),
                    frame_id: "laser".into(),
                },
                seq: i as u64,
                episode: 0,
                geometry: common::msg::GridGeometry::from(g),
                objects: Vec::new(),
                cells,
            };
            writer
                .write("/deeptrack/truth", stamp_ns, stamp_ns, &truth)
                .unwrap();
        }
        writer.finish().unwrap();
    }

    #[test]
    fn supervised_windows_carry_each_scans_recorded_truth() {
        let path = temp("truth.mcap");
        let g = grid();
        write_mcap_with_truth(&path, 30, &g);
        let source = RecordingSource::load(
            std::slice::from_ref(&path),
            None,
            g,
            5,
            0.0,
            TargetOccupied::Official,
            true,
            |_| {},
        )
        .unwrap();
        let mut observations = vec![Observation::empty(&g); 5];
        let mut truth = vec![Occupancy::zeros(&g); 5];
        source.fill(
            WindowDraw {
                recording: 0,
                start: 11,
            },
            &mut observations,
            None,
            Some(&mut truth),
            None,
        );
        for (t, frame) in truth.iter().enumerate() {
            let occupied: Vec<usize> = (0..g.cells())
                .filter(|&c| frame.as_slice()[c] == 1.0)
                .collect();
            assert_eq!(occupied, [11 + t], "frame {t}");
        }
        // Truth on another grid than the flags' is refused, naming both.
        let other = GridSpec {
            resolution: 0.5,
            ..g
        };
        let e = RecordingSource::load(
            std::slice::from_ref(&path),
            None,
            other,
            5,
            0.0,
            TargetOccupied::Official,
            true,
            |_| {},
        )
        .unwrap_err();
        assert!(matches!(e, RecordingSourceError::TruthGrid { .. }), "{e}");
        // A CARMEN log has no truth to supervise with.
        let log = temp("no-truth.log");
        write_log(&log, 10);
        let e = RecordingSource::load(
            std::slice::from_ref(&log),
            None,
            g,
            5,
            0.0,
            TargetOccupied::Official,
            true,
            |_| {},
        )
        .unwrap_err();
        assert!(e.to_string().contains("not an MCAP file"), "{e}");
        let _ = std::fs::remove_file(&path);
        let _ = std::fs::remove_file(&log);
    }
}
