//! A training run: where it starts (new, `--init-weights` or a
//! checkpoint), the iteration loop, snapshots, checkpoints and the end.
//!
//! **Exact resumption.** Every random draw of iteration `i` — which
//! sequences, their burn-in, the dropout masks, the live windows — comes
//! from a fresh RNG seeded by `(seed, i)` ([`iteration_rng`]), and the
//! trainer's dropout RNG is reseeded from it before the iteration. So
//! iteration `i` does the same thing whether the run was interrupted before
//! it or not, and a checkpoint needs no RNG state: weights, optimiser state
//! and the iteration counter are enough for a resumed run to produce
//! bit-identical weights (with the simulator source; live data depends on
//! timing).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use network::loss::TargetOccupied;
use network::model::Params;
use network::weight_file::{self, WeightFileMeta};
use rand::{RngCore, SeedableRng};
use rand_pcg::Pcg64Mcg;
use runtime::atomic_file::write_atomically;
use runtime::rt::{RtRequest, prepare_current_thread};
use runtime::shutdown::Shutdown;

use crate::checkpoint::{self, Checkpoint, CheckpointRef, RunState};
use crate::cli::{ExportArgs, Plan, SourcePlan, TrainArgs};
use crate::gate::{Gate, HeldBack, Verdict};
use crate::optim::Optimizer;
use crate::progress::{Log, Progress, Status};
use crate::publish::SnapshotPublisher;
use crate::source::live::{Filled, InstanceCounts, LiveConfig, LiveSource};
use crate::source::recording::RecordingSource;
use crate::source::sim::SimSource;
use crate::train::{Sequence, Trainer, TrainerError};

/// The start of the line the trainer logs once its sources are open and it
/// starts training ("training from iteration N to M on … kernels: recipe"):
/// the launcher and the load test wait for it.
pub const READY_LINE: &str = "training from iteration";

/// SplitMix64's finaliser: a bijective mix of all 64 bits.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The RNG of iteration `iteration` (0-based) of a run seeded `seed`.
pub fn iteration_rng(seed: u64, iteration: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(mix(seed ^ mix(iteration)))
}

/// The loss shown and saved: the mean of all losses for the first
/// [`RunningLoss::WINDOW`] iterations, then an exponential moving average
/// over about as many.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunningLoss {
    pub value: f32,
    pub count: u64,
}

impl RunningLoss {
    pub const WINDOW: u64 = 100;

    pub fn update(&mut self, loss: f32) {
        self.count += 1;
        let weight = 1.0 / self.count.min(Self::WINDOW) as f32;
        self.value += weight * (loss - self.value);
    }
}

/// Why the run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// `--iterations` reached.
    Iterations,
    /// SIGINT or SIGTERM.
    Signal,
}

/// What a run did, for the last line.
#[derive(Debug, Clone)]
pub struct Summary {
    pub start_iteration: u64,
    pub iteration: u64,
    pub loss: f32,
    pub snapshot_version: u64,
    pub seconds: f64,
    pub reason: StopReason,
    /// A live run's scans and windows per instance (`None`: not live).
    pub live: Option<Vec<InstanceCounts>>,
}

impl std::fmt::Display for Summary {
    /// One `key=value` line for scripts; a live run's ends with
    /// `live_instances=[{"instance":…,"scans":…,"windows":…},…]`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let done = self.iteration - self.start_iteration;
        write!(
            f,
            "done iteration={} iterations_this_run={done} loss={:.6} snapshot_version={} seconds={:.3} it_per_s={:.3} reason={}",
            self.iteration,
            self.loss,
            self.snapshot_version,
            self.seconds,
            done as f64 / self.seconds.max(1e-9),
            match self.reason {
                StopReason::Iterations => "iterations",
                StopReason::Signal => "signal",
            }
        )?;
        if let Some(live) = &self.live {
            write!(f, " live_instances={}", InstanceCounts::json(live))?;
        }
        Ok(())
    }
}

/// The data source of a run.
enum Source {
    Sim(Box<SimSource>),
    Live(LiveSource),
    Recording(Box<RecordingSource>),
}

/// The seed of the held-back span's dropout masks: the same at every
/// checkpoint, so the held-back losses of a run compare like with like.
const HELD_BACK_SEED: u64 = 0x4845_4C44_4241_434B;

