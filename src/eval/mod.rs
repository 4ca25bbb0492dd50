//! Evaluation of a weight file against ground truth on held-out simulator
//! sequences, beside two baselines (docs/ARCHITECTURE.md#quality-baselines-and-targets).
//!
//! # Protocol
//!
//! Each seed of [`EvalConfig::seeds`] (all at or above
//! [`EVAL_SEED_BASE`]; training uses seeds below 10,000) gives one sequence of
//! `steps` simulator steps ([`Episode::simulate`]). Every predictor — the
//! network ([`ModelPredictor`]), [`ObservationOnly`] and [`LastSeen`] — is
//! reset at the start of the sequence and fed step `t`'s observation if the
//! [`FrameSchedule`] shows frame `t` (official: frames 0–9 of every 20
//! shown, 10–19 blanked), else an all-unobserved grid. Steps `t < warmup`
//! are run but not scored. A cell counts as predicted occupied when
//! `p ≥ 0.5`; the truth is the simulator's raster (a cell is occupied iff its
//! centre lies inside an object).
//!
//! # Figures (per predictor)
//!
//! * **`bce`** — mean per-cell binary cross-entropy against the truth over
//!   every cell of every scored frame, shown or blanked (`p` clamped to
//!   `[1e-7, 1 − 1e-7]`, so a confidently wrong 0/1 baseline cell costs ≈ 16.1).
//! * **`visible`** — scored *shown* frames, the cells the scanner sees at
//!   that step (visible channel 1): precision, recall, F1, counts, BCE.
//! * **`occluded`** — scored shown frames, every other cell (not seen at that
//!   step, whether occupied or not in truth).
//! * **`blind`** — scored *blanked* frames, every cell; **`blind_f1_by_k`**
//!   splits them by `k = 1..=blanked`, the number of steps since the last
//!   shown frame (index `k − 1`), and **`blind_by_k`** gives the same frames'
//!   precision, recall, counts and BCE (where tracking loses: spread or lag
//!   shows as precision, lost objects as recall).
//! * **`horizon_f1`** — from the state after each scored shown frame `t`, the
//!   output after `n` further empty frames against the truth of step `t + n`,
//!   every cell, `n = 0..=horizon` (index `n`; `n = 0` is the output at `t`
//!   itself). Pairs with `t + n` past the end of the sequence are skipped.
//!   Blind step `k` of a dropout is horizon `k` from the dropout's last
//!   shown frame, so the two agree where they overlap.
//! * **`hidden_object_recall`** — over scored shown frames: an object is
//!   *fully hidden* at a step if it has at least one truth cell on the grid
//!   and the scanner sees none of them; it is *recalled* if at least half of
//!   its truth cells (`2·hits ≥ cells`) are predicted occupied. The figure is
//!   recalled / fully hidden object-steps (0 if there are none).
//!
//! Ratios with a zero denominator are 0 ([`metrics`]); the counts are
//! reported beside them.
//!
//! # Cost
//!
//! A sequence costs `steps` network steps plus, for each scored shown frame,
//! one forecast of `horizon` tracker+decoder passes run from a copy of the
//! belief ([`Predictor::forecast`]), i.e. about `steps · (1 + horizon/2)`
//! passes under the 10/10 schedule. Sequences are independent and can run on
//! several threads ([`EvalConfig::jobs`]); their scores are merged in seed
//! order, so the result does not depend on the number of threads.

pub mod cli;
pub mod episode;
pub mod plot;
pub mod recorded;
pub mod report;
pub mod run_args;
pub mod score;
pub mod validate;
pub mod validate_recorded;

// The scoring pieces the trainer's snapshot gate shares live in the network
// crate, below both (docs/ARCHITECTURE.md#crates); their paths here stay.
pub use network::score::{baselines, metrics, predictor, schedule};

use std::ops::Range;
use std::path::Path;

use network::forward::{NetworkError, ShapeError};
use network::model::Params;
use simulator::{EVAL_SEED_BASE, RobotMotion, SimConfig};
use thiserror::Error;

use network::weight_file::WeightFileError;

use crate::weights_source::{self, WeightsSource};

pub use baselines::{LastSeen, ObservationOnly};
pub use episode::{Episode, EpisodeError, Frame};
pub use predictor::{ModelPredictor, Predictor, Uncompensated};
pub use schedule::FrameSchedule;
pub use score::{Protocol, Scores, Scratch, score_episode};

