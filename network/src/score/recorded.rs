//! Scoring a predictor on a recorded sequence of real scans, where no ground
//! truth exists: by what the unsupervised objective means. `deeptrack eval
//! --recording` and `validate --recording` report these figures; the live
//! trainer's snapshot gate (`trainer_process/src/gate.rs`) judges snapshots by
//! them, so the protocol lives here, below both.
//!
//! # Protocol
//!
//! A recording is one sequence of observations, each a real scan decoded onto
//! the weights' grid (the filter's own decoding rule). Every predictor is
//! reset at the start and fed frame `t` if the [`FrameSchedule`] shows it
//! (official: 10 shown, 10 blanked), else an all-unobserved grid — exactly
//! the input the trainer's dropout gives the network. In each blanked frame
//! `t`, `k` steps after the last shown frame `s` (`k = 1..=blanked`), the
//! prediction (`p ≥ 0.5`) is scored against the real scan of frame `t` that
//! the predictor was not shown:
//!
//! * **`by_k[k − 1]`** — precision, recall and F1 over the cells scan `t`
//!   sees (visible channel 1), its occupied channel as the label; **`blind`**
//!   merges `k = 1..=blanked`.
//! * **`moved_in`** — the cells scan `t` shows occupied that scan `s` saw
//!   free (visible and not occupied): where moving objects went while the
//!   input was blank. Only recall is meaningful there (every such cell is
//!   occupied), so the figure is `tp / (tp + fn)`.
//!
//! Cells scan `t` does not see are not scored: nothing says what is there.
//! They are only counted ([`RecordedScore::unseen`]): how many of them the
//! predictor calls occupied, in every frame, shown or blanked — a network
//! that learnt to call the unknown occupied costs the figures above nothing,
//! so a sanity bound needs this rate.
//! Ratios with a zero denominator are 0 ([`super::metrics`]).
//!
//! # A moving scanner
//! When the frames come with the scanner's motion between them
//! ([`score_recorded_moving`]), every predictor is told each motion before
//! the frame ([`Predictor::moved`]): the odometry keeps running while the
//! input is blanked, as on a robot whose scanner drops out. The scoring is
//! unchanged — against frame `t`'s own scan, in frame `t`'s sensor frame. The
//! moved-in cells are not counted on such a sequence: "free in scan `s`,
//! occupied in scan `t`" compares two different sensor frames.

use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};

use super::metrics::{Confusion, THRESHOLD};
use super::predictor::Predictor;
use super::schedule::FrameSchedule;
use crate::forward::ShapeError;
use crate::warp::{EgoConfig, OdometryPose, PoseFollower, StepMotion};

/// Cells no scan of their frame saw, and how many of them a predictor called
/// occupied (`p ≥ 0.5`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Unseen {
    pub cells: u64,
    pub occupied: u64,
}

impl Unseen {
    /// `occupied / cells`; 0 when no cell went unseen.
    pub fn rate(&self) -> f64 {
        if self.cells == 0 {
            0.0
        } else {
            self.occupied as f64 / self.cells as f64
        }
    }

    pub fn merge(&mut self, other: &Unseen) {
        self.cells += other.cells;
        self.occupied += other.occupied;
    }

    /// Counts the cells of `out` that `scan` does not see.
    fn count(&mut self, out: &Occupancy, scan: &Observation) {
        let visible = &scan.as_slice()[..out.data.len()];
        for (&p, &v) in out.as_slice().iter().zip(visible) {
            if v < 0.5 {
                self.cells += 1;
                self.occupied += u64::from(p >= THRESHOLD);
            }
        }
    }
}

/// The scores of one predictor on one or more recorded sequences; sequences
/// merge by adding counts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedScore {
    /// Blanked frames `k` steps after the last shown one, index `k − 1`.
    pub by_k: Vec<Confusion>,
    /// Cells that became occupied while the input was blank.
    pub moved_in: Confusion,
    /// Every frame's cells its own scan does not see (not scored above).
    pub unseen: Unseen,
}