/// The mean loss of the recordings' held-back windows
/// ([`RecordingSource::held_back`]), scored `batch.len()` windows at a time
/// through the training batch's buffers; `None` when no held-back span holds
/// a whole window.
fn held_back_loss(
    trainer: &mut Trainer,
    source: &RecordingSource,
    batch: &mut [Sequence],
    seq_len: usize,
) -> Result<Option<(f32, usize)>> {
    let windows = source.held_back(seq_len);
    let mut sum = 0.0f64;
    for (chunk_index, chunk) in windows.chunks(batch.len()).enumerate() {
        let sequences = &mut batch[..chunk.len()];
        for (sequence, &draw) in sequences.iter_mut().zip(chunk) {
            source.fill(
                draw,
                &mut sequence.observations,
                sequence.targets.as_deref_mut(),
                sequence.truth.as_deref_mut(),
                Some(&mut sequence.poses),
            );
        }
        let loss = trainer
            .held_out_loss(sequences, HELD_BACK_SEED ^ chunk_index as u64)
            .context("Unable to score the held-back span")?;
        sum += f64::from(loss) * chunk.len() as f64;
    }
    Ok((!windows.is_empty()).then(|| ((sum / windows.len() as f64) as f32, windows.len())))
}

/// Logs the held-back loss at `iteration` when training on recordings.
fn log_held_back(
    source: &Source,
    trainer: &mut Trainer,
    batch: &mut [Sequence],
    seq_len: usize,
    log: &Log,
    iteration: u64,
) -> Result<()> {
    if let Source::Recording(recordings) = source
        && let Some((loss, windows)) = held_back_loss(trainer, recordings, batch, seq_len)?
    {
        log.line(format_args!(
            "held-back loss {loss:.6} over {windows} windows at iteration {iteration}"
        ));
    }
    Ok(())
}

/// Checks that a file can be created next to `path` (the directory is
/// created if missing), so a run fails before training rather than after.
fn check_out_path(path: &Path) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let probe = dir.join(format!(".write-probe-{}", std::process::id()));
    std::fs::create_dir_all(&dir)
        .and_then(|()| write_atomically(&probe, b""))
        .and_then(|()| std::fs::remove_file(&probe))
        .with_context(|| {
            format!(
                "Unable to write --out {} since its directory {} is not writable",
                path.display(),
                dir.display()
            )
        })
}

/// Fails unless `found` (from `what`) is the grid the flags give.
fn check_grid(found: &GridSpec, expected: &GridSpec, what: &str) -> Result<()> {
    if found == expected {
        return Ok(());
    }
    bail!(
        "Unable to use {what} since it is for a {}x{} grid of {} m cells with the robot at row {}, col {}, \
         but --grid-width/--grid-height/--resolution/--robot-row/--robot-col give {}x{} of {} m at row {}, col {}",
        found.width,
        found.height,
        found.resolution,
        found.robot_row,
        found.robot_col,
        expected.width,
        expected.height,
        expected.resolution,
        expected.robot_row,
        expected.robot_col
    )
}

/// Fails unless the checkpoint was trained with the plan's recipe.
fn check_recipe(c: &Checkpoint, plan: &Plan) -> Result<()> {
    for (flag, value) in &plan.recipe {
        match c.recipe.get(flag) {
            Some(saved) if saved == value => {}
            Some(saved) => bail!(
                "Unable to resume from {} since it was trained with --{flag} {saved}, not {value} \
                 (a resumed run continues exactly; to change the recipe, start a new run with --init-weights)",
                c.path.display()
            ),
            None => bail!(
                "Unable to resume from {} since it does not record --{flag}",
                c.path.display()
            ),
        }
    }
    // Settings recorded only when set (e.g. --weight-decay) must not be
    // dropped silently either.
    if let Some((flag, saved)) = c
        .recipe
        .iter()
        .find(|(flag, _)| !plan.recipe.iter().any(|(f, _)| f == *flag))
    {
        bail!(
            "Unable to resume from {} since it was trained with --{flag} {saved}, which this run does not set",
            c.path.display()
        );
    }
    Ok(())
}

