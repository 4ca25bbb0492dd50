//! The command line and its validation into a [`Plan`].

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use common::cli::{CoreArgs, GridOverrideArgs, grid_flags};
use common::config::ConfigArgs;
use common::geometry::GridSpec;
use common::ipc::{IpcArgs, IpcConfig};
use network::kernels::KernelPath;
use network::model::Params;
use network::weight_file;

use crate::bench;
use crate::ego::EgoConfig;
use crate::gaps::GapConfig;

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
        /// Sleep on the event until --warm-up-us before the next scan is due
        /// (the scanner's period: --scan-period-ms or learned from the
        /// stamps), then keep the core's vector units busy until it comes:
        /// the step as fast as in a hot loop, for up to 2 x --warm-up-us of
        /// the core per scan.
        Hybrid => "hybrid",
    }
}

pub use common::cli::EgoMotionMode;

/// Flags of the filter's main job.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub ipc: IpcArgs,
    /// The grid: the weights' own unless flags replace parts of it (only
    /// the resolution and the robot's cell can differ from the weights').
    #[command(flatten)]
    pub grid: GridOverrideArgs,
    /// Weights: a built-in name (default|people-indoor, compiled in) or a
    /// safetensors file; a built-in name always means the built-in (write
    /// ./default for a file called default). Default: the shipped default
    /// weights.
    #[arg(long, value_name = "default|people-indoor|PATH")]
    pub weights: Option<PathBuf>,
    /// Start from the deterministic untrained initialisation instead of weights.
    #[arg(long, conflicts_with = "weights")]
    pub untrained: bool,
    /// The step thread's core.
    #[command(flatten)]
    pub core: CoreArgs,
    /// Real-time budget per scan, milliseconds: an answer published later
    /// than this after the scan's stamp is a deadline miss.
    #[arg(long, allow_negative_numbers = true, default_value_t = 100.0)]
    pub budget_ms: f64,
    /// Also publish the forecast this many steps ahead (0 = none).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub predict_ahead: u32,
    /// How the step thread waits for scans.
    #[arg(long, value_enum, default_value_t = WaitMode::Block)]
    pub wait: WaitMode,
    /// With --wait hybrid: how long before (and after) each expected scan
    /// the core is kept warm, microseconds [default: 1500].
    #[arg(long, value_name = "US")]
    pub warm_up_us: Option<u64>,
    /// SCHED_FIFO priority to request for the step thread (0 = don't ask).
    #[arg(long, allow_negative_numbers = true, default_value_t = 50)]
    pub fifo_priority: i32,
    /// Seconds between status lines.
    ///
    /// A status line, the `status` topic and the summary JSON printed at
    /// the end count: misses, answers sent later than --budget-ms after
    /// their scan's stamp, split into late input (the scan was already
    /// older than the budget when the filter received it: the publisher,
    /// the transport or a backlog of earlier scans was slow, and no faster
    /// step helps) and slow step (it arrived in time; decode, network, send
    /// and notify overran); gaps, scans missing between two answered ones
    /// (the seq jumped forward); resets, times the belief was reset to its
    /// learned initial state, forgetting what it tracked: on a scan with the
    /// reset flag (a new episode, scanner restart or replay rewind, as its
    /// publisher says), a scan of another episode id, a seq that did not
    /// move forward (repeated or went back: a restarted publisher), or a
    /// seq jump of more than 1,000,000 scans (a restarted or foreign
    /// stream), a scan pose that jumped beyond --max-pose-jump (a
    /// relocalisation), or an outage of more than --max-gap-steps missed
    /// scans; gap fill, the empty steps run for missed scans (--gap-fill)
    /// and the outages that reset instead. Rejected scans and weight swaps
    /// do not reset it. The ready
    /// line and the summary say whether the --core pinning and the
    /// SCHED_FIFO priority were granted.
    // `--status-every`: the old spelling, still accepted (hidden).
    #[arg(long, alias = "status-every", default_value_t = 2.0)]
    pub status_interval: f64,
    /// Stop after answering this many scans (0 = run until SIGINT/SIGTERM).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub steps: u64,
    /// Kernel path to use (default: the best this CPU supports).
    #[arg(long)]
    pub simd: Option<KernelPath>,
    /// Ego-motion compensation: keep the belief attached to the world as
    /// the scanner moves, from the poses the scans carry.
    #[arg(long, value_enum, default_value_t = EgoMotionMode::On)]
    pub ego_motion: EgoMotionMode,
    #[command(flatten)]
    pub pose_jump: PoseJumpArgs,
    #[command(flatten)]
    pub gap_fill: GapFillArgs,
}