impl RecordedScore {
    pub fn new(blanked: usize) -> Self {
        Self {
            by_k: vec![Confusion::default(); blanked],
            moved_in: Confusion::default(),
            unseen: Unseen::default(),
        }
    }

    /// Every blanked frame, `k = 1..=blanked`.
    pub fn blind(&self) -> Confusion {
        self.by_k.iter().fold(Confusion::default(), |mut all, c| {
            all.merge(c);
            all
        })
    }

    /// Adds another sequence's counts (same schedule).
    pub fn merge(&mut self, other: &RecordedScore) {
        for (mine, theirs) in self.by_k.iter_mut().zip(&other.by_k) {
            mine.merge(theirs);
        }
        self.moved_in.merge(&other.moved_in);
        self.unseen.merge(&other.unseen);
    }
}

/// [`score_recorded`] on each of `sequences` (each from a reset predictor),
/// counts merged: the pooled figures of several files or held-back spans.
pub fn score_pooled<'a>(
    predictor: &mut dyn Predictor,
    sequences: impl IntoIterator<Item = &'a [Observation]>,
    schedule: FrameSchedule,
    out: &mut Occupancy,
) -> Result<RecordedScore, ShapeError> {
    let mut total = RecordedScore::new(schedule.blanked());
    for frames in sequences {
        total.merge(&score_recorded(predictor, frames, schedule, out)?);
    }
    Ok(total)
}

/// Scores `predictor` on the recorded sequence `frames` under `schedule`.
/// `out` is the predictor's output buffer, on the frames' grid.
pub fn score_recorded(
    predictor: &mut dyn Predictor,
    frames: &[Observation],
    schedule: FrameSchedule,
    out: &mut Occupancy,
) -> Result<RecordedScore, ShapeError> {
    score_recorded_moving(predictor, frames, &[], schedule, out)
}

/// The motion into each frame of a sequence posed at `poses`, on `grid`, by
/// the filter's rule ([`PoseFollower`] with the default jump bounds): a
/// frame without a pose does not move, a jump restarts the predictors.
pub fn motions(grid: &GridSpec, poses: &[Option<OdometryPose>]) -> Vec<StepMotion> {
    let mut motions = vec![StepMotion::Still; poses.len()];
    PoseFollower::new(*grid, EgoConfig::default()).sequence(poses, &mut motions);
    motions
}

/// [`score_recorded`] on a moving scanner: `motions[t]` (from [`motions`];
/// empty: none) is given to the predictor before frame `t` (module docs); a
/// jump resets it, as the filter resets its belief.
pub fn score_recorded_moving(
    predictor: &mut dyn Predictor,
    frames: &[Observation],
    motions: &[StepMotion],
    schedule: FrameSchedule,
    out: &mut Occupancy,
) -> Result<RecordedScore, ShapeError> {
    let stationary = motions.iter().all(|m| *m == StepMotion::Still);
    let mut score = RecordedScore::new(schedule.blanked());
    let Some(first) = frames.first() else {
        return Ok(score);
    };
    let mut empty = first.clone();
    empty.clear();
    predictor.reset();
    let mut last_shown: Option<&Observation> = None;
    for (t, frame) in frames.iter().enumerate() {
        match motions.get(t) {
            Some(StepMotion::Moved(motion)) => predictor.moved(motion),
            Some(StepMotion::Jumped(_)) => predictor.reset(),
            _ => {}
        }
        match schedule.blind_step(t) {
            None => {
                predictor.step(frame, out)?;
                score.unseen.count(out, frame);
                last_shown = Some(frame);
            }
            Some(k) => {
                predictor.step(&empty, out)?;
                score.unseen.count(out, frame);
                if let Some(shown) = last_shown {
                    let moved_in = stationary.then_some(&mut score.moved_in);
                    score_frame(out, frame, shown, &mut score.by_k[k - 1], moved_in);
                }
            }
        }
    }
    Ok(score)
}

