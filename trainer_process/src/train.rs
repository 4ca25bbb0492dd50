//! One training iteration: draw the dropout of every sequence of a batch,
//! run each forward and backward through time, and take one optimiser step
//! on the gradient of the batch's mean loss.
//!
//! With [`TrainerConfig::threads`] > 1 the sequences of a batch run on that
//! many threads, each with a workspace of its own, in rounds of one
//! sequence per thread; the masks are still drawn in sequence order from the
//! one RNG, and the per-thread gradients are summed in thread order, so a
//! run is deterministic for a given thread count (across thread counts it
//! differs by float rounding only).
//!
//! **A moving scanner.** A sequence may carry each step's sensor pose
//! ([`Sequence::poses`]); with [`TrainerConfig::ego_motion`] on, they become
//! per-step motions by the filter's own rule ([`PoseFollower`]: a step
//! without a pose is not moving, a jump beyond the bounds restarts from
//! `b_0`), and back-propagation through time warps the belief as the filter
//! does ([`SequenceWorkspace::accumulate_moving`]). A sequence starts from
//! `b_0` in its first step's frame, as the filter's stream after a reset.

use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use network::backward::BackwardOptions;
use network::backward::fast::{SequenceError, SequenceWorkspace};
use network::kernels::KernelPath;
use network::loss::{StepTarget, is_loss_weight};
use network::model::Params;
use network::warp::{EgoConfig, OdometryPose, PoseFollower, StepMotion};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use thiserror::Error;

use crate::dropout::{DropoutConfigError, DropoutMasks, DropoutSchedule, FrameMask};
use crate::optim::{Optimizer, OptimizerConfig, OptimizerError, global_norm};
use crate::schedule::LrSchedule;

/// One training sequence: the raw (un-dropped) observations `x_1..x_T` and,
/// for supervised training, the ground-truth occupancy of every step.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    pub observations: Vec<Observation>,
    pub truth: Option<Vec<Occupancy>>,
    /// The unsupervised loss's target of every step when it is decoded from
    /// the same scans by another rule than the input (`--target-occupied
    /// behind`, [`common::scan::ScanDecoder::decode_behind`]); `None`: the
    /// observations themselves, the paper's target.
    pub targets: Option<Vec<Observation>>,
    /// The sensor's odometry pose at each step (`None`: no valid pose, not
    /// moving, as in the filter); empty for a source without poses. Only the
    /// first `observations.len()` are read.
    pub poses: Vec<Option<OdometryPose>>,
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
    pub optimizer: OptimizerConfig,
    /// Global gradient-norm bound, if any.
    pub clip_norm: Option<f32>,
    /// Decoupled weight decay λ on the convolution weights (0 = none).
    pub weight_decay: f32,
    /// The learning rate by iteration; `None` keeps the optimiser's own.
    pub lr_schedule: Option<LrSchedule>,
    pub dropout: DropoutSchedule,
    pub supervision: Supervision,
    /// Weight of occupied targets relative to free ones (1 = the paper's
    /// objective; see [`StepTarget::with_positive_weight`]).
    pub positive_weight: f32,
    /// Gain on the loss of steps whose input was blanked entirely (1 = the
    /// paper's objective; see [`StepTarget::with_gain`]).
    pub blind_weight: f32,
    pub backward: BackwardOptions,
    /// Longest sequence a batch may contain (sizes the activation store).
    pub max_sequence_len: usize,
    /// Seed of the dropout RNG.
    pub seed: u64,
    /// Kernels to run.
    pub path: KernelPath,
    /// Threads that share a batch's sequences (≥ 1; each has its own
    /// workspace of activations).
    pub threads: usize,
    /// Whether the belief follows the poses of [`Sequence::poses`]
    /// (`--ego-motion`), and the jump bounds (`--max-pose-jump*`), as in the
    /// filter.
    pub ego_motion: EgoConfig,
    /// The training grid's full geometry (resolution, robot cell), which
    /// turns poses in metres into cell motions; `None` (tests of stationary
    /// data) refuses sequences with poses while ego-motion is on.
    pub grid: Option<GridSpec>,
}

