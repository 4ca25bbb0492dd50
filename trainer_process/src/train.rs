//! One training iteration: draw the dropout of every sequence of a batch,
//! run each forward and backward through time, and take one optimiser step
//! on the gradient of the batch's mean loss.

use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use common::net::backward::BackwardOptions;
use common::net::backward::fast::{SequenceError, SequenceWorkspace};
use common::net::kernels::KernelPath;
use common::net::loss::StepTarget;
use common::net::model::Params;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use thiserror::Error;

use crate::dropout::{DropoutConfigError, DropoutMasks, DropoutSchedule};
use crate::optim::{Optimiser, OptimiserConfig, OptimiserError, global_norm};
use crate::schedule::LrSchedule;

/// One training sequence: the raw (un-dropped) observations `x_1..x_T` and,
/// for supervised training, the ground-truth occupancy of every step.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    pub observations: Vec<Observation>,
    pub truth: Option<Vec<Occupancy>>,
}

/// What `p_t` is trained to match.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Supervision {
    /// The paper's method: the un-dropped occupied channel, weighted by the
    /// un-dropped visible channel.
    Unsupervised,
    /// The ground-truth occupancy ([`Sequence::truth`]), every cell weighs 1.
    Supervised,
}

/// Everything that decides how the trainer learns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainerConfig {
    pub optimiser: OptimiserConfig,
    /// Global gradient-norm bound, if any.
    pub clip_norm: Option<f32>,
    /// Decoupled weight decay λ on the convolution weights (0 = none).
    pub weight_decay: f32,
    /// The learning rate by iteration; `None` keeps the optimiser's own.
    pub lr_schedule: Option<LrSchedule>,
    pub dropout: DropoutSchedule,
    pub supervision: Supervision,
    pub backward: BackwardOptions,
    /// Longest sequence a batch may contain (sizes the activation store).
    pub max_sequence_len: usize,
    /// Seed of the dropout RNG.
    pub seed: u64,
    /// Kernels to run.
    pub path: KernelPath,
}

impl TrainerConfig {
    /// The official code's setup: Adagrad 0.01, 10/10 frame dropout,
    /// unsupervised, `b_0` learned, sequences up to 100 steps, fastest path.
    pub fn official(seed: u64) -> Self {
        Self {
            optimiser: OptimiserConfig::OFFICIAL_ADAGRAD,
            clip_norm: None,
            weight_decay: 0.0,
            lr_schedule: None,
            dropout: DropoutSchedule::OFFICIAL,
            supervision: Supervision::Unsupervised,
            backward: BackwardOptions::default(),
            max_sequence_len: 100,
            seed,
            path: KernelPath::detect(),
        }
    }
}

/// Why the trainer could not be built or could not run an iteration.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TrainerError {
    #[error(transparent)]
    Sequence(#[from] SequenceError),
    #[error(transparent)]
    Optimiser(#[from] OptimiserError),
    #[error(transparent)]
    Dropout(#[from] DropoutConfigError),
    /// A batch without sequences.
    #[error("Unable to train on an empty batch")]
    EmptyBatch,
    /// The batch's loss or gradient is NaN or infinite (e.g. a corrupt
    /// observation); the parameters were left unchanged.
    #[error(
        "Unable to update the parameters since the loss ({loss}) or the gradient norm ({grad_norm}) is not finite"
    )]
    NonFinite { loss: f32, grad_norm: f64 },
    /// Supervised training on a sequence without (enough) ground truth.
    #[error(
        "Unable to train supervised on sequence {index} since it has {found} truth grids for {steps} steps"
    )]
    MissingTruth {
        index: usize,
        steps: usize,
        found: usize,
    },
}

/// What one iteration did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterationStats {
    /// The batch's mean sequence loss before the update.
    pub loss: f32,
    /// The gradient's global L2 norm before clipping.
    pub grad_norm: f32,
}

/// The parameters, the optimiser and every buffer an iteration needs.
#[derive(Debug, Clone)]
pub struct Trainer {
    params: Params,
    optimiser: Optimiser,
    workspace: SequenceWorkspace,
    gradient: Params,
    masks: DropoutMasks,
    /// The dropped-out inputs of the current sequence.
    inputs: Vec<Observation>,
    rng: Pcg64Mcg,
    config: TrainerConfig,
    iterations: u64,
}

impl Trainer {
    /// A trainer starting from `params` (their grid is the training grid)
    /// with a fresh optimiser.
    pub fn new(params: Params, config: TrainerConfig) -> Result<Self, TrainerError> {
        let optimiser = Optimiser::new(config.optimiser, config.clip_norm, &params)?
            .with_weight_decay(config.weight_decay)?;
        Self::resume(params, optimiser, 0, config)
    }