/// Counts one blanked frame: `out` against `scan` on the cells `scan` sees,
/// and the moved-in cells relative to the last `shown` scan.
fn score_frame(
    out: &Occupancy,
    scan: &Observation,
    shown: &Observation,
    confusion: &mut Confusion,
    mut moved_in: Option<&mut Confusion>,
) {
    let cells = out.data.len();
    let (visible, occupied) = scan.as_slice().split_at(cells);
    let (was_visible, was_occupied) = shown.as_slice().split_at(cells);
    for (i, &p) in out.as_slice().iter().enumerate() {
        if visible[i] < 0.5 {
            continue;
        }
        let predicted = p >= THRESHOLD;
        let is_occupied = occupied[i] >= 0.5;
        confusion.add(predicted, is_occupied);
        if let Some(moved_in) = moved_in.as_deref_mut()
            && is_occupied
            && was_visible[i] >= 0.5
            && was_occupied[i] < 0.5
        {
            moved_in.add(predicted, true);
        }
    }
}

#[cfg(test)]
mod tests {
    use common::geometry::GridSpec;
    use common::grid::{OCCUPIED, VISIBLE};

    use super::super::baselines::{LastSeen, ObservationOnly};
    use super::*;

    fn grid() -> GridSpec {
        GridSpec {
            width: 3,
            height: 1,
            resolution: 1.0,
            robot_row: 0,
            robot_col: 1,
        }
    }

    /// A 1×3 frame from (visible, occupied) per cell.
    fn frame(cells: [(u8, u8); 3]) -> Observation {
        let mut o = Observation::empty(&grid());
        for (x, (v, occ)) in cells.into_iter().enumerate() {
            o.data[[VISIBLE, 0, x]] = f32::from(v);
            o.data[[OCCUPIED, 0, x]] = f32::from(occ);
        }
        o
    }

    /// Two shown frames then two blanked ones: the figures below are counted
    /// by hand from the four frames.
    fn recording() -> Vec<Observation> {
        vec![
            frame([(1, 1), (1, 0), (0, 0)]),
            // Last shown: cell 0 occupied, cell 1 free, cell 2 unseen.
            frame([(1, 1), (1, 0), (0, 0)]),
            // k = 1: something moved into cell 1; cell 2 seen free.
            frame([(1, 1), (1, 1), (1, 0)]),
            // k = 2: cell 0 unseen, cell 1 still occupied, cell 2 occupied
            // (it was unseen in the last shown frame: not moved in).
            frame([(0, 0), (1, 1), (1, 1)]),
        ]
    }

    #[test]
    fn last_seen_is_scored_on_the_cells_each_blanked_scan_sees() {
        let schedule = FrameSchedule::new(2, 2).unwrap();
        let mut out = Occupancy::zeros(&grid());
        let score = score_recorded(
            &mut LastSeen::new(&grid()),
            &recording(),
            schedule,
            &mut out,
        )
        .unwrap();
        // Last seen holds [1, 0, 0] through both blanked frames.
        // k = 1, cells 0..3 seen, labels [1, 1, 0]: tp 1 (cell 0), fn 1 (cell 1), tn 1.
        assert_eq!(
            score.by_k[0],
            Confusion {
                tp: 1,
                fp: 0,
                fn_: 1,
                tn: 1
            }
        );
        // k = 2, cells 1 and 2 seen, labels [1, 1], predictions [0, 0]: fn 2.
        assert_eq!(
            score.by_k[1],
            Confusion {
                tp: 0,
                fp: 0,
                fn_: 2,
                tn: 0
            }
        );
        // Moved in: cell 1 at k = 1 and cell 1 at k = 2 (seen free at the
        // last shown frame, occupied now), both missed.
        assert_eq!(score.moved_in.fn_, 2);
        assert_eq!(score.moved_in.tp, 0);
        assert_eq!(score.moved_in.recall(), 0.0);
        let blind = score.blind();
        assert_eq!((blind.tp, blind.fn_, blind.tn), (1, 3, 1));
        // F1 = 2·tp / (2·tp + fp + fn) = 2 / 5.
        assert!((blind.f1() - 0.4).abs() < 1e-12);
    }

