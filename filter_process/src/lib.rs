//! `filter_process`: the real-time Deep Tracking filter.
//!
//! Two threads:
//! * the **step thread**, pinned to `--core`, owns the `scan` subscriber and
//!   the `occupancy` publisher and runs [`filter::Filter`] once per scan. It
//!   never allocates, locks or does I/O inside its loop; between two steps it
//!   swaps in a new weight snapshot if one is waiting in the [`mailbox`].
//! * the **monitor thread** (the main thread) subscribes to `weights`,
//!   validates each snapshot off the critical path, posts good ones to the
//!   mailbox, rejects bad ones with one log line and a counter, and prints
//!   the status line.

pub mod bench;
pub mod deadline;
pub mod filter;
pub mod mailbox;
pub mod status;
mod step_loop;

pub use step_loop::READY_LINE;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use common::cli::GridArgs;
use common::ipc::{IpcArgs, IpcConfig};
use common::msg::{Role, RoleState, ScanRejection, StatusMsg, WeightsMsg};
use common::status::StatusPublisher;
use network::kernels::KernelPath;
use network::model::Params;
use network::weights;
use runtime::report::one_line;
use runtime::shutdown::Shutdown;

use filter::Snapshot;
use mailbox::Mailbox;
use status::StatusBoard;

/// The real-time Deep Tracking filter: subscribes to `scan`, runs one RNN
/// step per scan on a pinned core, publishes `occupancy`, and swaps in live
/// `weights` snapshots between steps.
#[derive(Debug, clap::Parser)]
#[command(
    name = "filter_process",
    version,
    about,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Time whole steps (decode + network) on a pinned core with simulator input.
    Bench(bench::BenchArgs),
}

/// The command line `filter_process` parses (for tests that check command
/// lines, such as the README's, against the real definitions).
pub fn command() -> clap::Command {
    <Cli as clap::CommandFactory>::command()
}

