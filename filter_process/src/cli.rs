//! The command line and its validation into a [`Plan`].

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use common::cli::GridArgs;
use common::geometry::GridSpec;
use common::ipc::{IpcArgs, IpcConfig};
use network::kernels::KernelPath;
use network::model::Params;
use network::weight_file;

use crate::bench;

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
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Time whole steps (decode + network) on a pinned core with simulator input.
    Bench(bench::BenchArgs),
}

common::named_values! {
    /// How the step thread waits for the next scan (`--wait`).
    pub enum WaitMode {
        /// Sleep on the scan topic's iceoryx2 event until the publisher notifies:
        /// frees the core between scans, costs a wake-up (tens of µs).
        Block => "block",
        /// Busy-poll the subscriber: lowest latency, burns the whole core.
        Spin => "spin",
    }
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

/// A validated run of the filter: the flags checked, the weights loaded
/// and the kernel path chosen.
#[derive(Debug, Clone)]
pub struct Plan {
    pub ipc: IpcConfig,
    pub grid: GridSpec,
    pub params: Params,
    /// Where the weights came from, for the log.
    pub weights_source: String,
    pub path: KernelPath,
    pub budget_ns: u64,
    pub predict_ahead: u32,
    pub wait: WaitMode,
    pub core: Option<usize>,
    /// SCHED_FIFO priority to request; `None`: don't ask.
    pub fifo_priority: Option<i32>,
    pub status_every: Duration,
    /// Scans to answer before stopping (0 = until SIGINT/SIGTERM).
    pub steps: u64,
}

impl RunArgs {
    /// Checks every flag and loads the weights; the error names the flag
    /// or the file at fault.
    pub fn plan(&self) -> Result<Plan> {
        anyhow::ensure!(
            self.budget_ms.is_finite() && self.budget_ms > 0.0,
            "Unable to use --budget-ms {} since it must be a positive number",
            self.budget_ms
        );
        anyhow::ensure!(
            self.status_every.is_finite() && self.status_every > 0.0,
            "Unable to use --status-every {} since it must be a positive number",
            self.status_every
        );
        let grid = self.grid.spec()?;
        let path = kernel_path(self.simd)?;
        let (params, weights_source) = load_params(self.weights.as_deref(), self.untrained, &grid)?;
        Ok(Plan {
            ipc: IpcConfig::from(&self.ipc),
            grid,
            params,
            weights_source,
            path,
            budget_ns: (self.budget_ms * 1e6) as u64,
            predict_ahead: self.predict_ahead,
            wait: self.wait,
            core: self.core,
            fifo_priority: (self.fifo_priority > 0).then_some(self.fifo_priority),
            status_every: Duration::from_secs_f64(self.status_every),
            steps: self.steps,
        })
    }
}

/// Loads the starting weights and says where they came from.
pub fn load_params(
    weights: Option<&std::path::Path>,
    untrained: bool,
    grid: &GridSpec,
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
            let (p, m) = weight_file::load(path)?;
            (p, m, path.display().to_string())
        }
        None => {
            let (p, m) = weight_file::load_default()?;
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