/// The trainer and the run state at the start of the run.
fn start(plan: &Plan, log: &Log) -> Result<(Trainer, RunState)> {
    let fresh = RunState {
        iteration: 0,
        snapshot_version: 0,
        running_loss: 0.0,
    };
    if plan.resume {
        let dir = plan.checkpoint_dir.as_deref().expect("clap requires it");
        match checkpoint::latest(dir)? {
            Some(path) => {
                let c = checkpoint::load(&path)?;
                check_grid(
                    &c.grid,
                    &plan.grid,
                    &format!("the checkpoint {}", path.display()),
                )?;
                check_recipe(&c, plan)?;
                let names = plan.trainer.optimizer.slot_names();
                let saved: Vec<&str> = c.slots.iter().map(|(n, _)| n.as_str()).collect();
                if saved != names {
                    bail!(
                        "Unable to resume from {} since it holds optimiser slots {saved:?}, not {names:?}",
                        path.display()
                    );
                }
                let slots = c.slots.into_iter().map(|(_, s)| s).collect();
                let trainer = Optimizer::restore(
                    plan.trainer.optimizer,
                    plan.trainer.clip_norm,
                    c.optimizer_steps,
                    slots,
                    &c.params,
                )
                .and_then(|o| o.with_weight_decay(plan.trainer.weight_decay))
                .map_err(TrainerError::from)
                .and_then(|optimizer| {
                    Trainer::resume(c.params, optimizer, c.state.iteration, plan.trainer)
                })
                .with_context(|| format!("Unable to resume from {}", path.display()))?;

                log.line(format_args!(
                    "resuming from {} at iteration {}",
                    path.display(),
                    c.state.iteration
                ));
                return Ok((trainer, c.state));
            }
            None => log.line(format_args!(
                "no checkpoint in {}: starting a new run",
                dir.display()
            )),
        }
    }
    let params = match &plan.init_weights {
        Some(path) => {
            // The error names the file (once; no second sentence around it).
            let (params, meta) = weight_file::load_arg(path)?;
            check_grid(
                &meta.grid,
                &plan.grid,
                &format!("--init-weights {}", path.display()),
            )?;
            if meta.positive_weight != plan.trainer.positive_weight {
                log.line(format_args!(
                    "note: --init-weights {} was trained with --positive-weight {}, this run uses {}: the output's 0.5 level will move",
                    path.display(),
                    meta.positive_weight,
                    plan.trainer.positive_weight
                ));
            }
            params
        }
        None => Params::init(&plan.grid, plan.seed),
    };
    let trainer = Trainer::new(params, plan.trainer).context("Unable to set up the trainer")?;
    Ok((trainer, fresh))
}

/// The batch buffers: `batch` sequences of `seq_len` steps, with truth grids
/// when supervised. Filled in place every iteration.
fn batch_buffers(plan: &Plan) -> Vec<Sequence> {
    (0..plan.batch)
        .map(|_| Sequence {
            observations: vec![Observation::empty(&plan.grid); plan.seq_len],
            truth: plan
                .supervised()
                .then(|| vec![Occupancy::zeros(&plan.grid); plan.seq_len]),
            targets: plan
                .target_occupied
                .separate_targets()
                .then(|| vec![Observation::empty(&plan.grid); plan.seq_len]),
            // Every source fills them (`None` where a scan has no pose).
            poses: vec![None; plan.seq_len],
        })
        .collect()
}

/// The run's outputs: checkpoints and the final weight file.
struct Outputs<'a> {
    plan: &'a Plan,
    log: Log,
    /// The iteration this run resumed at, if it continued an earlier one.
    resumed_at: Option<u64>,
    /// Iteration of the newest checkpoint written by this run.
    checkpointed: Option<u64>,
}