/// The default held-out seeds: 32 sequences from [`EVAL_SEED_BASE`].
pub const DEFAULT_SEEDS: Range<u64> = EVAL_SEED_BASE..EVAL_SEED_BASE + 32;

/// What to evaluate on.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalConfig {
    /// The scenario (its grid must be the weights' grid).
    pub sim: SimConfig,
    /// One sequence per seed; every seed ≥ [`EVAL_SEED_BASE`].
    pub seeds: Range<u64>,
    /// Steps per sequence.
    pub steps: usize,
    pub protocol: Protocol,
    /// Threads to spread the sequences over (≥ 1).
    pub jobs: usize,
}

impl Default for EvalConfig {
    /// The paper's scenario, [`DEFAULT_SEEDS`], 200 steps, [`Protocol::default`], one thread.
    fn default() -> Self {
        Self {
            sim: SimConfig::default(),
            seeds: DEFAULT_SEEDS,
            steps: 200,
            protocol: Protocol::default(),
            jobs: 1,
        }
    }
}

/// Why an evaluation cannot run.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EvalError {
    /// The seed range is empty.
    #[error("Unable to evaluate on the seeds {start}..{end} since the range is empty")]
    NoSeeds { start: u64, end: u64 },
    /// A seed lies in the range training draws from.
    #[error(
        "Unable to evaluate on seed {0} since seeds below {EVAL_SEED_BASE} are reserved for training; held-out seeds start at {EVAL_SEED_BASE}"
    )]
    TrainingSeed(u64),
    /// No step would be scored.
    #[error(
        "Unable to score anything since the {steps} steps of a sequence do not outlast the {warmup} warm-up steps"
    )]
    NothingScored { steps: usize, warmup: usize },
    /// `jobs` is 0.
    #[error("Unable to evaluate on 0 threads")]
    NoThreads,
    /// The weights are for another grid than the scenario's.
    #[error(
        "Unable to evaluate weights for a {weights_w}x{weights_h} grid on the scenario's {width}x{height} grid"
    )]
    GridMismatch {
        weights_w: usize,
        weights_h: usize,
        width: usize,
        height: usize,
    },
    /// The parameters do not make a network.
    #[error(transparent)]
    Params(#[from] NetworkError),
    /// A sequence cannot be generated.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// A predictor refused a grid (a bug: every buffer is made for the scenario's grid).
    #[error(transparent)]
    Shape(#[from] ShapeError),
}

/// The scores of the three predictors on the same data.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalReport {
    pub model: Scores,
    pub observation_only: Scores,
    pub last_seen: Scores,
    /// On a moving robot (`--robot-motion drive`): the same weights with the
    /// ego-motion compensation off, beside `model` (compensated; the last
    /// seen memory is moved by the same poses).
    pub model_uncompensated: Option<Scores>,
    /// Sequences evaluated.
    pub sequences: usize,
}

impl EvalReport {
    /// The predictors by their JSON key, in report order.
    pub fn systems(&self) -> Vec<(&'static str, &Scores)> {
        let mut systems = vec![
            ("model", &self.model),
            ("observation_only", &self.observation_only),
            ("last_seen", &self.last_seen),
        ];
        if let Some(s) = &self.model_uncompensated {
            systems.insert(1, ("model_no_ego_motion", s));
        }
        systems
    }
}

impl EvalConfig {
    /// Checks everything [`evaluate`] relies on except the weights.
    pub fn validate(&self) -> Result<(), EvalError> {
        if self.seeds.is_empty() {
            return Err(EvalError::NoSeeds {
                start: self.seeds.start,
                end: self.seeds.end,
            });
        }
        if self.seeds.start < EVAL_SEED_BASE {
            return Err(EvalError::TrainingSeed(self.seeds.start));
        }
        if self.steps <= self.protocol.warmup {
            return Err(EvalError::NothingScored {
                steps: self.steps,
                warmup: self.protocol.warmup,
            });
        }
        if self.jobs == 0 {
            return Err(EvalError::NoThreads);
        }
        self.sim.validate().map_err(EpisodeError::from)?;
        Ok(())
    }
}

