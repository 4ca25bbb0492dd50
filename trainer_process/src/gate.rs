//! The snapshot gate: a snapshot reaches the filter only if it scores no
//! worse than the weights the filter runs, on recent data it was not
//! trained on (docs/ARCHITECTURE.md#the-snapshot-gate).
//!
//! Why: the unsupervised loss scores only the cells a scan sees and weighs
//! occupied ones by `--positive-weight`, so a fine-tune can lower it while
//! teaching the network to call every unseen cell occupied — which costs the
//! loss nothing and ruins the filter's output. The loss falling says nothing
//! about that; scoring the output as `deeptrack eval --recording` does, plus
//! a bound on the unseen cells called occupied, does.
//!
//! **The rule** ([`judge`]). Every snapshot due (every `--publish-every`
//! iterations) is a candidate. The candidate and the incumbent (the last
//! snapshot published, or the run's starting weights before any) are each
//! scored by [`score_recorded_moving`], piece by piece, under the official dropout
//! ([`FrameSchedule::OFFICIAL`]) on the same held-back frames. The candidate
//! is published iff all of
//!
//! * blind F1 ≥ incumbent's − `--gate-tolerance` (default 0.02),
//! * moved-in recall ≥ incumbent's − `--gate-moved-in-tolerance` (0.05),
//!   judged only when the held-back frames hold at least
//!   [`MIN_MOVED_IN_CELLS`] moved-in cells (the same cells for both: they
//!   depend on the scans only) — over fewer, a few cells near `p = 0.5`
//!   flipping moves the recall by more than any tolerance,
//! * the fraction of unseen cells it calls occupied (`p ≥ 0.5`, every held-back
//!   frame, [`network::score::recorded::Unseen`]) ≤ max(`--gate-max-occupied` (0.05),
//!   [`OCCUPIED_FACTOR`] × the incumbent's).
//!
//! A rejected candidate is not sent; training goes on from it (the next
//! candidate may recover), and the incumbent stays what it was.
//!
//! **A moving scanner.** The held-back frames carry their scans' poses, and
//! both networks are scored as the filter runs them: each piece's motions
//! come from the trainer's own pose rule ([`PoseFollower`] with the run's
//! `--ego-motion` and jump bounds), so a snapshot trained with compensation
//! is judged with it. Moved-in cells are not counted while the scanner
//! moves (`network::score::recorded`), so on a driving piece the moved-in
//! test falls away below [`MIN_MOVED_IN_CELLS`] on its own.
//!
//! **Held-back data.** With `--source live`, the newest `--gate-window`
//! steps of the live ring are never drawn for training
//! (`source::ring::Ring::holding_back`): training draws only from steps
//! older than the newest `W`, and since that boundary only moves forward, a
//! step inside the newest `W` has never been trainable. On a fleet
//! (`--live-instance`) each instance's ring holds back its own newest `W`,
//! and the gate scores on those of every instance that holds them, each
//! instance's its own pieces (`source::fleet`): a snapshot every robot
//! will run is judged on every robot's recent data. With `--source
//! recording`, the first `--gate-window` frames of each recording's held-back
//! span. With `--source sim` there is no gate (held-out episodes would have
//! to be simulated).

use std::ops::Range;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use network::model::Params;
use network::score::predictor::ModelPredictor;
use network::score::recorded::{RecordedScore, score_recorded_moving};
use network::score::schedule::FrameSchedule;
use network::warp::{EgoConfig, OdometryPose, PoseFollower, StepMotion};

/// The incumbent's unseen-occupied rate times this is the candidate's
/// ceiling when it is above `--gate-max-occupied`: the network may call
/// somewhat more of the unknown occupied than the weights it replaces, not
/// an order of magnitude more.
pub const OCCUPIED_FACTOR: f64 = 3.0;

/// Moved-in cells the held-back frames must hold for moved-in recall to be
/// judged. Measured: on 200 frames of a CARMEN log with 55 moved-in cells, a
/// candidate 20 iterations of Adam 1e-5 away from the shipped weights lost
/// 3 of them (recall 0.255 → 0.200).
pub const MIN_MOVED_IN_CELLS: u64 = 200;

/// At most one rejection line per this long; the others are counted in the
/// next line and on the status line.
const LOG_EVERY: Duration = Duration::from_secs(10);

/// The gate's thresholds (`--gate-*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateConfig {
    /// Held-back steps scored (`--gate-window`).
    pub window: usize,
    /// Blind F1 the candidate may lose (`--gate-tolerance`).
    pub f1_tolerance: f64,
    /// Moved-in recall the candidate may lose (`--gate-moved-in-tolerance`).
    pub moved_in_tolerance: f64,
    /// The unseen-occupied rate always allowed (`--gate-max-occupied`).
    pub max_occupied: f64,
}