impl TrainerConfig {
    /// The official code's setup: Adagrad 0.01, 10/10 frame dropout,
    /// unsupervised, `b_0` learned, sequences up to 100 steps, fastest path.
    pub fn official(seed: u64) -> Self {
        Self {
            optimizer: OptimizerConfig::OFFICIAL_ADAGRAD,
            clip_norm: None,
            weight_decay: 0.0,
            lr_schedule: None,
            dropout: DropoutSchedule::OFFICIAL,
            supervision: Supervision::Unsupervised,
            positive_weight: 1.0,
            blind_weight: 1.0,
            backward: BackwardOptions::default(),
            max_sequence_len: 100,
            seed,
            path: KernelPath::detect(),
            threads: 1,
            ego_motion: EgoConfig::default(),
            grid: None,
        }
    }
}

/// Why the trainer could not be built or could not run an iteration.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TrainerError {
    #[error(transparent)]
    Sequence(#[from] SequenceError),
    #[error(transparent)]
    Optimizer(#[from] OptimizerError),
    #[error(transparent)]
    Dropout(#[from] DropoutConfigError),
    /// A batch without sequences.
    #[error("Unable to train on an empty batch")]
    EmptyBatch,
    /// No thread to train on.
    #[error("Unable to train on 0 threads")]
    NoThreads,
    /// A loss weight (`what`) that is zero, negative or not finite.
    #[error("Unable to weigh the loss by {value} ({what}) since it must be positive and finite")]
    BadLossWeight { what: &'static str, value: f32 },
    /// The batch's loss or gradient is NaN or infinite (e.g. a corrupt
    /// observation); the parameters were left unchanged.
    #[error(
        "Unable to update the parameters since the loss ({loss}) or the gradient norm ({grad_norm}) is not finite"
    )]
    NonFinite { loss: f32, grad_norm: f64 },
    /// A sequence with separate loss targets has fewer of them than steps.
    #[error(
        "Unable to train on sequence {index} since it has {found} target grids for {steps} steps"
    )]
    MissingTargets {
        index: usize,
        steps: usize,
        found: usize,
    },
    /// A sequence with poses has fewer of them than steps.
    #[error("Unable to train on sequence {index} since it has {found} poses for {steps} steps")]
    MissingPoses {
        index: usize,
        steps: usize,
        found: usize,
    },
    /// Poses to follow, but no grid geometry to follow them on.
    #[error(
        "Unable to follow the poses of sequence {index} since the trainer was not given the grid's resolution and robot cell"
    )]
    NoGeometry { index: usize },
    /// The grid geometry is not the parameters' grid.
    #[error(
        "Unable to train a {height}x{width} network on a {grid_height}x{grid_width} grid geometry"
    )]
    Geometry {
        height: usize,
        width: usize,
        grid_height: usize,
        grid_width: usize,
    },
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

/// One thread's share of a batch: its workspace (activations and its part
/// of the gradient) and the dropped-out inputs of its current sequence.
#[derive(Debug, Clone)]
struct Worker {
    workspace: SequenceWorkspace,
    inputs: Vec<Observation>,
    /// Per step of the current sequence, the gain on its loss
    /// ([`TrainerConfig::blind_weight`] where the input was blanked, else 1).
    gains: Vec<f32>,
    /// Per step of the current sequence, the belief's motion before it.
    motions: Vec<StepMotion>,
    /// The current sequence follows [`Worker::motions`] (else it is
    /// stationary: no poses, or ego-motion off).
    moving: bool,
}