impl Outputs<'_> {
    fn checkpoint(&mut self, trainer: &Trainer, state: RunState) -> Result<()> {
        let Some(dir) = &self.plan.checkpoint_dir else {
            return Ok(());
        };
        if self.checkpointed == Some(state.iteration) {
            return Ok(());
        }
        let path = checkpoint::save(
            dir,
            &CheckpointRef {
                grid: &self.plan.grid,
                params: trainer.params(),
                optimizer: trainer.optimizer(),
                state,
                recipe: &self.plan.recipe,
                note: &self.plan.command_line,
            },
        )?;
        self.checkpointed = Some(state.iteration);
        self.log.line(format_args!(
            "checkpoint iteration {} written to {}",
            state.iteration,
            path.display()
        ));
        if let Err(e) = checkpoint::prune(dir, checkpoint::KEEP, self.plan.keep_every) {
            self.log
                .line(format_args!("keeping old checkpoints since {e}"));
        }
        Ok(())
    }

    /// The metadata of this run's weights at `state`, with `note`.
    fn meta(&self, state: RunState, note: String) -> WeightFileMeta {
        WeightFileMeta {
            iteration: state.iteration,
            loss: state.running_loss,
            seed: self.plan.seed,
            positive_weight: self.plan.trainer.positive_weight,
            target_occupied: self.plan.target_occupied,
            grid: self.plan.grid,
            note,
        }
    }

    fn final_weights(&self, trainer: &Trainer, state: RunState) -> Result<()> {
        let Some(path) = &self.plan.out else {
            return Ok(());
        };
        // Resumption is exact, so the command without --resume reproduces
        // the weights from scratch (with the simulator source).
        let note = match self.resumed_at {
            Some(k) => format!(
                "{} (resumed at iteration {k}; the same command without --resume trains these weights from scratch)",
                self.plan.command_line
            ),
            None => self.plan.command_line.clone(),
        };
        weight_file::save(path, trainer.params(), &self.meta(state, note))?;
        self.log.line(format_args!(
            "weights of iteration {} written to {}",
            state.iteration,
            path.display()
        ));
        Ok(())
    }

    /// Records the snapshot just published as the gate's incumbent for a
    /// resumed run ([`PUBLISHED_FILE`] in the checkpoint directory).
    fn published(&self, trainer: &Trainer, state: RunState) -> Result<()> {
        let Some(dir) = &self.plan.checkpoint_dir else {
            return Ok(());
        };
        let note = format!(
            "snapshot v{} (iteration {}) of `{}`: the weights the filter runs, for the snapshot gate of a resumed run",
            state.snapshot_version, state.iteration, self.plan.command_line
        );
        weight_file::save(
            &dir.join(PUBLISHED_FILE),
            trainer.params(),
            &self.meta(state, note),
        )?;
        Ok(())
    }
}

/// The last published snapshot's weights, in the checkpoint directory of a
/// gated run: a resumed run's gate compares against them, since they are what
/// the filter runs (the checkpoint's own weights may be a rejected candidate's).
pub const PUBLISHED_FILE: &str = "published.safetensors";

/// The gate's first incumbent: the weights the filter runs before this run
/// publishes. A new run's are its starting weights; a resumed run's, the last
/// snapshot published before it stopped ([`PUBLISHED_FILE`]), or, before any
/// was, the checkpoint's.
fn first_incumbent(plan: &Plan, trainer: &Trainer, resumed: bool, log: &Log) -> Params {
    let published = plan.checkpoint_dir.as_ref().map(|d| d.join(PUBLISHED_FILE));
    match published.filter(|p| resumed && p.exists()) {
        Some(path) => match weight_file::load(&path) {
            Ok((params, meta)) if meta.grid == plan.grid => params,
            Ok(_) => {
                log.line(format_args!(
                    "gate: {} is for another grid; judging against the checkpoint's weights",
                    path.display()
                ));
                trainer.params().clone()
            }
            Err(e) => {
                log.line(format_args!(
                    "gate: judging against the checkpoint's weights since {}",
                    runtime::report::one_line(&e)
                ));
                trainer.params().clone()
            }
        },
        None => trainer.params().clone(),
    }
}