/// Runs `filter_process` with `args` (the first is the program name): the
/// binary's `main`, also run by the launcher from its own executable when
/// the `filter_process` binary is not installed beside it.
pub fn main_from(args: impl IntoIterator<Item = String>) -> std::process::ExitCode {
    use clap::Parser;
    let cli = Cli::parse_from(args);
    let result = match cli.command {
        Some(Command::Bench(args)) => bench::run(args),
        None => run(cli.run),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            runtime::log_line!("filter_process: error: {}", one_line(&*e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// How the step thread waits for the next scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WaitMode {
    /// Sleep on the scan topic's iceoryx2 event until the publisher notifies:
    /// frees the core between scans, costs a wake-up (tens of µs).
    Block,
    /// Busy-poll the subscriber: lowest latency, burns the whole core.
    Spin,
}

/// Flags of the filter's main job.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub grid: GridArgs,
    /// Weight file (safetensors). Default: the shipped default weights.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Start from the deterministic untrained initialisation instead of weights.
    #[arg(long, conflicts_with = "weights")]
    pub untrained: bool,
    /// Core to pin the step thread to.
    #[arg(long)]
    pub core: Option<usize>,
    /// Real-time budget per scan, milliseconds: an answer published later
    /// than this after the scan's stamp is a deadline miss.
    #[arg(long, default_value_t = 100.0)]
    pub budget_ms: f64,
    /// Also publish the forecast this many steps ahead (0 = none).
    #[arg(long, default_value_t = 0)]
    pub predict_ahead: u32,
    /// How the step thread waits for scans.
    #[arg(long, value_enum, default_value_t = WaitMode::Block)]
    pub wait: WaitMode,
    /// SCHED_FIFO priority to request for the step thread (0 = don't ask).
    #[arg(long, default_value_t = 50)]
    pub fifo_priority: i32,
    /// Seconds between status lines.
    #[arg(long, default_value_t = 2.0)]
    pub status_every: f64,
    /// Stop after answering this many scans (0 = run until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub steps: u64,
    /// Kernel path to use (default: the best this CPU supports).
    #[arg(long)]
    pub simd: Option<KernelPath>,
}

/// Loads the starting weights and says where they came from.
pub fn load_params(
    weights: Option<&std::path::Path>,
    untrained: bool,
    grid: &common::geometry::GridSpec,
) -> Result<(Params, String)> {
    let untrained_params = || {
        (
            Params::init(grid, 0),
            "UNTRAINED deterministic initialisation (seed 0): outputs are meaningless".to_string(),
        )
    };
    if untrained {
        return Ok(untrained_params());
    }
    let (params, meta, from) = match weights {
        Some(path) => {
            let (p, m) = weights::load(path)?;
            (p, m, path.display().to_string())
        }
        None => {
            let (p, m) = weights::load_default()?;
            (p, m, "the shipped default weights".to_string())
        }
    };
    anyhow::ensure!(
        meta.grid == *grid,
        "Unable to run the weights from {from} since they were trained for {:?} and the filter runs {:?}",
        meta.grid,
        grid
    );
    Ok((
        params,
        format!(
            "{from} (iteration {}, loss {:.4})",
            meta.iteration, meta.loss
        ),
    ))
}

/// Picks the kernel path: `--simd` if this CPU supports it, else the best.
pub fn kernel_path(requested: Option<KernelPath>) -> Result<KernelPath> {
    match requested {
        None => Ok(KernelPath::detect()),
        Some(p) if KernelPath::available().contains(&p) => Ok(p),
        Some(p) => anyhow::bail!(
            "Unable to use --simd {p} since this CPU supports only {:?}",
            KernelPath::available()
        ),
    }
}

/// Runs the filter until SIGINT/SIGTERM or `--steps`.
pub fn run(args: RunArgs) -> Result<()> {
    anyhow::ensure!(
        args.budget_ms.is_finite() && args.budget_ms > 0.0,
        "Unable to use --budget-ms {} since it must be a positive number",
        args.budget_ms
    );
    anyhow::ensure!(
        args.status_every.is_finite() && args.status_every > 0.0,
        "Unable to use --status-every {} since it must be a positive number",
        args.status_every
    );
    let grid = args.grid.spec()?;
    let path = kernel_path(args.simd)?;
    let (params, source) = load_params(args.weights.as_deref(), args.untrained, &grid)?;
    runtime::log_line!(
        "filter: weights: {source}; kernels: {path}; grid {}x{}",
        grid.width,
        grid.height
    );
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    let ipc = IpcConfig::from(&args.ipc);
    let board = Arc::new(StatusBoard::default());
    let mailbox = Arc::new(Mailbox::<Snapshot>::default());

    let step_thread = step_loop::spawn(step_loop::StepConfig {
        ipc: ipc.clone(),
        grid,
        params,
        path,
        predict_ahead: args.predict_ahead,
        budget_ns: (args.budget_ms * 1e6) as u64,
        wait: args.wait,
        core: args.core,
        fifo_priority: (args.fifo_priority > 0).then_some(args.fifo_priority),
        max_steps: args.steps,
        board: Arc::clone(&board),
        mailbox: Arc::clone(&mailbox),
        shutdown: shutdown.clone(),
    })?;

    let monitor = monitor(
        &ipc,
        &grid,
        &args,
        &board,
        &mailbox,
        &shutdown,
        &step_thread,
    );
    shutdown.request();
    let summary = step_thread
        .join()
        .map_err(|_| anyhow::anyhow!("Unable to finish since the step thread panicked"))??;
    monitor?;
    runtime::log::result_line(format_args!("{summary}"));
    runtime::log_line!("filter: stopped: {summary}");
    Ok(())
}

/// Logs the first rejected scan of each reason once, with how many of
/// that reason there have been: every kind of bad input is named, not just
/// the first one ever seen.
fn log_first_rejections(
    now: &status::StatusSnapshot,
    logged: &mut [bool; common::msg::SCAN_REJECTION_REASONS],
) {
    for reason in ScanRejection::ALL {
        let i = reason.index();
        if !logged[i]
            && let Some(e) = step_loop::first_scan_error(i)
        {
            logged[i] = true;
            runtime::log_line!(
                "filter: rejected {} scans for {} so far; first: {e}",
                now.rejections[i],
                reason.name()
            );
        }
    }
}

/// The `status` message of a board reading; `waiting` when no scan was
/// answered since the last status.
fn status_msg(now: &status::StatusSnapshot, waiting: bool) -> StatusMsg {
    StatusMsg {
        state: if waiting {
            RoleState::Waiting
        } else {
            RoleState::Running
        } as u32,
        realtime: u32::from(now.realtime),
        total: now.steps,
        step_p50_ns: (now.p50_us * 1e3) as u64,
        step_p99_ns: (now.p99_us * 1e3) as u64,
        step_max_ns: (now.max_us * 1e3) as u64,
        misses: now.misses,
        gaps: now.gaps,
        resets: now.resets,
        rejections: now.rejections,
        stamps_flagged: now.stamps_flagged,
        rejected_snapshots: now.rejected_snapshots,
        weights_version: now.weights_version,
        weights_run_id: now.weights_run_id,
        ..StatusMsg::default()
    }
}

/// The main thread's work: weight snapshots, status lines and `status` messages.
fn monitor(
    ipc: &IpcConfig,
    grid: &common::geometry::GridSpec,
    args: &RunArgs,
    board: &StatusBoard,
    mailbox: &Mailbox<Snapshot>,
    shutdown: &Shutdown,
    step_thread: &std::thread::JoinHandle<Result<String>>,
) -> Result<()> {
    let node = ipc.node("filter_monitor")?;
    let weights_sub = ipc.subscriber::<WeightsMsg>(&node)?;
    let weights_listener = ipc.listener(&node, common::ipc::Topic::Weights)?;
    let mut status_publisher = StatusPublisher::open(ipc, &node, Role::Filter)?;
    let status_every = Duration::from_secs_f64(args.status_every);
    let mut next_status = Instant::now() + status_every;
    let mut previous = board.snapshot();
    let mut previous_at = Instant::now();
    let mut spare: Option<Box<Snapshot>> = None;
    // (trainer run id, version) of the last snapshot handled: versions
    // restart with every trainer run, so the pair names a snapshot.
    let mut last_seen = (0u64, 0u64);
    let mut reasons_logged = [false; common::msg::SCAN_REJECTION_REASONS];
    let mut flagged_stamp_logged = false;
    while !shutdown.requested() && !step_thread.is_finished() {
        // Free (or keep for reuse) snapshots the step thread is done with.
        if let Some(back) = mailbox.reclaim() {
            spare = Some(back);
        }
        while let Some(sample) = weights_sub.receive().context("Unable to receive weights")? {
            if (sample.run_id, sample.version) == last_seen {
                continue; // the history sample we already handled
            }
            last_seen = (sample.run_id, sample.version);
            let mut slot = spare.take().unwrap_or_else(|| {
                Box::new(Snapshot {
                    params: Params::zeros(grid),
                    version: 0,
                    run_id: 0,
                })
            });
            match weights::read_snapshot(&sample, grid, &mut slot.params) {
                Ok(_) => {
                    slot.version = sample.version;
                    slot.run_id = sample.run_id;
                    if let Some(stale) = mailbox.post(slot) {
                        spare = Some(stale);
                    }
                }
                Err(e) => {
                    StatusBoard::add(&board.rejected_snapshots, 1);
                    runtime::log_line!(
                        "filter: rejected weights snapshot: {e}; keeping weights v{}",
                        board.snapshot().weights_version
                    );
                    spare = Some(slot);
                }
            }
        }
        if Instant::now() >= next_status {
            let now = board.snapshot();
            runtime::log_line!(
                "{}",
                now.line(&previous, previous_at.elapsed().as_secs_f64())
            );
            log_first_rejections(&now, &mut reasons_logged);
            if !flagged_stamp_logged
                && let Some((seq, stamp, at)) = step_loop::first_flagged_stamp()
            {
                flagged_stamp_logged = true;
                runtime::log_line!(
                    "filter: scan seq {seq} has stamp {stamp} ns, outside [now - {} s, now + {} ms] of this host's CLOCK_MONOTONIC (now {at} ns): answered, but its age cannot be judged; counted as stamps flagged",
                    deadline::STAMP_PAST_WINDOW_NS / 1_000_000_000,
                    deadline::STAMP_FUTURE_SLACK_NS / 1_000_000
                );
            }
            previous = now;
            previous_at = Instant::now();
            next_status += status_every;
        }
        if status_publisher.due() {
            let now = board.snapshot();
            let waiting = now.steps == status_publisher.last_total();
            if let Err(e) = status_publisher.publish(status_msg(&now, waiting)) {
                runtime::log_line!("filter: {e}");
            }
        }
        common::ipc::wait_for_notification(&weights_listener, Duration::from_millis(50))
            .context("Unable to wait for weights")?;
    }
    let last = StatusMsg {
        state: RoleState::Stopping as u32,
        ..status_msg(&board.snapshot(), false)
    };
    if let Err(e) = status_publisher.publish(last) {
        runtime::log_line!("filter: {e}");
    }
    Ok(())
}