    /// A trainer continuing from a checkpoint: `params`, the optimiser with
    /// its state (see [`Optimiser::restore`]) and the iterations done. The
    /// optimiser's own hyperparameters, clipping bound and weight decay are
    /// used, not `config.optimiser`/`config.clip_norm`/`config.weight_decay`. Dropout is drawn from a fresh
    /// RNG seeded with `config.seed`: resume with another seed to avoid
    /// replaying the masks of the first run.
    pub fn resume(
        params: Params,
        optimiser: Optimiser,
        iterations: u64,
        config: TrainerConfig,
    ) -> Result<Self, TrainerError> {
        config.dropout.validate()?;
        let optimiser = Optimiser::restore(
            *optimiser.config(),
            optimiser.clip_norm(),
            optimiser.steps(),
            optimiser.slots().to_vec(),
            &params,
        )?
        .with_weight_decay(optimiser.weight_decay())?;
        let workspace = SequenceWorkspace::new(
            &params,
            config.path,
            config.max_sequence_len,
            config.backward,
        )?;
        let (height, width) = params.grid_size();
        let grid = GridSpec {
            width,
            height,
            ..GridSpec::default()
        };
        let mut gradient = params.clone();
        for t in gradient.tensors_mut() {
            t.fill(0.0);
        }
        Ok(Self {
            optimiser,
            workspace,
            gradient,
            masks: DropoutMasks::new(height, width),
            inputs: (0..config.max_sequence_len)
                .map(|_| Observation::empty(&grid))
                .collect(),
            rng: Pcg64Mcg::seed_from_u64(config.seed),
            params,
            config,
            iterations,
        })
    }

    /// Restarts the dropout RNG from `seed`. Reseeding before every
    /// iteration from (run seed, iteration) makes each iteration's draws
    /// independent of the ones before, so a resumed run continues exactly.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = Pcg64Mcg::seed_from_u64(seed);
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    pub fn optimiser(&self) -> &Optimiser {
        &self.optimiser
    }

    pub fn config(&self) -> &TrainerConfig {
        &self.config
    }

    /// Iterations done.
    pub fn iterations(&self) -> u64 {
        self.iterations
    }

    /// The gradient of the last [`Trainer::batch_gradient`] (clipped, if
    /// the last call was [`Trainer::train_iteration`] with clipping).
    pub fn gradient(&self) -> &Params {
        &self.gradient
    }

    /// The kernel path the trainer runs.
    pub fn path(&self) -> KernelPath {
        self.workspace.path()
    }

    /// Bytes of activations stored per sequence step.
    pub fn stored_bytes_per_step(&self) -> usize {
        self.workspace.stored_bytes_per_step()
    }

    /// The gradient of the batch's mean sequence loss at the current
    /// parameters, into [`Trainer::gradient`]; returns that mean loss. Each
    /// sequence gets a fresh dropout draw from the trainer's RNG. The
    /// sequences run one after another through one workspace, so memory does
    /// not grow with the batch.
    pub fn batch_gradient(&mut self, batch: &[Sequence]) -> Result<f32, TrainerError> {
        if batch.is_empty() {
            return Err(TrainerError::EmptyBatch);
        }
        let (height, width) = self.params.grid_size();
        let mut loss = 0.0f32;
        for (index, sequence) in batch.iter().enumerate() {
            let raw = &sequence.observations;
            let steps = raw.len();
            if steps > self.inputs.len() {
                return Err(SequenceError::TooLong {
                    steps,
                    capacity: self.inputs.len(),
                }
                .into());
            }
            let truth = match self.config.supervision {
                Supervision::Unsupervised => None,
                Supervision::Supervised => match &sequence.truth {
                    Some(t) if t.len() >= steps => Some(t.as_slice()),
                    other => {
                        return Err(TrainerError::MissingTruth {
                            index,
                            steps,
                            found: other.as_ref().map_or(0, Vec::len),
                        });
                    }
                },
            };
            self.masks.draw(&self.config.dropout, steps, &mut self.rng);
            for (t, x) in raw.iter().enumerate() {
                if (x.height(), x.width()) != (height, width) {
                    return Err(SequenceError::Grid {
                        step: t,
                        what: "observation",
                        found: x.height() * x.width(),
                        expected: height * width,
                    }
                    .into());
                }
                self.masks.apply(t, x, &mut self.inputs[t]);
            }
            let scale = 1.0 / (batch.len() * steps * height * width) as f32;
            loss += match truth {
                None => self.workspace.accumulate(
                    &self.inputs[..steps],
                    |t| StepTarget::unsupervised(&raw[t]),
                    scale,
                )?,
                Some(truth) => self.workspace.accumulate(
                    &self.inputs[..steps],
                    |t| StepTarget::supervised(&truth[t]),
                    scale,
                )?,
            };
        }
        self.workspace.take_gradient(&mut self.gradient);
        Ok(loss)
    }

    /// The learning rate of the next update.
    pub fn learning_rate(&self) -> f32 {
        self.config
            .lr_schedule
            .map_or(self.optimiser.config().learning_rate(), |s| {
                s.at(self.iterations)
            })
    }

    /// One iteration: [`Trainer::batch_gradient`], then one optimiser step
    /// (at the scheduled learning rate, if [`TrainerConfig::lr_schedule`] is set)
    /// — unless the loss or gradient is not finite, in which case the
    /// parameters and the optimiser state stay as they were. Allocation-free
    /// after the first call.
    pub fn train_iteration(&mut self, batch: &[Sequence]) -> Result<IterationStats, TrainerError> {
        let loss = self.batch_gradient(batch)?;
        let norm = global_norm(&self.gradient);
        if !loss.is_finite() || !norm.is_finite() {
            return Err(TrainerError::NonFinite {
                loss,
                grad_norm: norm,
            });
        }
        if let Some(schedule) = &self.config.lr_schedule {
            self.optimiser
                .set_learning_rate(schedule.at(self.iterations));
        }
        let grad_norm = self.optimiser.step(&mut self.params, &mut self.gradient);
        self.workspace.set_params(&self.params)?;
        self.iterations += 1;
        Ok(IterationStats {
            loss,
            grad_norm: grad_norm as f32,
        })
    }
}