/// Runs the training plan until `--iterations` or `shutdown`.
pub fn run(plan: &Plan, shutdown: &Shutdown) -> Result<Summary> {
    let started = Instant::now();
    let boot_log = Log::plain();
    if let Some(core) = plan.core {
        let report = prepare_current_thread(RtRequest {
            core: Some(core),
            ..RtRequest::default()
        });
        for refusal in &report.refusals {
            boot_log.line(refusal);
        }
    }
    if let Some(dir) = &plan.checkpoint_dir {
        checkpoint::check_writable(dir)?;
    }
    if let Some(out) = &plan.out {
        check_out_path(out)?;
    }
    let (mut trainer, mut state) = start(plan, &boot_log)?;
    let mut progress = Progress::new(state.iteration, plan.iterations, plan.status_interval);
    let log = progress.log();
    let mut outputs = Outputs {
        plan,
        log: log.clone(),
        resumed_at: (state.iteration > 0).then_some(state.iteration),
        checkpointed: None,
    };
    let mut publisher = match plan.publish_every {
        0 => None,
        _ => Some(SnapshotPublisher::open(
            &plan.ipc,
            &plan.snapshot_instances(),
            plan.grid,
            state.snapshot_version,
        )?),
    };
    let mut source = match &plan.source {
        SourcePlan::Sim {
            config,
            dataset_size,
            stationary_below,
        } => Source::Sim(Box::new(
            SimSource::new(config.clone(), *dataset_size, plan.target_occupied)?
                .with_stationary_below(*stationary_below)?,
        )),
        SourcePlan::Live { capacity, .. } => Source::Live(LiveSource::start(
            LiveConfig {
                instances: plan.live_instances(),
                grid: plan.grid,
                capacity: *capacity,
                held_back: plan.gate.map_or(0, |g| g.window),
                supervised: plan.supervised(),
                target_occupied: plan.target_occupied,
            },
            plan.seq_len,
            log.clone(),
        )?),
        SourcePlan::Recording {
            paths,
            topic,
            poses,
            validation_fraction,
        } => {
            let source = RecordingSource::load_with_poses(
                paths,
                topic.as_deref(),
                poses.as_ref(),
                plan.grid,
                plan.seq_len,
                *validation_fraction,
                plan.target_occupied,
                plan.supervised(),
                |line| log.line(line),
            )?;
            log.line(format_args!("recordings: {}", source.summary()));
            Source::Recording(Box::new(source))
        }
    };
    let mut gated = match plan.gate {
        Some(config) => {
            let held_back = match &source {
                Source::Recording(recordings) => recordings.held_back_frames(config.window),
                // Room for the held-back window of every instance.
                Source::Live(live) => {
                    HeldBack::new(&plan.grid, config.window * live.instance_count())
                }
                Source::Sim(_) => HeldBack::new(&plan.grid, config.window),
            };
            log.line(format_args!(
                "snapshot gate on: each snapshot is scored on {} held-back steps against the weights the filter runs and published only if blind F1 >= theirs - {}, moved-in recall >= theirs - {}, unseen cells called occupied <= max({}, {} x theirs)",
                held_back.frames.len(),
                config.f1_tolerance,
                config.moved_in_tolerance,
                config.max_occupied,
                crate::gate::OCCUPIED_FACTOR
            ));
            let incumbent = first_incumbent(plan, &trainer, outputs.resumed_at.is_some(), &log);
            let gate = Gate::new(config, &incumbent, &plan.grid, plan.trainer.ego_motion)?;
            Some((gate, held_back))
        }
        None => None,
    };
    let recipe: Vec<String> = plan
        .recipe
        .iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    log.line(format_args!(
        "{READY_LINE} {} to {} on {} kernels: {}",
        state.iteration,
        if plan.iterations == 0 {
            "SIGINT/SIGTERM".to_string()
        } else {
            plan.iterations.to_string()
        },
        trainer.path().name(),
        recipe.join(" ")
    ));
    let mut batch = batch_buffers(plan);
    log_held_back(
        &source,
        &mut trainer,
        &mut batch,
        plan.seq_len,
        &log,
        state.iteration,
    )?;
    let start_iteration = state.iteration;
    let mut loss = RunningLoss {
        value: state.running_loss,
        count: state.iteration,
    };
    let reason = loop {
        if plan.iterations != 0 && state.iteration >= plan.iterations {
            break StopReason::Iterations;
        }
        if shutdown.requested() {
            break StopReason::Signal;
        }
        let mut rng = iteration_rng(plan.seed, state.iteration);
        trainer.reseed(rng.next_u64());
        let data_started = Instant::now();
        let rejected = gated.as_ref().map_or(0, |(g, _)| g.rejected());
        match &mut source {
            Source::Sim(sim) => {
                for sequence in &mut batch {
                    let draw = sim.draw(&mut rng);
                    sim.generate(
                        draw,
                        &mut sequence.observations,
                        sequence.targets.as_deref_mut(),
                        sequence.truth.as_deref_mut(),
                        Some(&mut sequence.poses),
                    );
                }
            }
            Source::Live(live) => {
                let filled = live.fill_batch(&mut rng, &mut batch, shutdown, |stats| {
                    progress.waiting(state.iteration, format_args!("live data: {stats}"));
                    if let Some(p) = &mut publisher
                        && let Err(e) = p
                            .update_connections()
                            .and_then(|()| p.report_status(state.iteration, true, rejected))
                    {
                        log.line(runtime::report::one_line(&*e));
                    }
                })?;
                if filled == Filled::Stopped {
                    break StopReason::Signal;
                }
            }
            Source::Recording(recordings) => {
                for sequence in &mut batch {
                    let draw = recordings.draw(&mut rng);
                    recordings.fill(
                        draw,
                        &mut sequence.observations,
                        sequence.targets.as_deref_mut(),
                        sequence.truth.as_deref_mut(),
                        Some(&mut sequence.poses),
                    );
                }
            }
        }
        let data = data_started.elapsed();
        let train_started = Instant::now();
        let stats = trainer.train_iteration(&batch).map_err(|e| {
            let hint = match e {
                TrainerError::NonFinite { .. } => " (try a smaller --lr, or --clip-norm)",
                _ => "",
            };
            anyhow!("Unable to run iteration {}{hint}: {e}", state.iteration + 1)
        })?;
        let train = train_started.elapsed();
        state.iteration += 1;
        loss.update(stats.loss);
        state.running_loss = loss.value;
        // A snapshot due is judged first, so that a checkpoint records only
        // a version that will be sent.
        let verdict = match &mut gated {
            Some((gate, held_back))
                if publisher.is_some() && state.iteration.is_multiple_of(plan.publish_every) =>
            {
                if let Source::Live(live) = &source {
                    // Training drew a window from before the held-back
                    // steps, so that instance's ring holds them all.
                    let copied = live.copy_held_back(held_back);
                    debug_assert!(
                        copied,
                        "an iteration ran, so the ring holds the held-back steps"
                    );
                }
                let verdict = gate.check(trainer.params(), held_back)?;
                if let Verdict::Reject(why) = &verdict
                    && let Some(line) = gate.rejection_line(state.iteration, why, Instant::now())
                {
                    log.line(line);
                }
                Some(verdict)
            }
            _ => None,
        };
        let publish = publisher.as_ref().filter(|_| {
            state.iteration.is_multiple_of(plan.publish_every)
                && !matches!(verdict, Some(Verdict::Reject(_)))
        });
        let sending = publish.is_some();
        let rejected = gated.as_ref().map_or(0, |(g, _)| g.rejected());
        if plan.checkpoint_every != 0 && state.iteration.is_multiple_of(plan.checkpoint_every) {
            // A snapshot due now is recorded before it is sent, so a run
            // killed in between resumes past its version instead of sending
            // that version again with other weights (the filter ignores a
            // version it has just seen).
            let recorded = RunState {
                snapshot_version: publish.map_or(state.snapshot_version, |p| p.version() + 1),
                ..state
            };
            outputs.checkpoint(&trainer, recorded)?;
            log_held_back(
                &source,
                &mut trainer,
                &mut batch,
                plan.seq_len,
                &log,
                state.iteration,
            )?;
        }
        if let Some(p) = &mut publisher {
            if sending {
                state.snapshot_version =
                    p.publish(trainer.params(), state.iteration, loss.value)?;
                if gated.is_some() {
                    outputs.published(&trainer, state)?;
                }
            } else {
                p.update_connections()?;
            }
            if let Err(e) = p.report_status(state.iteration, false, rejected) {
                log.line(runtime::report::one_line(&*e));
            }
        }
        let live_counts = match &source {
            Source::Live(live) => live.instance_counts(),
            _ => Vec::new(),
        };
        progress.iteration(&Status {
            iteration: state.iteration,
            loss: loss.value,
            snapshot_version: state.snapshot_version,
            data,
            train,
            scheduled_lr: plan.trainer.lr_schedule.map(|_| trainer.learning_rate()),
            grad_norm: stats.grad_norm,
            rejected_snapshots: rejected,
            last_rejection: gated.as_ref().and_then(|(g, _)| g.last_reason()),
            live: &live_counts,
        });
    };
    progress.finish();
    outputs.checkpoint(&trainer, state)?;
    outputs.final_weights(&trainer, state)?;
    let live = match &source {
        Source::Live(live) => {
            log.line(format_args!("live data: {}", live.stats()));
            Some(live.instance_counts())
        }
        _ => None,
    };
    Ok(Summary {
        start_iteration,
        iteration: state.iteration,
        loss: loss.value,
        snapshot_version: state.snapshot_version,
        seconds: started.elapsed().as_secs_f64(),
        reason,
        live,
    })
}

