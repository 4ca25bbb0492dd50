//! `deeptrack eval --recording`: recorded real scans decoded onto the weights'
//! grid and scored, beside the baselines, by the protocol of
//! [`network::score::recorded`] (re-exported here: [`score_recorded`],
//! [`RecordedScore`]).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use network::model::Params;
pub use network::score::recorded::{
    RecordedScore, score_pooled, score_recorded, score_recorded_moving,
};
use network::warp::{OdometryPose, StepMotion};
use recording::decode::GridScans;
use serde::{Deserialize, Serialize};

use super::baselines::{LastSeen, ObservationOnly};
use super::metrics::Confusion;
use super::predictor::{ModelPredictor, Uncompensated};
use super::schedule::FrameSchedule;
use crate::weights_source::WeightsSource;

/// Flags of `deeptrack eval --recording` (and `validate`'s recordings).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RecordedArgs {
    /// Score on recorded real scans instead of simulated seeds: MCAP
    /// (ROS 2 LaserScan), ROS 1 bags or CARMEN logs, each file its own
    /// sequence, figures per file and over all of them.
    #[arg(long, num_args = 1.., value_name = "FILE")]
    pub recording: Vec<PathBuf>,
    /// The LaserScan topic of each recording (default: its only one).
    #[arg(long, requires = "recording")]
    pub topic: Option<String>,
    /// Score only scans at or after this many seconds from each recording's
    /// first scan.
    #[arg(long, requires = "recording")]
    pub start: Option<f64>,
    /// Score only scans before this many seconds from each recording's first
    /// scan (with --start: a held-back span).
    #[arg(long, requires = "recording")]
    pub end: Option<f64>,
    /// Score only the last FRACTION of each recording's frames: the span
    /// `trainer_process --source recording --validation-fraction FRACTION`
    /// held back (ceil(frames × FRACTION) frames), so a checkpoint is chosen
    /// on frames it was not trained on.
    #[arg(long, requires = "recording", conflicts_with_all = ["start", "end"])]
    pub held_back: Option<f64>,
    /// Cell side in metres the scans are decoded at, overriding the weights'
    /// grid resolution (the network is convolutional: only the cell counts
    /// are fixed by the weights).
    #[arg(long, requires = "recording")]
    pub resolution: Option<f32>,
    /// Where a ROS recording's scanner poses come from (CARMEN lines carry
    /// their own): a moving scanner's frames are scored with the belief
    /// moved by them.
    #[command(flatten)]
    pub poses: recording::cli::PoseArgs,
}

impl RecordedArgs {
    /// The grid the recordings are decoded on: the weights' `grid`, at
    /// `--resolution` if given.
    pub fn grid(&self, mut grid: GridSpec) -> Result<GridSpec> {
        if let Some(r) = self.resolution {
            grid.resolution = r;
            grid.validate()
                .with_context(|| format!("Unable to decode the recordings at --resolution {r}"))?;
        }
        Ok(grid)
    }

    /// Every `--recording` decoded onto `grid`, within `--start/--end` or
    /// `--held-back`.
    pub fn load(&self, grid: &GridSpec) -> Result<Vec<(PathBuf, RecordedSequence)>> {
        if let Some(f) = self.held_back
            && !(f > 0.0 && f <= 1.0)
        {
            bail!("Unable to score a held-back span since --held-back {f} is not within (0, 1]");
        }
        self.recording
            .iter()
            .map(|path| {
                let source = self.poses.source();
                let mut seq = load_sequence(
                    path,
                    self.topic.as_deref(),
                    source.as_ref(),
                    (self.start, self.end),
                    grid,
                )?;
                if let Some(fraction) = self.held_back {
                    seq.keep_last(fraction);
                }
                Ok((path.clone(), seq))
            })
            .collect()
    }
}

/// The scans of one recording decoded onto the grid, as a sequence.
#[derive(Debug)]
pub struct RecordedSequence {
    pub frames: Vec<Observation>,
    /// The scanner's pose at each frame, when the recording gives one.
    pub poses: Vec<Option<recording::Pose2>>,
    /// Scans read in the span that the filter's decoder refused (each
    /// becomes an unobserved frame, as the filter would leave it).
    pub rejected: u64,
    /// The indices in `frames` of those refused scans.
    rejected_at: Vec<usize>,
    pub format: &'static str,
    pub topic: String,
    /// How the read ended: a cut-short file plays what is complete.
    pub end: recording::ReadEnd,
}

