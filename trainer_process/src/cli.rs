//! The command line and its validation into a [`Plan`].

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, anyhow};
use clap::{Args, Parser, Subcommand};
use common::cli::{CoreArgs, GridArgs, grid_flags};
use common::geometry::GridSpec;
use common::ipc::{IpcArgs, IpcConfig};
use network::backward::BackwardOptions;
use network::kernels::KernelPath;
use network::loss::{TargetOccupied, is_loss_weight};
use network::warp::EgoConfig;
use simulator::cli::{WorldArgs, config_flag};
use simulator::{EVAL_SEED_BASE, ScannerConfig, SimConfig};

use crate::dropout::{DropoutConfigError, DropoutSchedule, RandomDropout};
use crate::gate::GateConfig;
use crate::optim::OptimizerConfig;
use crate::schedule::{Decay, LrSchedule, ScheduleError};
use crate::train::{Supervision, TrainerConfig};

/// deeptrack's trainer: learns the Deep Tracking network (Ondruska & Posner,
/// AAAI 2016) from raw laser scans — from the simulator in-process or from
/// the live `scan` topic — and publishes weight snapshots on
/// deeptrack/INSTANCE/weights for the filter, writing checkpoints as it goes.
///
/// Units: iterations are optimiser steps on one batch; sequence lengths are
/// scan steps; distances are metres; times are seconds.
#[derive(Debug, Parser)]
#[command(version, args_conflicts_with_subcommands = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,

    #[command(flatten)]
    pub train: TrainArgs,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Times whole training iterations (dropout, forward, BPTT, optimiser
    /// step) on a grid of --grid-width x --grid-height cells (50x50 by
    /// default), and the simulator's sequence generation.
    Bench(BenchArgs),
    /// Writes the weights of one checkpoint as a weight file (for the
    /// filter, eval, or shipping): any checkpoint of any run, whether its
    /// run finished or not.
    Export(ExportArgs),
}

common::named_values! {
    /// Where the training sequences come from.
    pub enum SourceKind {
        /// Generated in-process by the simulator, from the seeds of a finite data set.
        Sim => "sim",
        /// The live scan (and truth) topics of the pipeline.
        Live => "live",
        /// Recorded scans (MCAP, ROS 1 bag, CARMEN log) given by
        /// --recording, the last --validation-fraction of each held back;
        /// --mode supervised needs the truth of a simulated run recorded to MCAP.
        Recording => "recording",
    }
}

common::named_values! {
    /// Whether a snapshot must pass the gate to be published (`--gate`).
    pub enum GateMode {
        /// Scored against the weights the filter runs on held-back recent
        /// data (--source live, recording) and published only if no worse.
        On => "on",
        /// Every snapshot due is published.
        Off => "off",
    }
}

common::named_values! {
    /// What the network is trained to predict.
    pub enum Mode {
        /// The paper's method: the un-dropped raw scans, weighted by visibility.
        Unsupervised => "unsupervised",
        /// The ground-truth occupancy (simulator truth or the truth topic).
        Supervised => "supervised",
    }
}

common::named_values! {
    /// The optimiser (`--optimizer`).
    pub enum OptimizerKind {
        /// Plain SGD (the paper; default lr 0.9).
        Sgd => "sgd",
        /// Adagrad (the official code; default lr 0.01).
        Adagrad => "adagrad",
        /// Adam, beta 0.9/0.999 (default lr 0.001).
        Adam => "adam",
    }
}

impl OptimizerKind {
    fn default_lr(self) -> f32 {
        match self {
            Self::Sgd => 0.9,
            Self::Adagrad => 0.01,
            Self::Adam => 1e-3,
        }
    }

    fn config(self, lr: f32) -> OptimizerConfig {
        match self {
            Self::Sgd => OptimizerConfig::Sgd {
                learning_rate: lr,
                momentum: 0.0,
            },
            Self::Adagrad => OptimizerConfig::OFFICIAL_ADAGRAD.with_learning_rate(lr),
            Self::Adam => OptimizerConfig::adam(lr),
        }
    }
}

common::named_values! {
    /// How the learning rate changes over the run.
    pub enum LrDecayKind {
        /// A constant rate (the paper, the official code).
        None => "none",
        /// A straight line from --lr down to --lr-final.
        Linear => "linear",
        /// Half a cosine from --lr down to --lr-final.
        Cosine => "cosine",
    }
}

common::named_values! {
    /// The input dropout schedule (`--dropout`).
    pub enum DropoutKind {
        /// The official schedule: 10 frames shown, 10 blanked, repeating.
        Official => "official",
        /// The paper's: random blanked blocks (half the frames, 5-15 long) and
        /// random square patches (--patch-side, 3 by default) over a fraction
        /// of the cells of shown frames (--patch-fraction, 10% by default).
        Random => "random",
        /// Every frame shown (e.g. a supervised baseline).
        None => "none",
    }
}

impl DropoutKind {
    fn schedule(self) -> DropoutSchedule {
        match self {
            Self::Official => DropoutSchedule::OFFICIAL,
            Self::Random => DropoutSchedule::Random(RandomDropout::default()),
            Self::None => DropoutSchedule::None,
        }
    }
}

common::named_values! {
    /// Whether the initial belief is trained (`--initial-belief`).
    pub enum InitialBelief {
        /// b_0 is a learned tensor (the paper).
        Learned => "learned",
        /// b_0 stays as initialised, zeros for a new run (the official code).
        Fixed => "fixed",
    }
}

pub use common::cli::EgoMotionMode;