/// Median time to generate one `steps`-step sequence with the default
/// scenario on `grid`, over `count` sequences of random draws.
pub fn sim_sequence_time(grid: GridSpec, steps: usize, count: usize) -> Result<Duration> {
    let config = simulator::SimConfig {
        grid,
        ..simulator::SimConfig::default()
    };
    let mut source = SimSource::new(config, 10_000, TargetOccupied::Official)?;
    let mut observations = vec![Observation::empty(&grid); steps];
    let mut rng = iteration_rng(0, 0);
    let mut times: Vec<Duration> = (0..count.max(1))
        .map(|_| {
            let draw = source.draw(&mut rng);
            let t = Instant::now();
            source.generate(draw, &mut observations, None, None, None);
            t.elapsed()
        })
        .collect();
    times.sort();
    Ok(times[times.len() / 2])
}

/// Trains: plans `args` (the training flags, with the `command_line` that
/// gave them, for the metadata) and [`run`]s the plan, printing its summary.
pub fn train(args: &TrainArgs, command_line: String) -> Result<()> {
    let plan = args.plan(command_line)?;
    let shutdown = Shutdown::install().context("Unable to install the SIGINT/SIGTERM handlers")?;
    let summary = run(&plan, &shutdown)?;
    Log::plain().line(summary);
    Ok(())
}

