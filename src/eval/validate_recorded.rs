//! `deeptrack validate --recording FILE…`: every checkpoint of a run scored
//! on recorded real scans by [`super::recorded`]'s protocol, so a checkpoint
//! of `trainer_process --source recording` can be chosen on the span it held
//! back (`--held-back`, the trainer's `--validation-fraction`) or any other
//! span (`--start/--end`).
//!
//! # The rule
//!
//! Recordings have no ground truth, so the simulator's rule (occluded F1,
//! [`super::validate`]) cannot apply. Here the checkpoint with the best
//! blind-frame F1 over k = 1..=blanked, every file's counts added up, wins:
//! what the network says about the cells a real scan sees while its input is
//! blank. Ties go to the earlier iteration. Last seen, scored on the same
//! frames, is printed beside it as the bar a checkpoint has to clear.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use common::grid::Occupancy;
use serde::{Deserialize, Serialize};
use trainer_process::checkpoint;

use super::baselines::LastSeen;
use super::predictor::ModelPredictor;
use super::recorded::{RecordedArgs, RecordedFigures, score_pooled};
use super::schedule::FrameSchedule;

/// One checkpoint's figures on the recordings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedCheckpoint {
    pub path: String,
    pub iteration: u64,
    pub figures: RecordedFigures,
}

/// `deeptrack validate --recording --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedValidation {
    pub recordings: Vec<String>,
    /// `WIDTHxHEIGHT@RESOLUTION` the scans were decoded at.
    pub grid: String,
    /// Frames scored, over all recordings.
    pub frames: u64,
    pub checkpoints: Vec<RecordedCheckpoint>,
    /// Last seen on the same frames.
    pub last_seen: RecordedFigures,
    /// The path of the checkpoint the rule picks.
    pub best: String,
}

/// Scores every checkpoint of `paths` on `args`' recordings.
pub fn validate(
    args: &RecordedArgs,
    paths: &[PathBuf],
    progress: &mut dyn FnMut(&str),
) -> Result<RecordedValidation> {
    let Some(first) = paths.first() else {
        bail!("Unable to validate on recordings since no checkpoint was found");
    };
    let grid = args.grid(checkpoint::load(first)?.grid)?;
    let sequences = args.load(&grid)?;
    let schedule = FrameSchedule::OFFICIAL;
    let mut out = Occupancy::zeros(&grid);
    let mut pooled = |predictor: &mut dyn super::predictor::Predictor| {
        let frames = sequences.iter().map(|(_, seq)| seq.frames.as_slice());
        score_pooled(predictor, frames, schedule, &mut out)
    };
    let last_seen = RecordedFigures::from(&pooled(&mut LastSeen::new(&grid))?);
    let mut checkpoints = Vec::new();
    for path in paths {
        let started = Instant::now();
        let c = checkpoint::load(path)?;
        if c.grid.width != grid.width || c.grid.height != grid.height {
            bail!(
                "Unable to compare {} with {} since it was trained on a {}x{} grid, not {}x{}",
                path.display(),
                first.display(),
                c.grid.width,
                c.grid.height,
                grid.width,
                grid.height
            );
        }
        let mut network = ModelPredictor::new(&c.params)
            .with_context(|| format!("Unable to build the network of {}", path.display()))?;
        let figures = RecordedFigures::from(&pooled(&mut network)?);
        progress(&format!(
            "validate: iteration {}: blind F1 {:.3} (last seen {:.3}), moved-in recall {:.3} ({:.1} s, {})",
            c.state.iteration,
            figures.blind_f1,
            last_seen.blind_f1,
            figures.moved_in_recall,
            started.elapsed().as_secs_f64(),
            path.display()
        ));
        checkpoints.push(RecordedCheckpoint {
            path: path.display().to_string(),
            iteration: c.state.iteration,
            figures,
        });
    }
    checkpoints.sort_by_key(|c| c.iteration);
    let best = pick(&checkpoints).path.clone();
    Ok(RecordedValidation {
        recordings: args
            .recording
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
        grid: format!("{}x{}@{}", grid.width, grid.height, grid.resolution),
        frames: sequences.iter().map(|(_, s)| s.frames.len() as u64).sum(),
        checkpoints,
        last_seen,
        best,
    })
}

/// The rule: the best pooled blind F1, the earlier iteration on ties.
/// `checkpoints` is sorted by iteration and not empty.
fn pick(checkpoints: &[RecordedCheckpoint]) -> &RecordedCheckpoint {
    checkpoints
        .iter()
        .reduce(|best, c| {
            if c.figures.blind_f1 > best.figures.blind_f1 {
                c
            } else {
                best
            }
        })
        .expect("at least one checkpoint")
}

/// The validation for a terminal: one line per checkpoint, last seen, the pick.
pub fn to_table(v: &RecordedValidation) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "deeptrack validate --recording: {} frames of {} recording(s) on {}; blind frames of the official dropout scored against their real scans",
        v.frames,
        v.recordings.len(),
        v.grid
    );
    let _ = writeln!(
        out,
        "{:>10} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>8}  checkpoint",
        "iteration", "P", "R", "F1", "F1@1", "F1@5", "F1@10", "moved-in"
    );
    let row = |out: &mut String, label: &str, f: &RecordedFigures, path: &str| {
        let at = |k: usize| f.f1_by_k.get(k - 1).copied().unwrap_or(0.0);
        let _ = writeln!(
            out,
            "{label:>10} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>8.3}  {path}",
            f.blind_precision,
            f.blind_recall,
            f.blind_f1,
            at(1),
            at(5),
            at(10),
            f.moved_in_recall
        );
    };
    for c in &v.checkpoints {
        row(&mut out, &c.iteration.to_string(), &c.figures, &c.path);
    }
    row(&mut out, "last seen", &v.last_seen, "");
    let _ = writeln!(
        out,
        "best (blind F1 over k = 1..10): {}",
        Path::new(&v.best).display()
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checkpoint(iteration: u64, blind_f1: f64) -> RecordedCheckpoint {
        RecordedCheckpoint {
            path: format!("c{iteration}"),
            iteration,
            figures: RecordedFigures {
                blind_precision: 0.0,
                blind_recall: 0.0,
                blind_f1,
                f1_by_k: vec![],
                moved_in_recall: 0.0,
                moved_in_cells: 0,
                blind_cells: 0,
            },
        }
    }

    #[test]
    fn the_best_blind_f1_wins_and_ties_go_to_the_earlier_iteration() {
        let cs = [
            checkpoint(100, 0.4),
            checkpoint(200, 0.6),
            checkpoint(300, 0.6),
            checkpoint(400, 0.5),
        ];
        assert_eq!(pick(&cs).iteration, 200);
        assert_eq!(pick(&cs[..1]).iteration, 100);
    }
}