/// Why [`evaluate_weights`] failed.
#[derive(Debug, Error)]
pub enum EvalWeightsError {
    /// The weight file cannot be loaded.
    #[error(transparent)]
    Load(#[from] WeightFileError),
    /// The evaluation cannot run.
    #[error(transparent)]
    Eval(#[from] EvalError),
}

/// Loads a weight file (`None`: the shipped default weights) and evaluates
/// it in-process on `config`, run on the weights' own grid (`config.sim.grid`
/// is replaced by it). What a test of the shipped weights needs:
///
/// ```no_run
/// use deeptrack::eval::{EvalConfig, evaluate_weights};
/// let (report, _) = evaluate_weights(None, &EvalConfig::default()).unwrap();
/// assert!(report.model.occluded.f1() > report.last_seen.occluded.f1());
/// ```
pub fn evaluate_weights(
    path: Option<&Path>,
    config: &EvalConfig,
) -> Result<(EvalReport, WeightsSource), EvalWeightsError> {
    let (params, source) = weights_source::load(path)?;
    let config = EvalConfig {
        sim: SimConfig {
            grid: source.meta.grid,
            ..config.sim.clone()
        },
        ..config.clone()
    };
    Ok((evaluate(&config, &params)?, source))
}

/// Evaluates `params` and both baselines on every seed of `config`.
pub fn evaluate(config: &EvalConfig, params: &Params) -> Result<EvalReport, EvalError> {
    config.validate()?;
    let grid = config.sim.grid;
    let (h, w) = params.grid_size();
    if (h, w) != (grid.height, grid.width) {
        return Err(EvalError::GridMismatch {
            weights_w: w,
            weights_h: h,
            width: grid.width,
            height: grid.height,
        });
    }
    let model = ModelPredictor::new(params)?;
    let sequences = usize::try_from(config.seeds.end - config.seeds.start).unwrap_or(usize::MAX);
    let jobs = config.jobs.min(sequences);
    // Worker `j` takes sequences j, j + jobs, …; results come back per
    // sequence and are merged in seed order.
    let per_worker: Vec<Result<Vec<SequenceScores>, EvalError>> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..jobs)
            .map(|j| {
                let model = model.clone();
                s.spawn(move || evaluate_share(config, model, sequences, j, jobs))
            })
            .collect();
        workers
            .into_iter()
            .map(|w| {
                w.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
            .collect()
    });
    let mut results = Vec::with_capacity(sequences);
    for worker in per_worker {
        results.extend(worker?);
    }
    results.sort_by_key(|(i, _)| *i);
    let mut totals: [Scores; 4] = std::array::from_fn(|_| Scores::new(&config.protocol));
    for (_, scores) in &results {
        for (total, s) in totals.iter_mut().zip(scores) {
            total.merge(s);
        }
    }
    let [model, observation_only, last_seen, uncompensated] = totals;
    Ok(EvalReport {
        model,
        observation_only,
        last_seen,
        model_uncompensated: matches!(config.sim.robot, RobotMotion::Drive(_))
            .then_some(uncompensated),
        sequences,
    })
}

/// The index of a sequence and the scores of model, observation only, last
/// seen and — on a moving robot — the model without ego-motion on it.
type SequenceScores = (usize, Vec<Scores>);

/// One worker's share: sequences `first, first + stride, …` of `count`
/// (sequence `i` is seed `seeds.start + i`).
fn evaluate_share(
    config: &EvalConfig,
    mut model: ModelPredictor,
    count: usize,
    first: usize,
    stride: usize,
) -> Result<Vec<SequenceScores>, EvalError> {
    let grid = config.sim.grid;
    let protocol = &config.protocol;
    let mut observation_only = ObservationOnly;
    let mut last_seen = LastSeen::new(&grid);
    let mut scratch = Scratch::new(&grid, protocol);
    let mut out = Vec::new();
    for i in (first..count).step_by(stride) {
        let episode = Episode::simulate(&config.sim, config.seeds.start + i as u64, config.steps)?;
        let mut scores: Vec<Scores> = (0..4).map(|_| Scores::new(protocol)).collect();
        let predictors: [&mut dyn Predictor; 3] =
            [&mut model, &mut observation_only, &mut last_seen];
        for (predictor, s) in predictors.into_iter().zip(&mut scores) {
            score_episode(&episode, protocol, predictor, &mut scratch, s)?;
        }
        if matches!(config.sim.robot, RobotMotion::Drive(_)) {
            let mut uncompensated = Uncompensated(&mut model);
            score_episode(
                &episode,
                protocol,
                &mut uncompensated,
                &mut scratch,
                &mut scores[3],
            )?;
        }
        out.push((i, scores));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;

    fn small() -> EvalConfig {
        EvalConfig {
            seeds: EVAL_SEED_BASE..EVAL_SEED_BASE + 3,
            steps: 45,
            ..EvalConfig::default()
        }
    }

    #[test]
    fn the_result_does_not_depend_on_the_number_of_threads() {
        let params = Params::init(&GridSpec::default(), 1);
        let one = evaluate(&small(), &params).unwrap();
        let two = evaluate(&EvalConfig { jobs: 2, ..small() }, &params).unwrap();
        assert_eq!(one, two);
        assert_eq!(one.sequences, 3);
        // 25 scored frames per sequence: 20..45 → shown 20–29, 40–44; blanked 30–39.
        assert_eq!(one.model.frames, 75);
        assert_eq!(one.model.blind.cells(), 3 * 10 * 2500);
        assert_eq!(
            one.model.visible.cells() + one.model.occluded.cells(),
            3 * 15 * 2500
        );
        for (_, s) in one.systems() {
            assert_eq!(s.frames, one.model.frames);
            assert_eq!(s.visible.cells(), one.model.visible.cells());
            assert_eq!(s.hidden.hidden, one.model.hidden.hidden);
            assert_eq!(s.horizon[10].cells(), one.model.horizon[10].cells());
        }
        // Observation only never predicts anything unseen.
        let o = &one.observation_only;
        assert_eq!(o.occluded.confusion.tp + o.occluded.confusion.fp, 0);
        assert_eq!(o.blind.confusion.tp + o.blind.confusion.fp, 0);
        assert_eq!(o.hidden.recalled, 0);
        // On visible cells last seen is the current observation.
        assert_eq!(one.last_seen.visible, o.visible);
        assert_eq!(one.last_seen.horizon[0].confusion.tp, {
            let l = &one.last_seen;
            l.visible.confusion.tp + l.occluded.confusion.tp
        });
    }

    #[test]
    fn bad_configurations_are_refused_with_their_reason() {
        let params = Params::init(&GridSpec::default(), 1);
        let cases = [
            (
                EvalConfig {
                    seeds: 5..9,
                    ..small()
                },
                EvalError::TrainingSeed(5),
            ),
            (
                EvalConfig {
                    seeds: EVAL_SEED_BASE..EVAL_SEED_BASE,
                    ..small()
                },
                EvalError::NoSeeds {
                    start: EVAL_SEED_BASE,
                    end: EVAL_SEED_BASE,
                },
            ),
            (
                EvalConfig {
                    steps: 20,
                    ..small()
                },
                EvalError::NothingScored {
                    steps: 20,
                    warmup: 20,
                },
            ),
            (EvalConfig { jobs: 0, ..small() }, EvalError::NoThreads),
        ];
        for (config, expected) in cases {
            assert_eq!(evaluate(&config, &params).unwrap_err(), expected);
        }
        let other = Params::init(
            &GridSpec {
                width: 40,
                ..GridSpec::default()
            },
            1,
        );
        assert!(matches!(
            evaluate(&small(), &other),
            Err(EvalError::GridMismatch { weights_w: 40, .. })
        ));
    }

    #[test]
    fn a_driving_robot_is_scored_with_and_without_its_motion() {
        let grid = GridSpec {
            width: 40,
            height: 40,
            resolution: 0.2,
            robot_row: 20,
            robot_col: 20,
        };
        let mut sim = SimConfig::people_indoor(grid);
        let still = EvalConfig {
            sim: sim.clone(),
            seeds: EVAL_SEED_BASE..EVAL_SEED_BASE + 2,
            steps: 60,
            ..EvalConfig::default()
        };
        sim.robot = RobotMotion::Drive(simulator::DriveConfig::default());
        let driving = EvalConfig {
            sim,
            ..still.clone()
        };
        let params = Params::init(&grid, 9);
        let report = evaluate(&driving, &params).unwrap();
        let uncompensated = report.model_uncompensated.as_ref().expect("a moving robot");
        let names: Vec<&str> = report.systems().iter().map(|(n, _)| *n).collect();
        assert_eq!(
            names,
            [
                "model",
                "model_no_ego_motion",
                "observation_only",
                "last_seen"
            ]
        );
        assert_ne!(uncompensated.all.bce(), report.model.all.bce());
        // Forecasts are not scored on a moving robot.
        assert_eq!(report.model.horizon[1].cells(), 0);
        let report = evaluate(&still, &params).unwrap();
        assert!(report.model_uncompensated.is_none());
        assert!(report.model.horizon[1].cells() > 0);
    }
}