/// Reads `path`'s scans of `topic` within `[start, end)` seconds from the
/// first scan, with their poses (from `poses`, or the scans' own), and
/// decodes each onto `grid` with the filter's rule.
pub fn load_sequence(
    path: &Path,
    topic: Option<&str>,
    poses: Option<&recording::poses::PoseSource>,
    span: (Option<f64>, Option<f64>),
    grid: &GridSpec,
) -> Result<RecordedSequence> {
    let mut reader = recording::open_with_poses(path, topic, poses)?;
    let (format, topic) = (reader.format().name(), reader.topic().to_string());
    let mut scans = GridScans::new(grid);
    let (mut frames, mut frame_poses) = (Vec::new(), Vec::new());
    let (mut rejected, mut first_stamp) = (0u64, None);
    let mut rejected_at = Vec::new();
    let mut index = 0u64;
    for scan in reader.by_ref() {
        let scan = scan?;
        let first = *first_stamp.get_or_insert(scan.stamp_ns);
        let at = scan.stamp_ns.saturating_sub(first) as f64 * 1e-9;
        index += 1;
        if span.0.is_some_and(|s| at < s) || span.1.is_some_and(|e| at >= e) {
            continue;
        }
        let mut frame = Observation::empty(grid);
        let decoded = scans
            .load(&scan, index - 1)
            .map_err(|e| e.to_string())
            .and_then(|(msg, d)| {
                d.decode(msg.ranges(), &mut frame)
                    .map_err(|e| e.to_string())
            });
        if let Err(why) = decoded {
            if rejected == 0 {
                runtime::log_line!(
                    "eval: {}: scan {} refused ({why}); refused scans count as unobserved frames",
                    path.display(),
                    index - 1
                );
            }
            rejected += 1;
            rejected_at.push(frames.len());
            frame.clear();
        }
        frames.push(frame);
        frame_poses.push(scan.pose);
    }
    let end = reader.end().unwrap_or(recording::ReadEnd::Complete);
    if let recording::ReadEnd::Truncated { .. } = end {
        runtime::log_line!("eval: {}: {end}", path.display());
    }
    Ok(RecordedSequence {
        frames,
        poses: frame_poses,
        rejected,
        format,
        topic,
        end,
        rejected_at,
    })
}

impl RecordedSequence {
    /// The motion into each frame by its pose (the filter's rule:
    /// [`network::score::recorded::motions`]).
    pub fn motions(&self, grid: &GridSpec) -> Vec<StepMotion> {
        let poses: Vec<Option<OdometryPose>> = self
            .poses
            .iter()
            .map(|p| {
                p.map(|p| OdometryPose {
                    x: p.x,
                    y: p.y,
                    yaw: p.yaw,
                })
            })
            .collect();
        network::score::recorded::motions(grid, &poses)
    }

    /// Keeps only the last `ceil(frames × fraction)` frames: the trainer's
    /// held-back span (`trainer_process::source::recording`).
    pub fn keep_last(&mut self, fraction: f64) {
        let len = self.frames.len();
        let cut = len - ((len as f64 * fraction).ceil() as usize).min(len);
        self.frames.drain(..cut);
        self.poses.drain(..cut);
        self.rejected_at.retain(|&i| i >= cut);
        self.rejected_at.iter_mut().for_each(|i| *i -= cut);
        self.rejected = self.rejected_at.len() as u64;
    }
}

/// One predictor's figures, as `--json` prints them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedFigures {
    pub blind_precision: f64,
    pub blind_recall: f64,
    pub blind_f1: f64,
    /// F1 in blanked frame k, index k − 1.
    pub f1_by_k: Vec<f64>,
    pub moved_in_recall: f64,
    /// Moved-in cells counted (the recall's denominator).
    pub moved_in_cells: u64,
    /// Cells scored in blanked frames.
    pub blind_cells: u64,
}

impl From<&RecordedScore> for RecordedFigures {
    fn from(s: &RecordedScore) -> Self {
        let blind = s.blind();
        Self {
            blind_precision: blind.precision(),
            blind_recall: blind.recall(),
            blind_f1: blind.f1(),
            f1_by_k: s.by_k.iter().map(Confusion::f1).collect(),
            moved_in_recall: s.moved_in.recall(),
            moved_in_cells: s.moved_in.tp + s.moved_in.fn_,
            blind_cells: blind.cells(),
        }
    }
}

/// The three predictors' figures on one set of frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedSystems {
    pub network: RecordedFigures,
    /// On a recording with motion: the same weights without ego-motion
    /// compensation (`network` and `last_seen` are moved by the poses).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network_no_ego_motion: Option<RecordedFigures>,
    pub last_seen: RecordedFigures,
    pub observation_only: RecordedFigures,
}

/// One recording's line of the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedFile {
    pub path: String,
    pub format: String,
    pub topic: String,
    pub frames: u64,
    pub rejected: u64,
    pub read_end: String,
    pub scores: RecordedSystems,
}

/// `deeptrack eval --recording --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedReport {
    pub weights: String,
    /// `WIDTHxHEIGHT@RESOLUTION` the scans were decoded at.
    pub grid: String,
    pub shown: usize,
    pub blanked: usize,
    pub files: Vec<RecordedFile>,
    /// Every file's counts added up.
    pub all: RecordedSystems,
}