impl GateConfig {
    pub const DEFAULT_WINDOW: usize = 200;
    pub const DEFAULT_F1_TOLERANCE: f64 = 0.02;
    pub const DEFAULT_MOVED_IN_TOLERANCE: f64 = 0.05;
    pub const DEFAULT_MAX_OCCUPIED: f64 = 0.05;
}

/// What the gate compares of one set of weights on the held-back frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Figures {
    /// F1 over every blanked frame (`eval --recording`'s blind F1).
    pub blind_f1: f64,
    /// Recall of the cells that became occupied while the input was blank.
    pub moved_in_recall: f64,
    /// Those cells counted (the recall's denominator).
    pub moved_in_cells: u64,
    /// Fraction of unseen cells called occupied.
    pub unseen_occupied: f64,
}

impl From<&RecordedScore> for Figures {
    fn from(s: &RecordedScore) -> Self {
        Self {
            blind_f1: s.blind().f1(),
            moved_in_recall: s.moved_in.recall(),
            moved_in_cells: s.moved_in.tp + s.moved_in.fn_,
            unseen_occupied: s.unseen.rate(),
        }
    }
}

/// Why a candidate was not published: every test it failed, with figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    pub reasons: Vec<String>,
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.reasons.join("; "))
    }
}

/// The rule: `Ok` if `candidate` may replace `incumbent`.
pub fn judge(
    config: &GateConfig,
    candidate: &Figures,
    incumbent: &Figures,
) -> Result<(), Rejection> {
    let mut reasons = Vec::new();
    let f1_floor = incumbent.blind_f1 - config.f1_tolerance;
    if candidate.blind_f1 < f1_floor {
        reasons.push(format!(
            "blind F1 {:.3} < incumbent {:.3} - {}",
            candidate.blind_f1, incumbent.blind_f1, config.f1_tolerance
        ));
    }
    if candidate.moved_in_cells >= MIN_MOVED_IN_CELLS
        && candidate.moved_in_recall < incumbent.moved_in_recall - config.moved_in_tolerance
    {
        reasons.push(format!(
            "moved-in recall {:.3} < incumbent {:.3} - {}",
            candidate.moved_in_recall, incumbent.moved_in_recall, config.moved_in_tolerance
        ));
    }
    let ceiling = config
        .max_occupied
        .max(OCCUPIED_FACTOR * incumbent.unseen_occupied);
    if candidate.unseen_occupied > ceiling {
        reasons.push(format!(
            "it calls {:.1}% of unseen cells occupied > max({:.1}%, {OCCUPIED_FACTOR} x incumbent {:.1}%)",
            100.0 * candidate.unseen_occupied,
            100.0 * config.max_occupied,
            100.0 * incumbent.unseen_occupied
        ));
    }
    if reasons.is_empty() {
        Ok(())
    } else {
        Err(Rejection { reasons })
    }
}

/// Held-back frames to score on: `frames[piece]` for each piece is one
/// sequence (a piece ends where the stream broke: a reset, an episode
/// change, lost scans), each scored from a reset predictor.
#[derive(Debug)]
pub struct HeldBack {
    pub frames: Vec<Observation>,
    /// Each frame's scan pose (as long as `frames`; `None`: not moving).
    pub poses: Vec<Option<OdometryPose>>,
    pub pieces: Vec<Range<usize>>,
    /// Changes whenever the frames do, so that the incumbent's score on
    /// unchanged frames (a recording's span) is computed once.
    pub generation: u64,
}

impl HeldBack {
    /// Room for `window` frames of `grid`.
    pub fn new(grid: &GridSpec, window: usize) -> Self {
        Self {
            frames: vec![Observation::empty(grid); window],
            poses: vec![None; window],
            pieces: Vec::new(),
            generation: 0,
        }
    }
}

/// The gate of one run: the incumbent and the tallies.
#[derive(Debug)]
pub struct Gate {
    config: GateConfig,
    scorer: Scorer,
    incumbent: ModelPredictor,
    /// The incumbent's figures on the held-back frames of a generation.
    incumbent_figures: Option<(u64, Figures)>,
    /// Candidates rejected so far, and the last one's reason.
    rejected: u64,
    last_reason: Option<String>,
    /// When the last rejection line was logged, and rejections since.
    last_logged: Option<Instant>,
    unlogged: u64,
}

/// A candidate's fate.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    Publish,
    Reject(Rejection),
}