/// The training run's flags.
#[derive(Debug, Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub config: common::config::ConfigArgs,

    #[command(flatten)]
    pub ipc: IpcArgs,

    #[command(flatten)]
    pub grid: GridArgs,

    /// Where training sequences come from.
    #[arg(long, value_enum, default_value_t = SourceKind::Sim)]
    pub source: SourceKind,

    /// Training target.
    #[arg(long, value_enum, default_value_t = Mode::Unsupervised)]
    pub mode: Mode,

    /// Iterations to reach (counted from the start of the run, so a resumed
    /// run stops at the same point as an uninterrupted one); 0 = until
    /// SIGINT/SIGTERM. The paper trained 50,000.
    #[arg(long, allow_negative_numbers = true, default_value_t = 50_000)]
    pub iterations: u64,

    /// Steps per training sequence (back-propagation through time spans all of them).
    #[arg(long, allow_negative_numbers = true, default_value_t = 100)]
    pub seq_len: usize,

    /// Sequences per iteration; the gradient is their mean.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub batch: usize,

    /// Optimiser.
    #[arg(long, value_enum, default_value_t = OptimizerKind::Adagrad)]
    pub optimizer: OptimizerKind,

    /// Learning rate [default: sgd 0.9, adagrad 0.01, adam 0.001].
    #[arg(long, allow_negative_numbers = true)]
    pub lr: Option<f32>,

    /// Decay the learning rate from --lr at --lr-decay-from down to
    /// --lr-final at --iterations (which must be set).
    #[arg(long, value_enum, default_value_t = LrDecayKind::None)]
    pub lr_decay: LrDecayKind,

    /// The rate --lr-decay reaches at --iterations [default: --lr / 10].
    #[arg(long, allow_negative_numbers = true)]
    pub lr_final: Option<f32>,

    /// The iteration at which --lr-decay starts (the rate is --lr before it).
    #[arg(long, allow_negative_numbers = true)]
    pub lr_decay_from: Option<u64>,

    /// Threads sharing each batch's sequences (a workspace of activations
    /// each, ≈ 34 MB per 100 steps); at most --batch are busy. Not with
    /// --core, which would put them all on one core.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub threads: usize,

    /// Clip the gradient to this global L2 norm [default: no clipping].
    #[arg(long, allow_negative_numbers = true)]
    pub clip_norm: Option<f32>,

    /// Decoupled weight decay λ on the convolution weights: each update
    /// first scales them by 1 − lr·λ (AdamW's form, for every optimiser).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub weight_decay: f32,

    /// Weight of occupied target cells relative to free ones (1 = the
    /// paper's loss). The unsupervised loss sees only observed cells, mostly
    /// free space, which leaves the network under-confident where it cannot
    /// see; above 1 moves the output's 0.5 level towards reporting occupancy.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1.0)]
    pub positive_weight: f32,

    /// Weight of the loss on frames whose input was blanked by the dropout
    /// relative to the others (1 = the paper's loss). Those are the frames
    /// where the network is right only by carrying objects through the
    /// dropout; above 1 leans training towards tracking.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1.0)]
    pub blind_weight: f32,

    /// Which cells of a scan the unsupervised loss counts as occupied (the
    /// input is always decoded by the official rule).
    #[arg(long, value_enum, default_value_t = TargetOccupied::Official)]
    pub target_occupied: TargetOccupied,

    /// Input dropout schedule (both modes).
    #[arg(long, value_enum, default_value_t = DropoutKind::Official)]
    pub dropout: DropoutKind,

    /// With --dropout random: the expected fraction of the cells of each
    /// shown frame hidden from the input in square patches [default: 0.1].
    /// Patches over seen objects are the one part of the unsupervised loss
    /// that rewards filling in cells the input does not show.
    #[arg(long, allow_negative_numbers = true)]
    pub patch_fraction: Option<f32>,

    /// With --dropout random: the side of those patches, cells [default: 3].
    #[arg(long, allow_negative_numbers = true)]
    pub patch_side: Option<usize>,

    /// Whether the initial belief b_0 is learned.
    #[arg(long, value_enum, default_value_t = InitialBelief::Learned)]
    pub initial_belief: InitialBelief,

    /// Seed of everything random: the initial weights and, per iteration,
    /// the sequences drawn, their burn-in and the dropout masks.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub seed: u64,

    /// Publish a weights snapshot every N iterations; 0 = never (and no IPC at all with --source sim).
    #[arg(long, allow_negative_numbers = true, default_value_t = 100)]
    pub publish_every: u64,

    /// Snapshot gate: with `on`, every snapshot due is scored by `eval
    /// --recording`'s protocol (official dropout) on held-back data beside
    /// the weights the filter runs (the last published, or the starting
    /// weights) and published only if it passes every --gate-* test; the
    /// rest are counted and their reasons logged. Applies to --source live
    /// and recording (not sim).
    #[arg(long, value_enum, default_value_t = GateMode::On)]
    pub gate: GateMode,

    /// Gate: steps scored. Live: the newest N steps of the ring, never
    /// trained on; recording: the first N frames of each held-back span.
    #[arg(long, allow_negative_numbers = true, default_value_t = GateConfig::DEFAULT_WINDOW)]
    pub gate_window: usize,

    /// Gate: blind F1 a snapshot may lose against the weights the filter runs.
    #[arg(long, allow_negative_numbers = true, default_value_t = GateConfig::DEFAULT_F1_TOLERANCE)]
    pub gate_tolerance: f64,

    /// Gate: moved-in recall a snapshot may lose against the weights the filter runs.
    #[arg(long, allow_negative_numbers = true, default_value_t = GateConfig::DEFAULT_MOVED_IN_TOLERANCE)]
    pub gate_moved_in_tolerance: f64,

    /// Gate: the fraction of unseen cells a snapshot may call occupied
    /// (p >= 0.5) regardless of the weights it replaces; above it, at most 3x
    /// theirs.
    #[arg(long, allow_negative_numbers = true, default_value_t = GateConfig::DEFAULT_MAX_OCCUPIED)]
    pub gate_max_occupied: f64,

    /// Directory for checkpoints (created if missing; the newest 3 are kept).
    #[arg(long)]
    pub checkpoint_dir: Option<PathBuf>,

    /// Write a checkpoint every N iterations (and always at the end); 0 = only at the end.
    #[arg(
        long,
        allow_negative_numbers = true,
        default_value_t = 1000,
        requires = "checkpoint_dir"
    )]
    pub checkpoint_every: u64,

    /// Never remove the checkpoints at multiples of N (the newest 3 are
    /// always kept): the ones to compare and pick from later; 0 = none.
    #[arg(
        long,
        allow_negative_numbers = true,
        default_value_t = 0,
        requires = "checkpoint_dir"
    )]
    pub keep_every: u64,

    /// Continue from the newest checkpoint in --checkpoint-dir (a new run,
    /// from --init-weights if given, if there is none). The run continues
    /// exactly: the training flags must be the checkpoint's. A supervisor
    /// restarting a fine-tune passes the same command every time: `--resume
    /// --init-weights W` starts from W once and from its own checkpoints
    /// after that.
    #[arg(long, requires = "checkpoint_dir")]
    pub resume: bool,

    /// Start from these weights (of the same grid) instead of a random
    /// initialisation: a built-in name (default|people-indoor, compiled in;
    /// a name always means the built-in, write ./default for a file called
    /// default) or a safetensors file. With --resume, only when there is no
    /// checkpoint to resume from.
    #[arg(long, value_name = "default|people-indoor|PATH")]
    pub init_weights: Option<PathBuf>,

    /// Write the final weights to this weight file (with the command line in its metadata).
    #[arg(long)]
    pub out: Option<PathBuf>,

    /// The core of the training thread (and of the live receiver thread it starts).
    #[command(flatten)]
    pub core: CoreArgs,

    /// The simulator's world (`--source sim`).
    #[command(flatten)]
    pub world: WorldArgs,

    /// Simulator: sequences in the training data set (episode seeds 0..N;
    /// held-out evaluation uses seeds from 1,000,000,000 on). The paper's: 10,000.
    #[arg(long, allow_negative_numbers = true, default_value_t = 10_000)]
    pub dataset_size: u64,

    /// Simulator, with --robot-motion drive: the fraction of the data set's
    /// episodes in which the robot stands still instead (seeds below
    /// FRACTION × --dataset-size), so that one model learns both.
    #[arg(
        long,
        allow_negative_numbers = true,
        default_value_t = 0.0,
        value_name = "FRACTION"
    )]
    pub stationary_share: f64,

    /// Live: most recent scan steps kept to draw training windows from
    /// (oldest dropped), per instance trained on.
    #[arg(long, allow_negative_numbers = true, default_value_t = 4096)]
    pub live_capacity: usize,

    /// Live: train on the scan (and truth) streams of these pipeline
    /// instances, one per robot, on this trainer's --iox2-prefix, instead of
    /// --instance's; repeat the flag or separate names with commas. Each
    /// keeps its own --live-capacity steps and --gate-window held back; a
    /// training window comes from one instance, picked uniformly among
    /// those holding a whole window. Snapshots go to the weights topic of
    /// --instance and of every instance listed.
    #[arg(long, value_name = "NAME", value_delimiter = ',')]
    pub live_instance: Vec<String>,

    /// Recording: the files to train on (`--source recording`), each read
    /// once and decoded onto the grid flags' grid.
    #[arg(long, num_args = 1.., value_name = "FILE")]
    pub recording: Vec<PathBuf>,

    /// Recording: the LaserScan topic to read (MCAP, ROS 1 bag) [default:
    /// each file's only one].
    #[arg(long)]
    pub topic: Option<String>,

    /// Recording: the fraction of each recording's frames, at its end, held
    /// back as one whole time span: never trained on, its loss logged at
    /// every checkpoint, for choosing one.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.1)]
    pub validation_fraction: f64,

    /// Recording: where a ROS recording's scanner poses come from (CARMEN
    /// lines carry their own), for the ego-motion compensation.
    #[command(flatten)]
    pub poses: recording::cli::PoseArgs,

    /// Ego-motion compensation inside back-propagation through time: warp
    /// the belief by the scans' poses before each recurrent step, exactly
    /// as the filter does at inference (recordings and live scans carry
    /// poses; the simulator's scanner stands still).
    #[arg(long, value_enum, default_value_t = EgoMotionMode::On)]
    pub ego_motion: EgoMotionMode,

    /// Largest translation between two posed scans, metres; beyond it the
    /// belief restarts from b_0, as the filter's --max-pose-jump.
    #[arg(long, default_value_t = EgoConfig::default().max_jump_m, value_name = "M", allow_negative_numbers = true)]
    pub max_pose_jump: f64,

    /// Largest rotation between two posed scans, degrees (the filter's
    /// --max-pose-jump-deg).
    #[arg(long, default_value_t = EgoConfig::default().max_jump_yaw.to_degrees(), value_name = "DEG", allow_negative_numbers = true)]
    pub max_pose_jump_deg: f64,

    /// Seconds between progress lines when stderr is not a terminal.
    #[arg(long, default_value_t = 5.0, allow_negative_numbers = true)]
    pub status_interval: f64,
}