/// Runs `deeptrack eval --recording`.
pub fn run(args: &RecordedArgs, json: bool, params: &Params, source: &WeightsSource) -> Result<()> {
    let grid = args.grid(source.meta.grid)?;
    let schedule = FrameSchedule::OFFICIAL;
    let mut network =
        ModelPredictor::new(params).context("Unable to build the network of the weights")?;
    let mut last_seen = LastSeen::new(&grid);
    let mut out = Occupancy::zeros(&grid);
    let mut files = Vec::new();
    let mut totals: [RecordedScore; 3] =
        std::array::from_fn(|_| RecordedScore::new(schedule.blanked()));
    let mut uncompensated_total: Option<RecordedScore> = None;
    for (path, seq) in args.load(&grid)? {
        let motions = seq.motions(&grid);
        let scores = [
            score_recorded_moving(&mut network, &seq.frames, &motions, schedule, &mut out)?,
            score_recorded_moving(&mut last_seen, &seq.frames, &motions, schedule, &mut out)?,
            score_recorded_moving(
                &mut ObservationOnly,
                &seq.frames,
                &motions,
                schedule,
                &mut out,
            )?,
        ];
        totals.iter_mut().zip(&scores).for_each(|(t, s)| t.merge(s));
        let uncompensated = match motions.iter().any(|m| *m != StepMotion::Still) {
            true => Some(score_recorded_moving(
                &mut Uncompensated(&mut network),
                &seq.frames,
                &motions,
                schedule,
                &mut out,
            )?),
            false => None,
        };
        if let Some(u) = &uncompensated {
            uncompensated_total
                .get_or_insert_with(|| RecordedScore::new(schedule.blanked()))
                .merge(u);
        }
        files.push(RecordedFile {
            path: path.display().to_string(),
            format: seq.format.to_string(),
            topic: seq.topic,
            frames: seq.frames.len() as u64,
            rejected: seq.rejected,
            read_end: seq.end.to_string(),
            scores: systems(&scores, uncompensated.as_ref()),
        });
    }
    let report = RecordedReport {
        weights: source.name(),
        grid: format!("{}x{}@{}", grid.width, grid.height, grid.resolution),
        shown: schedule.shown(),
        blanked: schedule.blanked(),
        files,
        all: systems(&totals, uncompensated_total.as_ref()),
    };
    if json {
        runtime::out_line!("{}", serde_json::to_string(&report)?)?;
    } else {
        runtime::log::write_stdout(format_args!("{}", table(&report)))?;
    }
    Ok(())
}

fn systems(scores: &[RecordedScore; 3], uncompensated: Option<&RecordedScore>) -> RecordedSystems {
    RecordedSystems {
        network: (&scores[0]).into(),
        network_no_ego_motion: uncompensated.map(Into::into),
        last_seen: (&scores[1]).into(),
        observation_only: (&scores[2]).into(),
    }
}

/// The report for a terminal: per file and over all, blind P/R/F1, F1 at
/// k = 1, 5, 10 and moved-in recall per predictor.
fn table(report: &RecordedReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "deeptrack eval --recording: weights {}, grid {}, {} shown / {} blanked; scored against each blanked frame's real scan on the cells it sees",
        report.weights, report.grid, report.shown, report.blanked
    );
    let _ = writeln!(
        out,
        "{:<28} {:<17} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>8}",
        "file", "system", "P", "R", "F1", "F1@1", "F1@5", "F1@10", "moved-in"
    );
    let rows = report
        .files
        .iter()
        .map(|f| {
            let name = Path::new(&f.path)
                .file_name()
                .map_or_else(|| f.path.clone(), |n| n.to_string_lossy().into_owned());
            (name, &f.scores)
        })
        .chain(std::iter::once(("all".to_string(), &report.all)));
    for (name, s) in rows {
        let systems = [
            Some(("network", &s.network)),
            s.network_no_ego_motion
                .as_ref()
                .map(|f| ("network, no ego", f)),
            Some(("last seen", &s.last_seen)),
            Some(("observation only", &s.observation_only)),
        ];
        for (system, fig) in systems.into_iter().flatten() {
            let at = |k: usize| fig.f1_by_k.get(k - 1).copied().unwrap_or(0.0);
            // No moved-in cells: none counted (a moving scanner's frames).
            let moved_in = match fig.moved_in_cells {
                0 => "n/a".to_owned(),
                _ => format!("{:.3}", fig.moved_in_recall),
            };
            let _ = writeln!(
                out,
                "{name:<28} {system:<17} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {moved_in:>8}",
                fig.blind_precision,
                fig.blind_recall,
                fig.blind_f1,
                at(1),
                at(5),
                at(10),
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use common::geometry::GridSpec;

    use super::*;

    #[test]
    fn the_held_back_span_is_the_trainers_last_frames_with_their_refusals() {
        let g = GridSpec {
            width: 1,
            height: 1,
            resolution: 1.0,
            robot_row: 0,
            robot_col: 0,
        };
        let mut seq = RecordedSequence {
            frames: (0..10).map(|_| Observation::empty(&g)).collect(),
            poses: vec![None; 10],
            rejected: 3,
            rejected_at: vec![1, 7, 9],
            format: "test",
            topic: String::new(),
            end: recording::ReadEnd::Complete,
        };
        // ceil(10 × 0.25) = 3 frames: 7, 8, 9 (the trainer's rule).
        seq.keep_last(0.25);
        assert_eq!((seq.frames.len(), seq.poses.len()), (3, 3));
        assert_eq!((seq.rejected, seq.rejected_at.clone()), (2, vec![0, 2]));
    }
}