/// The target of each step of one sequence, borrowed from the batch.
#[derive(Clone, Copy)]
enum Targets<'b> {
    Unsupervised(&'b [Observation]),
    Supervised(&'b [Occupancy]),
}

impl Worker {
    /// Forward and back-propagation of `steps` steps of the worker's inputs
    /// into its gradient; returns the sequence's scaled loss.
    fn accumulate(
        &mut self,
        steps: usize,
        targets: Targets<'_>,
        positive_weight: f32,
        scale: f32,
    ) -> Result<f32, SequenceError> {
        let inputs = &self.inputs[..steps];
        let motions = if self.moving {
            &self.motions[..steps]
        } else {
            &[]
        };
        let gains = &self.gains;
        let target = |t| match targets {
            Targets::Unsupervised(raw) => StepTarget::unsupervised(&raw[t]),
            Targets::Supervised(truth) => StepTarget::supervised(&truth[t]),
        };
        self.workspace.accumulate_moving(
            inputs,
            motions,
            |t| {
                target(t)
                    .with_positive_weight(positive_weight)
                    .with_gain(gains[t])
            },
            scale,
        )
    }
}

/// The parameters, the optimiser and every buffer an iteration needs.
#[derive(Debug, Clone)]
pub struct Trainer {
    params: Params,
    optimizer: Optimizer,
    /// One per thread, [`TrainerConfig::threads`].
    workers: Vec<Worker>,
    gradient: Params,
    /// A worker's gradient on its way into [`Trainer::gradient`].
    partial: Params,
    masks: DropoutMasks,
    rng: Pcg64Mcg,
    /// Turns a sequence's poses into its motions ([`TrainerConfig::grid`]
    /// given).
    poses: Option<PoseFollower>,
    config: TrainerConfig,
    iterations: u64,
}

impl Trainer {
    /// A trainer starting from `params` (their grid is the training grid)
    /// with a fresh optimiser.
    pub fn new(params: Params, config: TrainerConfig) -> Result<Self, TrainerError> {
        let optimizer = Optimizer::new(config.optimizer, config.clip_norm, &params)?
            .with_weight_decay(config.weight_decay)?;
        Self::resume(params, optimizer, 0, config)
    }

    /// A trainer continuing from a checkpoint: `params`, the optimiser with
    /// its state (see [`Optimizer::restore`]) and the iterations done. The
    /// optimiser's own hyperparameters, clipping bound and weight decay are
    /// used, not `config.optimizer`/`config.clip_norm`/`config.weight_decay`. Dropout is drawn from a fresh
    /// RNG seeded with `config.seed`: resume with another seed to avoid
    /// replaying the masks of the first run.
    pub fn resume(
        params: Params,
        optimizer: Optimizer,
        iterations: u64,
        config: TrainerConfig,
    ) -> Result<Self, TrainerError> {
        config.dropout.validate()?;
        if config.threads == 0 {
            return Err(TrainerError::NoThreads);
        }
        for (what, value) in [
            ("positive weight", config.positive_weight),
            ("blind weight", config.blind_weight),
        ] {
            if !is_loss_weight(value) {
                return Err(TrainerError::BadLossWeight { what, value });
            }
        }
        let optimizer = Optimizer::restore(
            *optimizer.config(),
            optimizer.clip_norm(),
            optimizer.steps(),
            optimizer.slots().to_vec(),
            &params,
        )?
        .with_weight_decay(optimizer.weight_decay())?;
        let (height, width) = params.grid_size();
        if let Some(g) = config.grid
            && (g.height, g.width) != (height, width)
        {
            return Err(TrainerError::Geometry {
                height,
                width,
                grid_height: g.height,
                grid_width: g.width,
            });
        }
        let grid = GridSpec {
            width,
            height,
            ..GridSpec::default()
        };
        let workers = (0..config.threads)
            .map(|_| {
                Ok(Worker {
                    workspace: SequenceWorkspace::new(
                        &params,
                        config.path,
                        config.max_sequence_len,
                        config.backward,
                    )?,
                    inputs: (0..config.max_sequence_len)
                        .map(|_| Observation::empty(&grid))
                        .collect(),
                    gains: vec![1.0; config.max_sequence_len],
                    motions: vec![StepMotion::Still; config.max_sequence_len],
                    moving: false,
                })
            })
            .collect::<Result<Vec<_>, SequenceError>>()?;
        let mut gradient = params.clone();
        for t in gradient.tensors_mut() {
            t.fill(0.0);
        }
        Ok(Self {
            optimizer,
            workers,
            partial: gradient.clone(),
            gradient,
            masks: DropoutMasks::new(height, width),
            rng: Pcg64Mcg::seed_from_u64(config.seed),
            poses: config.grid.map(|g| PoseFollower::new(g, config.ego_motion)),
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

    pub fn optimizer(&self) -> &Optimizer {
        &self.optimizer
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
        self.workers[0].workspace.path()
    }

    /// Bytes of activations stored per sequence step (per thread).
    pub fn stored_bytes_per_step(&self) -> usize {
        self.workers[0].workspace.stored_bytes_per_step()
    }

    /// The gradient of the batch's mean sequence loss at the current
    /// parameters, into [`Trainer::gradient`]; returns that mean loss. Each
    /// sequence gets a fresh dropout draw from the trainer's RNG. The
    /// sequences run through one workspace per thread, so memory does not
    /// grow with the batch. The whole batch is checked before any of it
    /// runs; on an error no gradient is left half-accumulated.
    pub fn batch_gradient(&mut self, batch: &[Sequence]) -> Result<f32, TrainerError> {
        self.check_batch(batch)?;
        let (height, width) = self.params.grid_size();
        let supervision = self.config.supervision;
        let positive_weight = self.config.positive_weight;
        let blind_weight = self.config.blind_weight;
        let mut loss = 0.0f32;
        for round in batch.chunks(self.workers.len()) {
            for (worker, sequence) in self.workers.iter_mut().zip(round) {
                let steps = sequence.observations.len();
                self.masks.draw(&self.config.dropout, steps, &mut self.rng);
                for (t, x) in sequence.observations.iter().enumerate() {
                    self.masks.apply(t, x, &mut worker.inputs[t]);
                }
                for (gain, frame) in worker.gains.iter_mut().zip(self.masks.frames()) {
                    *gain = match frame {
                        FrameMask::Blanked => blind_weight,
                        FrameMask::Shown | FrameMask::Partial => 1.0,
                    };
                }
                worker.moving = match &mut self.poses {
                    Some(poses) if self.config.ego_motion.enabled && !sequence.poses.is_empty() => {
                        poses.sequence(&sequence.poses[..steps], &mut worker.motions[..steps]);
                        true
                    }
                    _ => false,
                };
            }
            let run = |worker: &mut Worker, sequence: &Sequence| {
                let steps = sequence.observations.len();
                let targets = match (supervision, &sequence.truth) {
                    (Supervision::Supervised, Some(truth)) => Targets::Supervised(truth),
                    _ => Targets::Unsupervised(
                        sequence
                            .targets
                            .as_deref()
                            .unwrap_or(&sequence.observations),
                    ),
                };
                let scale = 1.0 / (batch.len() * steps * height * width) as f32;
                worker.accumulate(steps, targets, positive_weight, scale)
            };
            let (first, others) = self.workers.split_first_mut().expect("threads ≥ 1");
            // The round's loss, summed in sequence order.
            let round_loss = if round.len() == 1 {
                // No thread to spawn: one thread stays allocation-free.
                run(first, &round[0])
            } else {
                std::thread::scope(|scope| {
                    let spawned: Vec<_> = others
                        .iter_mut()
                        .zip(&round[1..])
                        .map(|(worker, sequence)| scope.spawn(move || run(worker, sequence)))
                        .collect();
                    let mut sum = run(first, &round[0]);
                    for handle in spawned {
                        let result = handle.join().expect("a training thread panicked");
                        sum = sum.and_then(|s| Ok(s + result?));
                    }
                    sum
                })
            };
            match round_loss {
                Ok(l) => loss += l,
                Err(e) => {
                    self.discard_gradient();
                    return Err(e.into());
                }
            }
        }
        let (first, others) = self.workers.split_first_mut().expect("threads ≥ 1");
        first.workspace.take_gradient(&mut self.gradient);
        for worker in others {
            worker.workspace.take_gradient(&mut self.partial);
            for (g, p) in self
                .gradient
                .tensors_mut()
                .into_iter()
                .zip(self.partial.tensors())
            {
                g.iter_mut().zip(p).for_each(|(g, &p)| *g += p);
            }
        }
        Ok(loss)
    }

    /// Fails on a batch that cannot run: empty, a sequence too long for the
    /// workspaces, on another grid, or without the truth supervision needs.
    fn check_batch(&self, batch: &[Sequence]) -> Result<(), TrainerError> {
        if batch.is_empty() {
            return Err(TrainerError::EmptyBatch);
        }
        let (height, width) = self.params.grid_size();
        let capacity = self.config.max_sequence_len;
        for (index, sequence) in batch.iter().enumerate() {
            let steps = sequence.observations.len();
            if steps > capacity {
                return Err(SequenceError::TooLong { steps, capacity }.into());
            }
            if self.config.supervision == Supervision::Supervised {
                match &sequence.truth {
                    Some(t) if t.len() >= steps => {}
                    other => {
                        return Err(TrainerError::MissingTruth {
                            index,
                            steps,
                            found: other.as_ref().map_or(0, Vec::len),
                        });
                    }
                }
            }
            if !sequence.poses.is_empty() {
                if sequence.poses.len() < steps {
                    return Err(TrainerError::MissingPoses {
                        index,
                        steps,
                        found: sequence.poses.len(),
                    });
                }
                if self.config.ego_motion.enabled
                    && self.poses.is_none()
                    && sequence.poses[..steps].iter().any(Option::is_some)
                {
                    return Err(TrainerError::NoGeometry { index });
                }
            }
            let targets = sequence.targets.as_deref().unwrap_or(&[]);
            if sequence.targets.is_some() && targets.len() < steps {
                return Err(TrainerError::MissingTargets {
                    index,
                    steps,
                    found: targets.len(),
                });
            }
            for (grids, what) in [
                (&sequence.observations[..], "observation"),
                (targets, "target"),
            ] {
                if let Some((t, x)) = grids
                    .iter()
                    .enumerate()
                    .find(|(_, x)| (x.height(), x.width()) != (height, width))
                {
                    return Err(SequenceError::Grid {
                        step: t,
                        what,
                        found: x.height() * x.width(),
                        expected: height * width,
                    }
                    .into());
                }
            }
        }
        Ok(())
    }

    /// Empties every worker's gradient accumulator.
    fn discard_gradient(&mut self) {
        for worker in &mut self.workers {
            worker.workspace.take_gradient(&mut self.partial);
        }
    }

    /// The learning rate of the next update.
    pub fn learning_rate(&self) -> f32 {
        self.config
            .lr_schedule
            .map_or(self.optimizer.config().learning_rate(), |s| {
                s.at(self.iterations)
            })
    }

    /// The batch's mean sequence loss at the current parameters under a
    /// dropout drawn from `seed` (so two calls with the same seed score the
    /// same masks): a held-out score. The gradient it leaves is overwritten
    /// by the next [`Trainer::train_iteration`]; parameters and optimiser
    /// state are untouched.
    pub fn held_out_loss(&mut self, batch: &[Sequence], seed: u64) -> Result<f32, TrainerError> {
        self.reseed(seed);
        self.batch_gradient(batch)
    }

    /// One iteration: [`Trainer::batch_gradient`], then one optimiser step
    /// (at the scheduled learning rate, if [`TrainerConfig::lr_schedule`] is set)
    /// — unless the loss or gradient is not finite, in which case the
    /// parameters and the optimiser state stay as they were. Allocation-free
    /// after the first call with one thread (more spawn scoped threads).
    pub fn train_iteration(&mut self, batch: &[Sequence]) -> Result<IterationStats, TrainerError> {
        let loss = self.batch_gradient(batch)?;
        let norm = global_norm(&self.gradient);
        if !loss.is_finite() || !norm.is_finite() {
            return Err(TrainerError::NonFinite {
                loss,
                grad_norm: norm,
            });
        }
        self.optimizer.set_learning_rate(self.learning_rate());
        let grad_norm = self.optimizer.step(&mut self.params, &mut self.gradient);
        for worker in &mut self.workers {
            worker.workspace.set_params(&self.params)?;
        }
        self.iterations += 1;
        Ok(IterationStats {
            loss,
            grad_norm: grad_norm as f32,
        })
    }
}