/// The `bench` subcommand's flags.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,

    /// Sequences per iteration.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub batch: usize,

    /// Steps per sequence.
    #[arg(long, allow_negative_numbers = true, default_value_t = 100)]
    pub seq_len: usize,

    /// Timed iterations (after one warm-up iteration).
    #[arg(long, allow_negative_numbers = true, default_value_t = 20)]
    pub iterations: usize,

    /// Threads sharing the batch (as the training --threads).
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub threads: usize,

    /// Pin to this CPU core first.
    #[arg(long, allow_negative_numbers = true)]
    pub core: Option<usize>,

    /// The grid trained on [default: the paper's 50×50].
    #[command(flatten)]
    pub grid: GridArgs,

    /// Time a moving scanner: every step carries the pose of the filter
    /// bench's `--ego-motion` scanner, so back-propagation warps the belief
    /// before each step (and its adjoint after).
    #[arg(long)]
    pub ego_motion: bool,
}

/// The `export` subcommand's arguments.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The checkpoint file (e.g. CHECKPOINT_DIR/checkpoint-0000034000.safetensors).
    pub checkpoint: PathBuf,

    /// The weight file to write (atomically).
    #[arg(long)]
    pub out: PathBuf,
}

/// Where the sequences come from, validated.
#[derive(Debug, Clone)]
pub enum SourcePlan {
    Sim {
        config: SimConfig,
        dataset_size: u64,
        /// Episodes of seeds below this stand still (`--stationary-share`).
        stationary_below: u64,
    },
    Live {
        /// Steps kept per instance.
        capacity: usize,
        /// The instances trained on (`--live-instance`, or the trainer's
        /// own `--instance`), in order, each once.
        instances: Vec<String>,
    },
    Recording {
        paths: Vec<PathBuf>,
        topic: Option<String>,
        poses: Option<recording::poses::PoseSource>,
        validation_fraction: f64,
    },
}

/// A validated training run.
#[derive(Debug, Clone)]
pub struct Plan {
    pub ipc: IpcConfig,
    pub grid: GridSpec,
    pub source: SourcePlan,
    pub trainer: TrainerConfig,
    /// The occupied rule of the unsupervised loss's targets.
    pub target_occupied: TargetOccupied,
    pub seq_len: usize,
    pub batch: usize,
    /// Target iteration count (0 = until stopped).
    pub iterations: u64,
    pub seed: u64,
    pub publish_every: u64,
    /// The snapshot gate; `None`: every snapshot due is published (--gate
    /// off, --source sim, a recording run holding nothing back, or no
    /// snapshots at all).
    pub gate: Option<GateConfig>,
    pub checkpoint_dir: Option<PathBuf>,
    pub checkpoint_every: u64,
    /// Checkpoints at multiples of this are never pruned (0 = none).
    pub keep_every: u64,
    pub resume: bool,
    pub init_weights: Option<PathBuf>,
    pub out: Option<PathBuf>,
    pub core: Option<usize>,
    pub status_interval: Duration,
    /// `(flag, value)` of every setting that decides the training
    /// trajectory: stored in checkpoints, compared on resume.
    pub recipe: Vec<(String, String)>,
    /// The command line, for the metadata of what the run writes.
    pub command_line: String,
}

/// "Unable to start since --FLAG is invalid: WHY": every error names the flag.
fn invalid(flag: &str, why: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("Unable to start since {flag} is invalid: {why}")
}

/// The grid flags, validated; the error names the flags at fault.
pub fn grid_spec(grid: &GridArgs) -> Result<GridSpec> {
    grid.spec().map_err(|e| invalid(grid_flags(&e), e))
}

/// Quotes a command-line argument for a POSIX shell if it needs it.
fn shell_quote(arg: &str) -> String {
    let plain = !arg.is_empty()
        && arg
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c));
    if plain {
        arg.to_string()
    } else {
        format!("'{}'", arg.replace('\'', r"'\''"))
    }
}

/// The command line as one shell-quoted string.
pub fn command_line(args: impl IntoIterator<Item = String>) -> String {
    args.into_iter()
        .map(|a| shell_quote(&a))
        .collect::<Vec<_>>()
        .join(" ")
}