/// The weights of a checkpoint as a weight file. The note says where they
/// come from: the checkpoint's iteration and the command of its run.
pub fn export(args: &ExportArgs) -> Result<()> {
    let c = checkpoint::load(&args.checkpoint)?;
    let seed = c
        .recipe
        .get("seed")
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    // Recorded in the recipe only when not 1 (the paper's loss).
    let positive_weight = match c.recipe.get("positive-weight") {
        Some(w) => w.parse().with_context(|| {
            format!(
                "Unable to export {} since its recipe's positive-weight {w:?} is not a number",
                args.checkpoint.display()
            )
        })?,
        None => 1.0,
    };
    // Recorded only when not the official rule.
    let target_occupied = match c.recipe.get("target-occupied") {
        Some(name) => TargetOccupied::from_name(name).with_context(|| {
            format!(
                "Unable to export {} since its recipe's target-occupied {name:?} is not an occupied rule (official or behind)",
                args.checkpoint.display()
            )
        })?,
        None => TargetOccupied::Official,
    };
    let meta = WeightFileMeta {
        iteration: c.state.iteration,
        loss: c.state.running_loss,
        seed,
        positive_weight,
        target_occupied,
        grid: c.grid,
        note: format!(
            "iteration {} of the run `{}` (its checkpoint, exported by trainer_process export)",
            c.state.iteration, c.note
        ),
    };
    weight_file::save(&args.out, &c.params, &meta)?;
    Log::plain().line(format_args!(
        "weights of iteration {} written to {}",
        c.state.iteration,
        args.out.display()
    ));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn iteration_rngs_differ_by_seed_and_iteration_and_repeat() {
        let first = |s, i| iteration_rng(s, i).random::<u64>();
        assert_eq!(first(3, 7), first(3, 7));
        assert_ne!(first(3, 7), first(3, 8));
        assert_ne!(first(3, 7), first(4, 7));
        assert_ne!(first(0, 1), first(1, 0));
    }

    #[test]
    fn running_loss_is_the_mean_then_an_average_over_the_window() {
        let mut l = RunningLoss {
            value: 0.0,
            count: 0,
        };
        for v in [1.0, 2.0, 3.0] {
            l.update(v);
        }
        assert!((l.value - 2.0).abs() < 1e-6);
        for _ in 0..2000 {
            l.update(5.0);
        }
        assert!((l.value - 5.0).abs() < 1e-4);
        l.update(105.0);
        assert!((l.value - 6.0).abs() < 1e-3, "{}", l.value);
    }
}