/// Scans the stream missed (a `seq` jump, or stamps more than 1.5 scan
/// periods apart) are run as empty observations before the next scan, so
/// the belief keeps the world's pace; an outage of more than
/// --max-gap-steps scans resets the belief instead (one log line). The
/// status line counts both (gap fill). A regular stream, jitter included,
/// steps exactly as with --gap-fill off.
#[derive(Debug, Clone, clap::Args)]
pub struct GapFillArgs {
    /// Fill missed scans with empty steps (off: only count them as gaps).
    #[arg(long, value_enum, default_value_t = GapFillMode::On)]
    pub gap_fill: GapFillMode,
    /// Most missed scans filled; a longer outage resets the belief.
    #[arg(long, default_value_t = 10, value_name = "N")]
    pub max_gap_steps: u64,
    /// The scanner's period, milliseconds (default: the median interval of
    /// the scans' stamps).
    #[arg(long, value_name = "MS")]
    pub scan_period_ms: Option<f64>,
}

common::named_values! {
    /// Whether missed scans are run as empty steps (`--gap-fill`).
    pub enum GapFillMode {
        /// Run them (at most --max-gap-steps; a longer outage resets).
        On => "on",
        /// Only count them as gaps.
        Off => "off",
    }
}

impl GapFillArgs {
    pub fn config(&self) -> Result<GapConfig> {
        let period_ns = match self.scan_period_ms {
            None => None,
            Some(ms) => {
                anyhow::ensure!(
                    ms.is_finite() && ms > 0.0 && ms * 1e6 >= 1.0,
                    "Unable to use --scan-period-ms {ms} since it must be a positive number of milliseconds"
                );
                Some((ms * 1e6).round() as u64)
            }
        };
        Ok(GapConfig {
            enabled: self.gap_fill == GapFillMode::On,
            max_steps: self.max_gap_steps,
            period_ns,
        })
    }
}

/// The bounds beyond which a pose change is a jump (a relocalisation), not
/// motion: the belief is reset, one log line says so, and the reset is
/// counted in the status line's resets.
#[derive(Debug, Clone, clap::Args)]
pub struct PoseJumpArgs {
    /// Largest translation between two posed scans, metres.
    #[arg(long, default_value_t = 2.0, value_name = "M")]
    pub max_pose_jump: f64,
    /// Largest rotation between two posed scans, degrees.
    #[arg(long, default_value_t = 45.0, value_name = "DEG")]
    pub max_pose_jump_deg: f64,
}

impl PoseJumpArgs {
    /// The ego-motion settings, `enabled` as given.
    pub fn config(&self, enabled: bool) -> Result<EgoConfig> {
        Ok(EgoConfig::from_flags(
            enabled,
            self.max_pose_jump,
            self.max_pose_jump_deg,
        )?)
    }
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
    /// `--wait hybrid`'s warm-up window on either side of an expected scan.
    pub warm_up: Duration,
    pub core: Option<usize>,
    /// SCHED_FIFO priority to request; `None`: don't ask.
    pub fifo_priority: Option<i32>,
    pub status_interval: Duration,
    /// Scans to answer before stopping (0 = until SIGINT/SIGTERM).
    pub steps: u64,
    pub ego: EgoConfig,
    pub gap_fill: GapConfig,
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
            self.status_interval.is_finite() && self.status_interval > 0.0,
            "Unable to use --status-interval {} since it must be a positive number",
            self.status_interval
        );
        let warm_up = warm_up(self.wait, self.warm_up_us)?;
        let core = self.core.check()?;
        let path = kernel_path(self.simd)?;
        let (grid, params, weights_source) =
            load_params(self.weights.as_deref(), self.untrained, &self.grid)?;
        Ok(Plan {
            ipc: IpcConfig::from(&self.ipc),
            grid,
            params,
            weights_source,
            path,
            budget_ns: (self.budget_ms * 1e6) as u64,
            predict_ahead: self.predict_ahead,
            wait: self.wait,
            warm_up,
            core,
            fifo_priority: (self.fifo_priority > 0).then_some(self.fifo_priority),
            status_interval: Duration::from_secs_f64(self.status_interval),
            steps: self.steps,
            ego: self
                .pose_jump
                .config(self.ego_motion == EgoMotionMode::On)?,
            gap_fill: self.gap_fill.config()?,
        })
    }
}