impl TrainArgs {
    /// The gate's flags, validated; `None` with --gate off or no snapshots.
    fn gate_config(&self) -> Result<Option<GateConfig>> {
        if self.gate == GateMode::Off || self.publish_every == 0 {
            return Ok(None);
        }
        // One official cycle (10 shown, 10 blanked) holds the first blanked frames.
        if self.gate_window < 20 {
            return Err(invalid(
                "--gate-window",
                format!(
                    "{} steps hold no whole 10 shown / 10 blanked cycle to score (at least 20)",
                    self.gate_window
                ),
            ));
        }
        for (flag, value) in [
            ("--gate-tolerance", self.gate_tolerance),
            ("--gate-moved-in-tolerance", self.gate_moved_in_tolerance),
            ("--gate-max-occupied", self.gate_max_occupied),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(invalid(flag, format!("{value} is not within [0, 1]")));
            }
        }
        Ok(Some(GateConfig {
            window: self.gate_window,
            f1_tolerance: self.gate_tolerance,
            moved_in_tolerance: self.gate_moved_in_tolerance,
            max_occupied: self.gate_max_occupied,
        }))
    }

    /// Checks every argument; the error names the flag at fault.
    pub fn plan(&self, command_line: String) -> Result<Plan> {
        let grid = grid_spec(&self.grid)?;
        if self.seq_len == 0 {
            return Err(invalid("--seq-len", "a sequence needs at least 1 step"));
        }
        if self.batch == 0 {
            return Err(invalid("--batch", "a batch needs at least 1 sequence"));
        }
        if self.threads == 0 {
            return Err(invalid("--threads", "training needs at least 1 thread"));
        }
        if self.threads > 1 && self.core.core.is_some() {
            return Err(invalid(
                "--threads",
                "--core pins the trainer to one core, where all its threads would share it",
            ));
        }
        let lr = self.lr.unwrap_or(self.optimizer.default_lr());
        if !(lr.is_finite() && lr > 0.0) {
            return Err(invalid(
                "--lr",
                format!("{lr} is not a positive, finite number"),
            ));
        }
        let lr_schedule = self.lr_schedule(lr)?;
        if let Some(c) = self.clip_norm
            && !(c.is_finite() && c > 0.0)
        {
            return Err(invalid(
                "--clip-norm",
                format!("{c} is not a positive, finite norm"),
            ));
        }
        if !(self.status_interval.is_finite() && self.status_interval > 0.0) {
            return Err(invalid(
                "--status-interval",
                format!(
                    "{} is not a positive, finite number of seconds",
                    self.status_interval
                ),
            ));
        }
        let mut recipe: Vec<(&str, String)> = vec![
            ("source", self.source.name().to_string()),
            ("mode", self.mode.name().to_string()),
            ("seq-len", self.seq_len.to_string()),
            ("batch", self.batch.to_string()),
            ("optimizer", self.optimizer.name().to_string()),
            ("lr", lr.to_string()),
            (
                "clip-norm",
                self.clip_norm.map_or("none".into(), |c| c.to_string()),
            ),
            ("dropout", self.dropout.name().to_string()),
            ("initial-belief", self.initial_belief.name().to_string()),
            ("seed", self.seed.to_string()),
        ];
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return Err(invalid(
                "--weight-decay",
                format!("{} is not a finite number ≥ 0", self.weight_decay),
            ));
        }
        // Recorded only when set, so that checkpoints written before the
        // flag existed (no decay) still resume.
        if self.weight_decay != 0.0 {
            recipe.push(("weight-decay", self.weight_decay.to_string()));
        }
        let (dropout, patch_recipe) = self.dropout_schedule()?;
        recipe.extend(patch_recipe);
        // Loss weights are recorded only when not 1 (the paper's loss), so
        // that checkpoints written before the flags existed still resume.
        for (name, weight) in [
            ("positive-weight", self.positive_weight),
            ("blind-weight", self.blind_weight),
        ] {
            if !is_loss_weight(weight) {
                return Err(invalid(
                    &format!("--{name}"),
                    format!("{weight} is not a positive, finite weight"),
                ));
            }
            if weight != 1.0 {
                recipe.push((name, weight.to_string()));
            }
        }
        // Threads change the order gradients are summed in (float rounding).
        if self.threads != 1 {
            recipe.push(("threads", self.threads.to_string()));
        }
        // Likewise the decay; its end is --iterations, so that is recorded
        // with it (a resumed run with another end would change every rate).
        if let Some(s) = &lr_schedule {
            recipe.extend([
                ("lr-decay", self.lr_decay.name().to_string()),
                ("lr-final", s.last().to_string()),
                ("lr-decay-from", s.from().to_string()),
                ("iterations", self.iterations.to_string()),
            ]);
        }
        let gate = self.gate_config()?;
        let source = match self.source {
            SourceKind::Sim => {
                if self.dataset_size == 0 || self.dataset_size > EVAL_SEED_BASE {
                    return Err(invalid(
                        "--dataset-size",
                        format!(
                            "{} is not within 1..={EVAL_SEED_BASE} (evaluation uses the seeds from {EVAL_SEED_BASE} on)",
                            self.dataset_size
                        ),
                    ));
                }
                let config = self.world.sim_config(grid, ScannerConfig::default())?;
                config.validate().map_err(|e| {
                    invalid(
                        config_flag(&e, "--grid-width/--grid-height/--resolution"),
                        e,
                    )
                })?;
                let share = self.stationary_share;
                if !(0.0..=1.0).contains(&share) {
                    return Err(invalid(
                        "--stationary-share",
                        format!("{share} is not a fraction within [0, 1]"),
                    ));
                }
                if share > 0.0 && !matches!(config.robot, simulator::RobotMotion::Drive(_)) {
                    return Err(invalid(
                        "--stationary-share",
                        "it mixes stationary episodes into a driving robot's: it needs --robot-motion drive",
                    ));
                }
                recipe.push(("dataset-size", self.dataset_size.to_string()));
                recipe.extend(self.world.recipe());
                if share > 0.0 {
                    recipe.push(("stationary-share", share.to_string()));
                }
                SourcePlan::Sim {
                    config,
                    dataset_size: self.dataset_size,
                    stationary_below: (share * self.dataset_size as f64).round() as u64,
                }
            }
            SourceKind::Live => {
                let held_back = gate.map_or(0, |g| g.window);
                if self.live_capacity < self.seq_len + held_back {
                    let beside = match held_back {
                        0 => String::new(),
                        w => format!(" beside the --gate-window {w} steps held back"),
                    };
                    return Err(invalid(
                        "--live-capacity",
                        format!(
                            "{} steps cannot hold one sequence of --seq-len {}{beside}",
                            self.live_capacity, self.seq_len
                        ),
                    ));
                }
                recipe.push(("live-capacity", self.live_capacity.to_string()));
                SourcePlan::Live {
                    capacity: self.live_capacity,
                    instances: self.live_instances()?,
                }
            }
            SourceKind::Recording => {
                if self.recording.is_empty() {
                    return Err(invalid(
                        "--recording",
                        "--source recording needs at least one file to train on",
                    ));
                }
                if !(0.0..1.0).contains(&self.validation_fraction) {
                    return Err(invalid(
                        "--validation-fraction",
                        format!("{} is not within [0, 1)", self.validation_fraction),
                    ));
                }
                let files: Vec<String> = self
                    .recording
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect();
                recipe.push(("recording", files.join(",")));
                if let Some(topic) = &self.topic {
                    recipe.push(("topic", topic.clone()));
                }
                recipe.push(("validation-fraction", self.validation_fraction.to_string()));
                if let Some(topic) = &self.poses.odom_topic {
                    recipe.push(("odom-topic", topic.clone()));
                }
                if let Some((parent, child)) = &self.poses.tf_frames {
                    recipe.push(("tf-frames", format!("{parent}:{child}")));
                }
                SourcePlan::Recording {
                    paths: self.recording.clone(),
                    topic: self.topic.clone(),
                    poses: self.poses.source(),
                    validation_fraction: self.validation_fraction,
                }
            }
        };
        if self.source != SourceKind::Live && !self.live_instance.is_empty() {
            return Err(invalid(
                "--live-instance",
                format!(
                    "instances are trained on only with --source live, not --source {}",
                    self.source.name()
                ),
            ));
        }
        if self.source != SourceKind::Recording && !self.recording.is_empty() {
            return Err(invalid(
                "--recording",
                format!(
                    "files are read only with --source recording, not --source {}",
                    self.source.name()
                ),
            ));
        }
        if self.target_occupied.separate_targets() {
            if self.mode != Mode::Unsupervised {
                return Err(invalid(
                    "--target-occupied",
                    "behind sets the unsupervised target; --mode supervised trains on truth",
                ));
            }
            // Recorded only when set, so older checkpoints still resume.
            recipe.push(("target-occupied", self.target_occupied.name().to_string()));
        }
        let ego_motion = EgoConfig::from_flags(
            self.ego_motion == EgoMotionMode::On,
            self.max_pose_jump,
            self.max_pose_jump_deg,
        )?;
        // Recorded only when not the default, so that checkpoints written
        // before the flags existed still resume.
        if !ego_motion.enabled {
            recipe.push(("ego-motion", self.ego_motion.name().to_string()));
        }
        let defaults = EgoConfig::default();
        if ego_motion.max_jump_m != defaults.max_jump_m {
            recipe.push(("max-pose-jump", self.max_pose_jump.to_string()));
        }
        if ego_motion.max_jump_yaw != defaults.max_jump_yaw {
            recipe.push(("max-pose-jump-deg", self.max_pose_jump_deg.to_string()));
        }
        let trainer = TrainerConfig {
            optimizer: self.optimizer.config(lr),
            clip_norm: self.clip_norm,
            weight_decay: self.weight_decay,
            lr_schedule,
            dropout,
            positive_weight: self.positive_weight,
            blind_weight: self.blind_weight,
            supervision: match self.mode {
                Mode::Unsupervised => Supervision::Unsupervised,
                Mode::Supervised => Supervision::Supervised,
            },
            backward: BackwardOptions {
                learn_initial_belief: self.initial_belief == InitialBelief::Learned,
            },
            max_sequence_len: self.seq_len,
            seed: self.seed,
            path: KernelPath::detect(),
            threads: self.threads,
            ego_motion,
            grid: Some(grid),
        };
        Ok(Plan {
            ipc: IpcConfig::from(&self.ipc),
            grid,
            source,
            trainer,
            target_occupied: self.target_occupied,
            seq_len: self.seq_len,
            batch: self.batch,
            iterations: self.iterations,
            seed: self.seed,
            publish_every: self.publish_every,
            gate: gate.filter(|_| match self.source {
                SourceKind::Sim => false,
                SourceKind::Live => true,
                SourceKind::Recording => self.validation_fraction > 0.0,
            }),
            checkpoint_dir: self.checkpoint_dir.clone(),
            checkpoint_every: self.checkpoint_every,
            keep_every: self.keep_every,
            resume: self.resume,
            init_weights: self.init_weights.clone(),
            out: self.out.clone(),
            core: self.core.check()?,
            status_interval: Duration::from_secs_f64(self.status_interval),
            recipe: recipe
                .into_iter()
                .map(|(k, v)| (k.to_string(), v))
                .collect(),
            command_line,
        })
    }
}