    #[test]
    fn observation_only_predicts_nothing_in_blanked_frames() {
        let schedule = FrameSchedule::new(2, 2).unwrap();
        let mut out = Occupancy::zeros(&grid());
        let score = score_recorded(&mut ObservationOnly, &recording(), schedule, &mut out).unwrap();
        let blind = score.blind();
        assert_eq!((blind.tp, blind.fp, blind.fn_, blind.tn), (0, 0, 4, 1));
        assert_eq!(blind.f1(), 0.0);
    }

    #[test]
    fn sequences_merge_by_adding_counts() {
        let schedule = FrameSchedule::new(2, 2).unwrap();
        let mut out = Occupancy::zeros(&grid());
        let one = score_recorded(
            &mut LastSeen::new(&grid()),
            &recording(),
            schedule,
            &mut out,
        )
        .unwrap();
        let mut two = one.clone();
        two.merge(&one);
        assert_eq!(two.blind().fn_, 2 * one.blind().fn_);
        assert_eq!(two.moved_in.fn_, 4);
        let nothing = score_recorded(&mut LastSeen::new(&grid()), &[], schedule, &mut out).unwrap();
        assert_eq!(nothing.blind().cells(), 0);
    }

    #[test]
    fn unseen_cells_are_counted_in_every_frame_with_what_was_called_occupied() {
        let schedule = FrameSchedule::new(2, 2).unwrap();
        let mut out = Occupancy::zeros(&grid());
        let score = score_recorded(
            &mut LastSeen::new(&grid()),
            &recording(),
            schedule,
            &mut out,
        )
        .unwrap();
        // Unseen: cell 2 in frames 0, 1 (last seen says 0 there: never seen)
        // and cell 0 in frame 3, where last seen still holds its 1.
        assert_eq!(
            score.unseen,
            Unseen {
                cells: 3,
                occupied: 1
            }
        );
        assert!((score.unseen.rate() - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(Unseen::default().rate(), 0.0);
    }

    #[test]
    fn a_moving_scanner_moves_the_memory_and_skips_moved_in() {
        use super::super::predictor::Uncompensated;
        // A wall at odom (0, 1); the scanner drives 1 m a frame to its left
        // (+y), so the wall runs from column 0 to column 2.
        let frames = vec![
            frame([(1, 1), (1, 0), (1, 0)]),
            frame([(1, 0), (1, 1), (1, 0)]),
            frame([(1, 0), (1, 0), (1, 1)]),
        ];
        let poses: Vec<Option<OdometryPose>> = (0..3)
            .map(|t| {
                Some(OdometryPose {
                    x: 0.0,
                    y: t as f64,
                    yaw: 0.0,
                })
            })
            .collect();
        let motions = motions(&grid(), &poses);
        assert_eq!(motions[0], StepMotion::Still);
        assert!(matches!(
            motions[1..],
            [StepMotion::Moved(_), StepMotion::Moved(_)]
        ));
        let schedule = FrameSchedule::new(1, 2).unwrap();
        let mut out = Occupancy::zeros(&grid());
        let mut last = LastSeen::new(&grid());
        let warped =
            score_recorded_moving(&mut last, &frames, &motions, schedule, &mut out).unwrap();
        let blind = warped.blind();
        assert_eq!((blind.tp, blind.fp, blind.fn_, blind.tn), (2, 0, 0, 4));
        assert_eq!(
            warped.moved_in.cells(),
            0,
            "not counted on a moving scanner"
        );
        let still = score_recorded_moving(
            &mut Uncompensated(&mut last),
            &frames,
            &motions,
            schedule,
            &mut out,
        )
        .unwrap();
        let blind = still.blind();
        assert_eq!((blind.tp, blind.fp, blind.fn_, blind.tn), (0, 2, 2, 2));
        // Frames without poses give no motion.
        assert_eq!(
            self::motions(&grid(), &[None, None]),
            [StepMotion::Still; 2]
        );
    }
}