impl Gate {
    /// A gate whose incumbent is `initial` (the weights the filter runs
    /// before this run publishes anything), scoring moving pieces with the
    /// run's `ego` settings.
    pub fn new(
        config: GateConfig,
        initial: &Params,
        grid: &GridSpec,
        ego: EgoConfig,
    ) -> Result<Self> {
        Ok(Self {
            config,
            scorer: Scorer {
                poses: PoseFollower::new(*grid, ego),
                motions: Vec::new(),
                out: Occupancy::zeros(grid),
            },
            incumbent: predictor(initial)?,
            incumbent_figures: None,
            rejected: 0,
            last_reason: None,
            last_logged: None,
            unlogged: 0,
        })
    }

    pub fn config(&self) -> &GateConfig {
        &self.config
    }

    /// Candidates rejected so far.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// The last rejection's reason.
    pub fn last_reason(&self) -> Option<&str> {
        self.last_reason.as_deref()
    }

    /// Scores `candidate` and the incumbent on `held_back` and judges; a
    /// published candidate becomes the incumbent.
    pub fn check(&mut self, candidate: &Params, held_back: &HeldBack) -> Result<Verdict> {
        let mut model = predictor(candidate)?;
        let theirs = Figures::from(&self.scorer.score(&mut model, held_back)?);
        let ours = match self.incumbent_figures {
            Some((generation, figures)) if generation == held_back.generation => figures,
            _ => Figures::from(&self.scorer.score(&mut self.incumbent, held_back)?),
        };
        self.incumbent_figures = Some((held_back.generation, ours));
        match judge(&self.config, &theirs, &ours) {
            Ok(()) => {
                self.incumbent = model;
                self.incumbent_figures = Some((held_back.generation, theirs));
                Ok(Verdict::Publish)
            }
            Err(rejection) => {
                self.rejected += 1;
                self.last_reason = Some(rejection.to_string());
                Ok(Verdict::Reject(rejection))
            }
        }
    }

    /// The line to log for a rejection of the snapshot at `iteration`, if
    /// one is due (the first, then at most one per 10 s).
    pub fn rejection_line(
        &mut self,
        iteration: u64,
        rejection: &Rejection,
        now: Instant,
    ) -> Option<String> {
        if self
            .last_logged
            .is_some_and(|t| now.saturating_duration_since(t) < LOG_EVERY)
        {
            self.unlogged += 1;
            return None;
        }
        self.last_logged = Some(now);
        let more = match std::mem::take(&mut self.unlogged) {
            0 => String::new(),
            n => format!(" ({n} more rejected since the last such line)"),
        };
        Some(format!(
            "snapshot at iteration {iteration} not published since {rejection}{more}"
        ))
    }
}

/// Scores networks on held-back frames as the filter would run them.
#[derive(Debug)]
struct Scorer {
    /// The run's pose rule, which turns held-back poses into motions.
    poses: PoseFollower,
    /// One piece's motions (reused).
    motions: Vec<StepMotion>,
    out: Occupancy,
}

impl Scorer {
    /// `model`'s score over every piece of `held_back`, pieces merged, each
    /// moved by its poses under the run's pose rule.
    fn score(&mut self, model: &mut ModelPredictor, held_back: &HeldBack) -> Result<RecordedScore> {
        let mut total = RecordedScore::new(FrameSchedule::OFFICIAL.blanked());
        for piece in &held_back.pieces {
            let poses = &held_back.poses[piece.clone()];
            self.motions.clear();
            self.motions.resize(poses.len(), StepMotion::Still);
            self.poses.sequence(poses, &mut self.motions);
            let score = score_recorded_moving(
                model,
                &held_back.frames[piece.clone()],
                &self.motions,
                FrameSchedule::OFFICIAL,
                &mut self.out,
            )
            .context("Unable to score a snapshot on the held-back frames")?;
            total.merge(&score);
        }
        Ok(total)
    }
}