/// The longest `--warm-up-us`: a tenth of a second, beyond any scanner's
/// need (the measured need is 1.5–2 ms).
pub const MAX_WARM_UP_US: u64 = 100_000;

/// `--wait hybrid`'s warm-up window from `--warm-up-us`, which only that
/// mode takes.
pub fn warm_up(wait: WaitMode, warm_up_us: Option<u64>) -> Result<Duration> {
    match (wait, warm_up_us) {
        (WaitMode::Hybrid, None) => Ok(Duration::from_micros(crate::wake::DEFAULT_WARM_UP_US)),
        (WaitMode::Hybrid, Some(us)) => {
            anyhow::ensure!(
                (1..=MAX_WARM_UP_US).contains(&us),
                "Unable to use --warm-up-us {us} since it must be between 1 and {MAX_WARM_UP_US} microseconds"
            );
            Ok(Duration::from_micros(us))
        }
        (_, None) => Ok(Duration::ZERO),
        (other, Some(_)) => anyhow::bail!(
            "Unable to use --warm-up-us with --wait {} since only --wait hybrid warms the core up before a scan",
            other.name()
        ),
    }
}

/// Loads the starting weights and the grid they run on, and says where
/// they came from. The grid is the weight file's (the default grid for
/// `--untrained`) with the flags given applied. The weights fix the cell
/// counts (their learned initial belief has that shape), so other
/// `--grid-width/--grid-height` are refused; the network is convolutional,
/// so another resolution or robot cell runs, with a note in the source.
pub fn load_params(
    weights: Option<&std::path::Path>,
    untrained: bool,
    flags: &GridOverrideArgs,
) -> Result<(GridSpec, Params, String)> {
    let grid_of = |base: GridSpec| {
        flags.spec(base).map_err(|e| {
            anyhow::anyhow!("Unable to start since {} is invalid: {e}", grid_flags(&e))
        })
    };
    if untrained {
        let grid = grid_of(GridSpec::default())?;
        return Ok((
            grid,
            Params::init(&grid, 0),
            "UNTRAINED deterministic initialisation (seed 0): outputs are meaningless".to_string(),
        ));
    }
    let named = weights.map_or(
        weight_file::WeightsArg::BuiltIn(weight_file::BuiltIn::DEFAULT),
        weight_file::resolve,
    );
    let (params, meta) = named.load()?;
    let from = named.describe();
    let trained = meta.grid;
    let grid = grid_of(trained)?;
    anyhow::ensure!(
        (grid.width, grid.height) == (trained.width, trained.height),
        "Unable to run the weights from {from} on a {}x{} grid since they were trained for {}x{} cells \
         (their initial belief has that shape): drop --grid-width/--grid-height to run their grid, \
         or pass weights trained for {}x{}",
        grid.width,
        grid.height,
        trained.width,
        trained.height,
        grid.width,
        grid.height
    );
    let mut source = format!(
        "{from} (iteration {}, loss {:.4})",
        meta.iteration, meta.loss
    );
    if grid != trained {
        source.push_str(&format!(
            ", trained at {} m cells with the robot at row {}, col {}, run at {} m, row {}, col {}",
            trained.resolution,
            trained.robot_row,
            trained.robot_col,
            grid.resolution,
            grid.robot_row,
            grid.robot_col
        ));
    }
    Ok((grid, params, source))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn flags(args: &[&str]) -> GridOverrideArgs {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            grid: GridOverrideArgs,
        }
        let argv = std::iter::once("filter_process").chain(args.iter().copied());
        <Cli as clap::Parser>::try_parse_from(argv).unwrap().grid
    }

    #[test]
    fn the_warm_up_window_is_hybrids_own_and_bounded() {
        let us = |d: Duration| d.as_micros() as u64;
        assert_eq!(
            us(warm_up(WaitMode::Hybrid, None).unwrap()),
            crate::wake::DEFAULT_WARM_UP_US
        );
        assert_eq!(us(warm_up(WaitMode::Hybrid, Some(700)).unwrap()), 700);
        assert_eq!(warm_up(WaitMode::Block, None).unwrap(), Duration::ZERO);
        for (wait, given, needle) in [
            (WaitMode::Hybrid, 0, "between 1 and 100000"),
            (WaitMode::Hybrid, MAX_WARM_UP_US + 1, "between 1 and 100000"),
            (
                WaitMode::Block,
                500,
                "with --wait block since only --wait hybrid",
            ),
            (
                WaitMode::Spin,
                500,
                "with --wait spin since only --wait hybrid",
            ),
        ] {
            let e = warm_up(wait, Some(given)).unwrap_err().to_string();
            assert!(e.contains(needle), "{e}");
        }
    }

    #[test]
    fn a_built_in_name_runs_its_own_grid_and_the_help_lists_the_names() {
        let named = weight_file::BuiltIn::PEOPLE_INDOOR;
        let (_, meta) = named.load().unwrap();
        let (grid, params, source) =
            load_params(Some(std::path::Path::new(named.name)), false, &flags(&[])).unwrap();
        assert_eq!(grid, meta.grid);
        assert_eq!(params, named.load().unwrap().0);
        assert!(source.starts_with(&named.describe()), "{source}");
        let flag = format!("--weights <{}|PATH>", weight_file::BUILT_IN_NAMES);
        let mut cli = <Cli as clap::CommandFactory>::command();
        assert!(cli.render_long_help().to_string().contains(&flag));
        let bench = cli.find_subcommand_mut("bench").unwrap();
        assert!(bench.render_long_help().to_string().contains(&flag));
    }

    #[test]
    fn the_status_interval_keeps_its_old_spelling_hidden() {
        let parse = |argv: &[&str]| {
            let argv = std::iter::once("filter_process").chain(argv.iter().copied());
            <Cli as clap::Parser>::try_parse_from(argv).unwrap().run
        };
        assert_eq!(parse(&["--status-interval", "0.5"]).status_interval, 0.5);
        assert_eq!(parse(&["--status-every", "0.25"]).status_interval, 0.25);
        let help = <Cli as clap::CommandFactory>::command()
            .render_long_help()
            .to_string();
        assert!(help.contains("--status-interval"), "{help}");
        assert!(!help.contains("--status-every"), "{help}");
    }

    #[test]
    fn the_help_says_what_misses_and_resets_count() {
        let help = <Cli as clap::CommandFactory>::command()
            .render_long_help()
            .to_string();
        let help = help.split_whitespace().collect::<Vec<_>>().join(" ");
        for words in [
            "split into late input",
            "and slow step",
            "resets, times the belief was reset",
            "a scan with the reset flag",
            "a seq that did not move forward",
            "seq jump of more than 1,000,000 scans",
            "a scan pose that jumped beyond --max-pose-jump",
        ] {
            assert!(help.contains(words), "{words:?} in {help}");
        }
        assert_eq!(
            crate::filter::MAX_SEQ_GAP,
            1_000_000,
            "the help states the limit"
        );
    }

    /// The plan of `filter_process --untrained ARGS`.
    fn run(args: &[&str]) -> Result<Plan> {
        let argv = ["filter_process", "--untrained"]
            .into_iter()
            .chain(args.iter().copied());
        <Cli as clap::Parser>::try_parse_from(argv)
            .unwrap()
            .run
            .plan()
    }

    #[test]
    fn ego_motion_is_on_by_default_and_bad_jump_bounds_name_their_flag() {
        assert_eq!(run(&[]).unwrap().ego, EgoConfig::default());
        let off = run(&[
            "--ego-motion",
            "off",
            "--max-pose-jump",
            "0.5",
            "--max-pose-jump-deg",
            "90",
        ])
        .unwrap()
        .ego;
        assert!(!off.enabled);
        assert_eq!(off.max_jump_m, 0.5);
        assert!((off.max_jump_yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        for (flag, value) in [
            ("--max-pose-jump", "0"),
            ("--max-pose-jump", "NaN"),
            ("--max-pose-jump-deg", "181"),
            ("--max-pose-jump-deg", "-1"),
        ] {
            let e = run(&[&format!("{flag}={value}")]).unwrap_err().to_string();
            assert!(
                e.starts_with(&format!("Unable to use {flag} {value}")),
                "{e}"
            );
        }
    }

    #[test]
    fn gap_fill_is_on_by_default_and_a_bad_period_names_its_flag() {
        assert_eq!(run(&[]).unwrap().gap_fill, GapConfig::default());
        let set = run(&[
            "--gap-fill",
            "off",
            "--max-gap-steps",
            "3",
            "--scan-period-ms",
            "25",
        ])
        .unwrap()
        .gap_fill;
        assert_eq!(
            set,
            GapConfig {
                enabled: false,
                max_steps: 3,
                period_ns: Some(25_000_000),
            }
        );
        for value in ["0", "-1", "NaN", "inf"] {
            let e = run(&[&format!("--scan-period-ms={value}")])
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with(&format!("Unable to use --scan-period-ms {value}")),
                "{e}"
            );
        }
    }

    #[test]
    fn without_grid_flags_the_filter_runs_the_weights_grid() {
        let (_, meta) = weight_file::load_default().unwrap();
        let (grid, _, source) = load_params(None, false, &flags(&[])).unwrap();
        assert_eq!(grid, meta.grid);
        assert!(!source.contains("run at"), "{source}");
        // The same values spelled out change nothing.
        let g = meta.grid;
        let (same, ..) = load_params(
            None,
            false,
            &flags(&[
                "--grid-width",
                &g.width.to_string(),
                "--grid-height",
                &g.height.to_string(),
                "--resolution",
                &g.resolution.to_string(),
            ]),
        )
        .unwrap();
        assert_eq!(same, g);
    }

    #[test]
    fn another_resolution_or_robot_cell_runs_with_a_note_and_other_cell_counts_are_refused() {
        let (_, meta) = weight_file::load_default().unwrap();
        let (grid, _, source) = load_params(
            None,
            false,
            &flags(&["--resolution", "0.25", "--robot-row", "25"]),
        )
        .unwrap();
        assert_eq!((grid.resolution, grid.robot_row), (0.25, 25));
        assert_eq!(
            (grid.width, grid.height),
            (meta.grid.width, meta.grid.height)
        );
        assert!(source.contains("run at 0.25 m, row 25"), "{source}");
        let e = load_params(None, false, &flags(&["--grid-width", "40"])).unwrap_err();
        let e = e.to_string();
        assert!(
            e.contains("40x50 grid") && e.contains("drop --grid-width/--grid-height"),
            "{e}"
        );
        let e = load_params(None, false, &flags(&["--robot-row", "99"])).unwrap_err();
        assert!(e.to_string().contains("--robot-row/--robot-col"), "{e}");
    }

    #[test]
    fn untrained_weights_take_the_flags_over_the_default_grid() {
        let (grid, params, _) = load_params(
            None,
            true,
            &flags(&[
                "--grid-width",
                "16",
                "--grid-height",
                "16",
                "--robot-row",
                "13",
                "--robot-col",
                "8",
            ]),
        )
        .unwrap();
        assert_eq!((grid.width, grid.height, grid.robot_row), (16, 16, 13));
        assert_eq!(params.grid_size(), (16, 16));
    }
}