impl TrainArgs {
    /// The instances a live run trains on: `--live-instance`'s, checked
    /// (no empty name, none twice), or the trainer's own `--instance`.
    ///
    /// Not part of the recipe: a fleet changes (robots join and leave) and
    /// its data depends on timing anyway, so a resumed fine-tune may train
    /// on other robots than the run it continues.
    fn live_instances(&self) -> Result<Vec<String>> {
        if self.live_instance.is_empty() {
            return Ok(vec![self.ipc.instance.clone()]);
        }
        for (i, name) in self.live_instance.iter().enumerate() {
            if name.is_empty() {
                return Err(invalid("--live-instance", "an instance name is empty"));
            }
            if self.live_instance[..i].contains(name) {
                return Err(invalid(
                    "--live-instance",
                    format!("{name} is given twice (each instance's stream is trained on once)"),
                ));
            }
        }
        Ok(self.live_instance.clone())
    }

    /// `--dropout` with `--patch-fraction`/`--patch-side` applied, checked,
    /// and the patch flags given, for the recipe (recorded only when set, so
    /// that checkpoints written before the flags existed still resume).
    fn dropout_schedule(&self) -> Result<(DropoutSchedule, Vec<(&'static str, String)>)> {
        let mut schedule = self.dropout.schedule();
        let mut recipe = Vec::new();
        match &mut schedule {
            DropoutSchedule::Random(r) => {
                if let Some(f) = self.patch_fraction {
                    r.spatial_fraction = f;
                    recipe.push(("patch-fraction", f.to_string()));
                }
                if let Some(side) = self.patch_side {
                    r.patch_side = side;
                    recipe.push(("patch-side", side.to_string()));
                }
            }
            _ => {
                let given = [
                    ("--patch-fraction", self.patch_fraction.is_some()),
                    ("--patch-side", self.patch_side.is_some()),
                ];
                if let Some((flag, _)) = given.iter().find(|(_, given)| *given) {
                    return Err(invalid(
                        flag,
                        format!(
                            "patches are part of --dropout random, not --dropout {}",
                            self.dropout.name()
                        ),
                    ));
                }
            }
        }
        schedule.validate().map_err(|e| {
            let flag = match e {
                DropoutConfigError::BadSpatialFraction(_) => "--patch-fraction",
                DropoutConfigError::BadPatchSide => "--patch-side",
                _ => "--dropout",
            };
            invalid(flag, e)
        })?;
        Ok((schedule, recipe))
    }

    /// The --lr-decay flags as a schedule from `lr`, if a decay is set.
    fn lr_schedule(&self, lr: f32) -> Result<Option<LrSchedule>> {
        let decay = match self.lr_decay {
            LrDecayKind::None => {
                for (flag, set) in [
                    ("--lr-final", self.lr_final.is_some()),
                    ("--lr-decay-from", self.lr_decay_from.is_some()),
                ] {
                    if set {
                        return Err(invalid(flag, "it has no effect without --lr-decay"));
                    }
                }
                return Ok(None);
            }
            LrDecayKind::Linear => Decay::Linear,
            LrDecayKind::Cosine => Decay::Cosine,
        };
        if self.iterations == 0 {
            return Err(invalid(
                "--lr-decay",
                "a decay ends at --iterations, which is 0 (until stopped)",
            ));
        }
        let last = self.lr_final.unwrap_or(lr / 10.0);
        if last > lr {
            return Err(invalid(
                "--lr-final",
                format!("{last} is above --lr {lr}: a decay goes down"),
            ));
        }
        let from = self.lr_decay_from.unwrap_or(0);
        LrSchedule::new(decay, lr, last, from, self.iterations)
            .map(Some)
            .map_err(|e| match e {
                ScheduleError::Rate(_) => invalid("--lr-final", e),
                ScheduleError::Span { .. } => invalid("--lr-decay-from", e),
            })
    }
}

impl Plan {
    pub fn supervised(&self) -> bool {
        self.trainer.supervision == Supervision::Supervised
    }