fn predictor(params: &Params) -> Result<ModelPredictor> {
    ModelPredictor::new(params).context("Unable to build the network of a snapshot for the gate")
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONFIG: GateConfig = GateConfig {
        window: 200,
        f1_tolerance: 0.02,
        moved_in_tolerance: 0.05,
        max_occupied: 0.05,
    };

    fn figures(blind_f1: f64, moved_in_recall: f64, unseen_occupied: f64) -> Figures {
        Figures {
            blind_f1,
            moved_in_recall,
            moved_in_cells: MIN_MOVED_IN_CELLS,
            unseen_occupied,
        }
    }

    #[test]
    fn a_candidate_within_every_tolerance_is_published() {
        let incumbent = figures(0.70, 0.40, 0.01);
        // Better, equal, and worse by less than each tolerance.
        for candidate in [
            figures(0.75, 0.50, 0.0),
            incumbent,
            figures(0.685, 0.36, 0.04),
        ] {
            assert_eq!(
                judge(&CONFIG, &candidate, &incumbent),
                Ok(()),
                "{candidate:?}"
            );
        }
    }

    #[test]
    fn a_blind_f1_drop_beyond_the_tolerance_is_rejected_with_its_figures() {
        let e = judge(
            &CONFIG,
            &figures(0.61, 0.40, 0.01),
            &figures(0.70, 0.40, 0.01),
        )
        .unwrap_err();
        assert_eq!(e.reasons, vec!["blind F1 0.610 < incumbent 0.700 - 0.02"]);
    }

    #[test]
    fn a_moved_in_recall_drop_beyond_its_tolerance_is_rejected() {
        let e = judge(
            &CONFIG,
            &figures(0.70, 0.30, 0.01),
            &figures(0.70, 0.40, 0.01),
        )
        .unwrap_err();
        assert_eq!(
            e.reasons,
            vec!["moved-in recall 0.300 < incumbent 0.400 - 0.05"]
        );
        // Over too few moved-in cells the recall is not judged.
        let few = |recall| Figures {
            moved_in_cells: MIN_MOVED_IN_CELLS - 1,
            ..figures(0.70, recall, 0.01)
        };
        assert_eq!(judge(&CONFIG, &few(0.0), &few(0.40)), Ok(()));
    }

    #[test]
    fn calling_the_unseen_occupied_is_bounded_by_the_larger_of_the_floor_and_the_factor() {
        let low = figures(0.70, 0.40, 0.01);
        // Under the 5% floor: allowed although 5x the incumbent's 1%.
        assert_eq!(judge(&CONFIG, &figures(0.70, 0.40, 0.05), &low), Ok(()));
        // The case: 13% when the incumbent called 1% occupied, while
        // blind F1 and moved-in recall rose.
        let e = judge(&CONFIG, &figures(0.80, 0.90, 0.13), &low).unwrap_err();
        assert_eq!(
            e.reasons,
            vec!["it calls 13.0% of unseen cells occupied > max(5.0%, 3 x incumbent 1.0%)"]
        );
        // An incumbent at 10%: up to 30% is allowed, not more.
        let high = figures(0.70, 0.40, 0.10);
        assert_eq!(judge(&CONFIG, &figures(0.70, 0.40, 0.30), &high), Ok(()));
        assert!(judge(&CONFIG, &figures(0.70, 0.40, 0.31), &high).is_err());
    }

    #[test]
    fn every_failed_test_is_named() {
        let e = judge(&CONFIG, &figures(0.1, 0.0, 0.9), &figures(0.70, 0.40, 0.01)).unwrap_err();
        assert_eq!(e.reasons.len(), 3, "{e}");
        assert_eq!(e.to_string().matches("; ").count(), 2);
    }

    #[test]
    fn rejection_lines_come_at_most_once_per_interval_and_count_the_rest() {
        let grid = GridSpec {
            width: 4,
            height: 4,
            robot_row: 3,
            robot_col: 2,
            ..GridSpec::default()
        };
        let mut gate =
            Gate::new(CONFIG, &Params::init(&grid, 0), &grid, EgoConfig::default()).unwrap();
        let why = Rejection {
            reasons: vec!["blind F1 0.610 < incumbent 0.700 - 0.02".into()],
        };
        let t0 = Instant::now();
        assert_eq!(
            gate.rejection_line(20, &why, t0).as_deref(),
            Some(
                "snapshot at iteration 20 not published since blind F1 0.610 < incumbent 0.700 - 0.02"
            )
        );
        assert_eq!(
            gate.rejection_line(40, &why, t0 + Duration::from_secs(1)),
            None
        );
        assert_eq!(
            gate.rejection_line(60, &why, t0 + Duration::from_secs(2)),
            None
        );
        let line = gate.rejection_line(80, &why, t0 + LOG_EVERY).unwrap();
        assert!(
            line.starts_with("snapshot at iteration 80 not published"),
            "{line}"
        );
        assert!(
            line.ends_with("(2 more rejected since the last such line)"),
            "{line}"
        );
    }

    /// The 8×8 grid of the scoring tests, the robot at its bottom edge.
    fn grid8() -> GridSpec {
        GridSpec {
            width: 8,
            height: 8,
            robot_row: 7,
            robot_col: 4,
            ..GridSpec::default()
        }
    }

    /// Frames of a 8x8 grid: the robot sees the bottom half, a wall across
    /// row 4 occupied, the rest of the seen half free.
    fn held_back(grid: &GridSpec, frames: usize) -> HeldBack {
        let mut h = HeldBack::new(grid, frames);
        for frame in &mut h.frames {
            let (w, cells) = (grid.width, grid.cells());
            let data = frame.as_slice_mut();
            for c in cells / 2..cells {
                data[c] = 1.0;
                data[cells + c] = f32::from(u8::from(c / w == 4));
            }
        }
        h.pieces = vec![0..frames / 2, frames / 2..frames];
        h
    }

    #[test]
    fn a_network_that_calls_everything_occupied_is_kept_from_the_filter() {
        let grid = grid8();
        // A decoder bias of -50 makes p ≈ 0 in every cell: blind F1 0.
        let mut initial = Params::init(&grid, 1);
        initial.decoder_bias.fill(-50.0);
        let mut gate = Gate::new(CONFIG, &initial, &grid, EgoConfig::default()).unwrap();
        let h = held_back(&grid, 80);
        // The same weights pass.
        assert_eq!(gate.check(&initial, &h).unwrap(), Verdict::Publish);
        // +50 makes p ≈ 1 everywhere: the wall is found (blind F1 up) and
        // every unseen cell called occupied.
        let mut bad = initial.clone();
        bad.decoder_bias.fill(50.0);
        let Verdict::Reject(why) = gate.check(&bad, &h).unwrap() else {
            panic!("an all-occupied network was published");
        };
        assert_eq!(why.reasons.len(), 1, "{why}");
        assert!(
            why.reasons[0].starts_with("it calls 100.0% of unseen cells occupied"),
            "{why}"
        );
        assert_eq!(gate.rejected(), 1);
        assert_eq!(gate.last_reason(), Some(why.to_string().as_str()));
        // The incumbent is still the initial weights: they pass again.
        assert_eq!(gate.check(&initial, &h).unwrap(), Verdict::Publish);
    }

    #[test]
    fn moving_held_back_frames_are_scored_with_the_runs_pose_rule() {
        let grid = grid8();
        let (w, cells) = (grid.width, grid.cells());
        // The scanner drives 0.3 m a frame and sees every cell; a wall
        // crosses its view at a row that changes every frame, so cells
        // the last shown scan saw free fill up while the input is blank.
        let mut h = HeldBack::new(&grid, 80);
        for (t, (frame, pose)) in h.frames.iter_mut().zip(&mut h.poses).enumerate() {
            let data = frame.as_slice_mut();
            for c in 0..cells {
                data[c] = 1.0;
                data[cells + c] = f32::from(u8::from(c / w == 1 + t % 6));
            }
            *pose = Some(OdometryPose {
                x: 0.3 * t as f64,
                y: 0.0,
                yaw: 0.0,
            });
        }
        h.pieces = vec![0..40, 40..80];
        let initial = Params::init(&grid, 1);
        let incumbent_figures = |ego: EgoConfig| {
            let mut gate = Gate::new(CONFIG, &initial, &grid, ego).unwrap();
            assert_eq!(gate.check(&initial, &h).unwrap(), Verdict::Publish);
            gate.incumbent_figures.unwrap().1
        };
        // Compensated: each piece as `eval --recording` scores a moving
        // scanner (no moved-in cells are counted while it moves).
        let mut expected = RecordedScore::new(FrameSchedule::OFFICIAL.blanked());
        let mut model = ModelPredictor::new(&initial).unwrap();
        let mut out = Occupancy::zeros(&grid);
        for piece in &h.pieces {
            let motions = network::score::recorded::motions(&grid, &h.poses[piece.clone()]);
            assert!(
                motions[1..]
                    .iter()
                    .all(|m| matches!(m, StepMotion::Moved(_)))
            );
            let score = score_recorded_moving(
                &mut model,
                &h.frames[piece.clone()],
                &motions,
                FrameSchedule::OFFICIAL,
                &mut out,
            )
            .unwrap();
            expected.merge(&score);
        }
        let on = incumbent_figures(EgoConfig::default());
        assert_eq!(on, Figures::from(&expected));
        assert_eq!(on.moved_in_cells, 0);
        // With --ego-motion off the same frames are a scanner standing
        // still, whose moved-in cells count.
        let off = incumbent_figures(EgoConfig {
            enabled: false,
            ..EgoConfig::default()
        });
        assert!(off.moved_in_cells > 0, "{off:?}");
    }
}