    /// The pipelines a live run trains on (none for the other sources):
    /// each instance on the trainer's own iceoryx2 prefix.
    pub fn live_instances(&self) -> Vec<IpcConfig> {
        match &self.source {
            SourcePlan::Live { instances, .. } => instances
                .iter()
                .map(|instance| IpcConfig {
                    instance: instance.clone(),
                    ..self.ipc.clone()
                })
                .collect(),
            _ => Vec::new(),
        }
    }

    /// The pipelines whose filters get this run's snapshots beside the
    /// trainer's own `--instance`: the instances it trains on, but its own.
    pub fn snapshot_instances(&self) -> Vec<IpcConfig> {
        self.live_instances()
            .into_iter()
            .filter(|ipc| ipc.instance != self.ipc.instance)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(extra: &[&str]) -> Result<Plan> {
        let cli =
            Cli::try_parse_from(std::iter::once("trainer_process").chain(extra.iter().copied()))
                .map_err(|e| anyhow!(e.to_string()))?;
        cli.train.plan(String::new())
    }

    #[test]
    fn a_stationary_share_needs_a_driving_robot_and_a_fraction() {
        let drive = [
            "--world",
            "people-indoor",
            "--robot-motion",
            "drive",
            "--dataset-size",
            "100",
            "--resolution",
            "0.2",
        ];
        let p = parse(&[&drive[..], &["--stationary-share", "0.25"]].concat()).unwrap();
        assert!(matches!(
            p.source,
            SourcePlan::Sim {
                stationary_below: 25,
                ..
            }
        ));
        assert!(
            p.recipe
                .iter()
                .any(|(k, v)| k == "stationary-share" && v == "0.25")
        );
        // The paper's world drives too, on its own defaults.
        let paper = parse(&[
            "--robot-motion",
            "drive",
            "--dataset-size",
            "100",
            "--stationary-share",
            "0.5",
        ])
        .unwrap();
        let SourcePlan::Sim {
            config,
            stationary_below: 50,
            ..
        } = &paper.source
        else {
            panic!("{:?}", paper.source)
        };
        assert_eq!(config.motion, simulator::Motion::Crossing);
        assert_eq!(
            config.robot,
            simulator::RobotMotion::Drive(simulator::DriveConfig::paper(1.0))
        );
        for (args, why) in [
            (
                &["--stationary-share", "0.5"][..],
                "needs --robot-motion drive",
            ),
            (
                &[&drive[..], &["--stationary-share", "1.5"]].concat()[..],
                "not a fraction",
            ),
        ] {
            let e = parse(args).unwrap_err().to_string();
            assert!(e.contains("--stationary-share") && e.contains(why), "{e}");
        }
    }

    #[test]
    fn the_help_lists_the_built_in_init_weights() {
        let help = <Cli as clap::CommandFactory>::command()
            .render_long_help()
            .to_string();
        let flag = format!(
            "--init-weights <{}|PATH>",
            network::weight_file::BUILT_IN_NAMES
        );
        assert!(help.contains(&flag), "{help}");
    }

    #[test]
    fn defaults_are_the_official_setup() {
        let p = parse(&[]).unwrap();
        assert_eq!(p.trainer.optimizer, OptimizerConfig::OFFICIAL_ADAGRAD);
        assert_eq!(p.trainer.dropout, DropoutSchedule::OFFICIAL);
        assert_eq!(p.trainer.supervision, Supervision::Unsupervised);
        assert!(p.trainer.backward.learn_initial_belief);
        assert_eq!((p.seq_len, p.batch, p.iterations), (100, 1, 50_000));
        assert_eq!(p.grid, GridSpec::default());
        match p.source {
            SourcePlan::Sim {
                config,
                dataset_size,
                stationary_below,
            } => {
                assert_eq!(config, SimConfig::default());
                assert_eq!((dataset_size, stationary_below), (10_000, 0));
            }
            SourcePlan::Live { .. } | SourcePlan::Recording { .. } => {
                panic!("default source is sim")
            }
        }
    }

    #[test]
    fn learning_rates_default_per_optimizer() {
        let lr = |args: &[&str]| match parse(args).unwrap().trainer.optimizer {
            OptimizerConfig::Sgd { learning_rate, .. }
            | OptimizerConfig::Adagrad { learning_rate, .. }
            | OptimizerConfig::Adam { learning_rate, .. } => learning_rate,
        };
        assert_eq!(lr(&["--optimizer", "sgd"]), 0.9);
        assert_eq!(lr(&["--optimizer", "adagrad"]), 0.01);
        assert_eq!(lr(&["--optimizer", "adam"]), 1e-3);
        assert_eq!(lr(&["--optimizer", "adam", "--lr", "0.5"]), 0.5);
    }

    #[test]
    fn the_gate_is_on_for_live_and_held_back_recordings_only() {
        let gate = |args: &[&str]| parse(args).unwrap().gate;
        let defaults = GateConfig {
            window: 200,
            f1_tolerance: 0.02,
            moved_in_tolerance: 0.05,
            max_occupied: 0.05,
        };
        assert_eq!(gate(&["--source", "live"]), Some(defaults));
        assert_eq!(gate(&["--source", "live", "--gate", "off"]), None);
        assert_eq!(gate(&["--source", "live", "--publish-every", "0"]), None);
        assert_eq!(gate(&[]), None, "no gate with --source sim");
        let rec = ["--source", "recording", "--recording", "r.log"];
        // (The files are read when the run starts, not when it is planned.)
        assert_eq!(gate(&rec), Some(defaults));
        let none_held = [&rec[..], &["--validation-fraction", "0"]].concat();
        assert_eq!(gate(&none_held), None);
        let tuned = gate(&[
            "--source",
            "live",
            "--gate-window",
            "40",
            "--gate-tolerance",
            "0.1",
            "--gate-max-occupied",
            "0.2",
        ])
        .unwrap();
        assert_eq!(
            (tuned.window, tuned.f1_tolerance, tuned.max_occupied),
            (40, 0.1, 0.2)
        );
        // The held-back steps come on top of a training window.
        let e = parse(&["--source", "live", "--live-capacity", "250"]).unwrap_err();
        assert!(
            e.to_string()
                .contains("beside the --gate-window 200 steps held back"),
            "{e}"
        );
        assert!(parse(&["--source", "live", "--live-capacity", "300"]).is_ok());
    }

    #[test]
    fn resume_falls_back_to_the_init_weights() {
        let p = parse(&["--resume", "--checkpoint-dir", "d", "--init-weights", "w"]).unwrap();
        assert!(p.resume);
        assert_eq!(p.init_weights.as_deref(), Some(std::path::Path::new("w")));
    }

    #[test]
    fn a_live_run_trains_on_its_own_instance_or_on_every_live_instance() {
        let own = [
            "--source",
            "live",
            "--instance",
            "fleet",
            "--iox2-prefix",
            "p_",
        ];
        let plan = parse(&own).unwrap();
        let names = |ipcs: Vec<IpcConfig>| -> Vec<String> {
            assert!(ipcs.iter().all(|i| i.prefix.as_deref() == Some("p_")));
            ipcs.into_iter().map(|i| i.instance).collect()
        };
        assert_eq!(names(plan.live_instances()), ["fleet"]);
        assert!(plan.snapshot_instances().is_empty());
        // Repeated and comma-separated, in order; snapshots go to each one
        // but the trainer's own (which gets them anyway).
        let fleet = [
            &own[..],
            &["--live-instance", "r1,fleet", "--live-instance", "r3"],
        ]
        .concat();
        let plan = parse(&fleet).unwrap();
        assert_eq!(names(plan.live_instances()), ["r1", "fleet", "r3"]);
        assert_eq!(names(plan.snapshot_instances()), ["r1", "r3"]);
        // Not part of the recipe: a resumed fine-tune may train on other robots.
        assert!(!plan.recipe.iter().any(|(k, _)| k.contains("instance")));
        // The other sources train on no instance.
        assert!(parse(&[]).unwrap().live_instances().is_empty());
    }

    #[test]
    fn every_bad_value_names_its_flag() {
        let cases: &[(&[&str], &str)] = &[
            (&["--seq-len", "0"], "--seq-len"),
            (&["--batch", "0"], "--batch"),
            (&["--lr", "0"], "--lr"),
            (&["--lr=-1"], "--lr"),
            (&["--lr", "NaN"], "--lr"),
            (&["--clip-norm", "0"], "--clip-norm"),
            (&["--lr-decay", "cosine", "--iterations", "0"], "--lr-decay"),
            (&["--lr-final", "0.001"], "--lr-final"),
            (&["--lr-decay-from", "10"], "--lr-decay-from"),
            (&["--lr-decay", "linear", "--lr-final", "0"], "--lr-final"),
            (
                &["--lr-decay", "linear", "--lr", "0.1", "--lr-final", "0.2"],
                "--lr-final",
            ),
            (
                &[
                    "--lr-decay",
                    "cosine",
                    "--iterations",
                    "100",
                    "--lr-decay-from",
                    "100",
                ],
                "--lr-decay-from",
            ),
            (&["--dataset-size", "0"], "--dataset-size"),
            (&["--dataset-size", "1000000001"], "--dataset-size"),
            (&["--noise", "2"], "--noise"),
            (
                &["--min-objects", "9", "--max-objects", "3"],
                "--min-objects",
            ),
            (&["--max-objects", "40"], "--max-objects"),
            (&["--grid-width", "0"], "--grid-width"),
            (&["--robot-row", "99"], "--robot-row"),
            (&["--status-interval", "0"], "--status-interval"),
            (
                &["--source", "live", "--live-capacity", "10"],
                "--live-capacity",
            ),
            (&["--gate-window", "19"], "--gate-window"),
            (&["--live-instance", "r1"], "--live-instance"),
            (
                &["--source", "live", "--live-instance", "r1,,r2"],
                "--live-instance",
            ),
            (
                &[
                    "--source",
                    "live",
                    "--live-instance",
                    "r1,r2",
                    "--live-instance",
                    "r1",
                ],
                "--live-instance",
            ),
            (&["--gate-tolerance=-0.1"], "--gate-tolerance"),
            (
                &["--gate-moved-in-tolerance", "2"],
                "--gate-moved-in-tolerance",
            ),
            (&["--gate-max-occupied", "NaN"], "--gate-max-occupied"),
            (&["--gate", "maybe"], "--gate"),
            (&["--optimizer", "rmsprop"], "--optimizer"),
            (&["--resume"], "--checkpoint-dir"),
            (&["--checkpoint-every", "5"], "--checkpoint-dir"),
            (&["--keep-every", "5"], "--checkpoint-dir"),
            (&["--weight-decay=-0.1"], "--weight-decay"),
            (&["--threads", "0"], "--threads"),
            (&["--threads", "2", "--core", "1"], "--threads"),
            (&["--weight-decay", "inf"], "--weight-decay"),
            (&["--positive-weight", "0"], "--positive-weight"),
            (&["--positive-weight", "inf"], "--positive-weight"),
            (&["--blind-weight", "0"], "--blind-weight"),
            (
                &["--target-occupied", "behind", "--mode", "supervised"],
                "--target-occupied",
            ),
            (&["--blind-weight", "NaN"], "--blind-weight"),
            (&["--patch-fraction", "0.2"], "--patch-fraction"),
            (&["--dropout", "none", "--patch-side", "5"], "--patch-side"),
            (
                &["--dropout", "random", "--patch-fraction", "1.5"],
                "--patch-fraction",
            ),
            (
                &["--dropout", "random", "--patch-fraction", "NaN"],
                "--patch-fraction",
            ),
            (
                &["--dropout", "random", "--patch-side", "0"],
                "--patch-side",
            ),
        ];
        for (args, flag) in cases {
            let e = parse(args).unwrap_err().to_string();
            assert!(e.contains(flag), "{args:?}: {e}");
        }
    }

    #[test]
    fn the_recipe_names_sim_settings_only_for_the_sim() {
        let sim = parse(&["--lr", "0.02"]).unwrap();
        let keys: Vec<&str> = sim.recipe.iter().map(|(k, _)| k.as_str()).collect();
        assert!(keys.contains(&"dataset-size") && !keys.contains(&"live-capacity"));
        assert!(sim.recipe.contains(&("lr".into(), "0.02".into())));
        let live = parse(&["--source", "live"]).unwrap();
        let keys: Vec<&str> = live.recipe.iter().map(|(k, _)| k.as_str()).collect();
        assert!(!keys.contains(&"dataset-size") && keys.contains(&"live-capacity"));
    }

    #[test]
    fn weight_decay_is_recorded_only_when_set() {
        let plain = parse(&[]).unwrap();
        assert!(plain.recipe.iter().all(|(k, _)| k != "weight-decay"));
        assert_eq!(plain.trainer.weight_decay, 0.0);
        let decayed = parse(&["--weight-decay", "0.1"]).unwrap();
        assert!(
            decayed
                .recipe
                .contains(&("weight-decay".into(), "0.1".into()))
        );
        assert_eq!(decayed.trainer.weight_decay, 0.1);
    }

    #[test]
    fn patch_flags_set_the_random_dropout_and_are_recorded_only_when_given() {
        let plain = parse(&["--dropout", "random"]).unwrap();
        assert_eq!(
            plain.trainer.dropout,
            DropoutSchedule::Random(RandomDropout::default())
        );
        assert!(plain.recipe.iter().all(|(k, _)| !k.starts_with("patch-")));
        let p = parse(&[
            "--dropout",
            "random",
            "--patch-fraction",
            "0.25",
            "--patch-side",
            "5",
        ])
        .unwrap();
        assert_eq!(
            p.trainer.dropout,
            DropoutSchedule::Random(RandomDropout {
                spatial_fraction: 0.25,
                patch_side: 5,
                ..RandomDropout::default()
            })
        );
        for entry in [("patch-fraction", "0.25"), ("patch-side", "5")] {
            assert!(
                p.recipe.contains(&(entry.0.into(), entry.1.into())),
                "{entry:?}"
            );
        }
    }

    #[test]
    fn ego_motion_is_on_with_the_filters_bounds_and_recorded_only_when_changed() {
        let plain = parse(&[]).unwrap();
        assert_eq!(plain.trainer.ego_motion, EgoConfig::default());
        assert_eq!(plain.trainer.grid, Some(plain.grid));
        let keys = ["ego-motion", "max-pose-jump", "max-pose-jump-deg"];
        assert!(
            plain
                .recipe
                .iter()
                .all(|(k, _)| !keys.contains(&k.as_str()))
        );
        let p = parse(&[
            "--ego-motion",
            "off",
            "--max-pose-jump",
            "0.5",
            "--max-pose-jump-deg",
            "90",
        ])
        .unwrap();
        assert!(!p.trainer.ego_motion.enabled);
        assert_eq!(p.trainer.ego_motion.max_jump_m, 0.5);
        for (k, v) in keys.into_iter().zip(["off", "0.5", "90"]) {
            assert!(p.recipe.contains(&(k.into(), v.into())), "{k}");
        }
        let e = parse(&["--max-pose-jump", "-1"]).unwrap_err().to_string();
        assert!(e.starts_with("Unable to use --max-pose-jump -1"), "{e}");
    }

    #[test]
    fn a_positive_weight_is_recorded_only_when_not_1() {
        let plain = parse(&[]).unwrap();
        assert_eq!(plain.trainer.positive_weight, 1.0);
        assert!(plain.recipe.iter().all(|(k, _)| k != "positive-weight"));
        let p = parse(&["--positive-weight", "2.5"]).unwrap();
        assert_eq!(p.trainer.positive_weight, 2.5);
        assert!(p.recipe.contains(&("positive-weight".into(), "2.5".into())));
    }

    #[test]
    fn behind_targets_are_planned_and_recorded_only_when_asked_for() {
        let plain = parse(&[]).unwrap();
        assert_eq!(plain.target_occupied, TargetOccupied::Official);
        assert!(plain.recipe.iter().all(|(k, _)| k != "target-occupied"));
        let p = parse(&["--target-occupied", "behind"]).unwrap();
        assert_eq!(p.target_occupied, TargetOccupied::Behind);
        assert!(
            p.recipe
                .contains(&("target-occupied".into(), "behind".into()))
        );
        // The live source decodes them too.
        let live = parse(&["--target-occupied", "behind", "--source", "live"]).unwrap();
        assert_eq!(live.target_occupied, TargetOccupied::Behind);
    }

    #[test]
    fn a_blind_weight_is_recorded_only_when_not_1() {
        let plain = parse(&[]).unwrap();
        assert_eq!(plain.trainer.blind_weight, 1.0);
        assert!(plain.recipe.iter().all(|(k, _)| k != "blind-weight"));
        let p = parse(&["--blind-weight", "3"]).unwrap();
        assert_eq!(p.trainer.blind_weight, 3.0);
        assert!(p.recipe.contains(&("blind-weight".into(), "3".into())));
    }

    #[test]
    fn threads_are_recorded_only_when_more_than_one() {
        let one = parse(&["--threads", "1", "--core", "0"]).unwrap();
        assert_eq!(one.trainer.threads, 1);
        assert!(one.recipe.iter().all(|(k, _)| k != "threads"));
        let two = parse(&["--threads", "2"]).unwrap();
        assert_eq!(two.trainer.threads, 2);
        assert!(two.recipe.contains(&("threads".into(), "2".into())));
    }

    #[test]
    fn a_learning_rate_decay_is_recorded_with_its_end() {
        let plain = parse(&[]).unwrap();
        assert_eq!(plain.trainer.lr_schedule, None);
        assert!(
            plain
                .recipe
                .iter()
                .all(|(k, _)| !k.starts_with("lr-") && k != "iterations")
        );
        let p = parse(&[
            "--optimizer",
            "adam",
            "--lr-decay",
            "cosine",
            "--iterations",
            "5000",
            "--lr-decay-from",
            "1000",
            "--lr-final",
            "0.00002",
        ])
        .unwrap();
        assert_eq!(
            p.trainer.lr_schedule,
            Some(LrSchedule::new(Decay::Cosine, 1e-3, 2e-5, 1000, 5000).unwrap())
        );
        for entry in [
            ("lr-decay", "cosine"),
            ("lr-final", "0.00002"),
            ("lr-decay-from", "1000"),
            ("iterations", "5000"),
        ] {
            assert!(
                p.recipe.contains(&(entry.0.into(), entry.1.into())),
                "{entry:?}"
            );
        }
        // Defaults: from the start, down to a tenth.
        let p = parse(&[
            "--optimizer",
            "sgd",
            "--lr-decay",
            "linear",
            "--iterations",
            "10",
        ])
        .unwrap();
        assert_eq!(
            p.trainer.lr_schedule,
            Some(LrSchedule::new(Decay::Linear, 0.9, 0.9 / 10.0, 0, 10).unwrap())
        );
    }

    #[test]
    fn command_lines_are_shell_quoted() {
        let line =
            command_line(["trainer_process", "--out", "my weights.st", "it's"].map(String::from));
        assert_eq!(line, r"trainer_process --out 'my weights.st' 'it'\''s'");
    }
}
