//! `filter_process bench`: times whole steps (decode + network, plus the
//! forecast if asked) on a pinned core, and prints the percentiles; `--json`
//! prints one [`FilterBench`] for scripts.
//!
//! The input is a synthetic scan stream (`SyntheticScans`), not the
//! simulator: a step's cost depends on the grid and the beam count, never on
//! the ranges (decoding is a per-cell table lookup, the network is dense), so
//! the real-time filter need not link a simulator to measure itself.
//!
//! `--ego-motion` times the steps a second time with a pose per scan that
//! moves the scanner ([`MOVING_SPEED_M_S`] forward while turning at
//! [`MOVING_TURN_RAD_S`], at [`MOVING_RATE_HZ`]): every step then plans and
//! resamples the belief, where the first run (no poses) takes the warp's
//! stationary path.

use std::path::PathBuf;

use anyhow::{Context, Result};
use common::cli::GridOverrideArgs;
use common::msg::{ScanMsg, ScanPose};
use common::summary::{EgoMotionBench, FilterBench, sorted_keys_json};
use network::kernels::KernelPath;
use runtime::clock::now_ns;
use runtime::latency::{LatencyHistogram, Percentiles};
use runtime::rt::{RtRequest, prepare_current_thread};

use crate::filter::Filter;

#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Core to pin the benchmark thread to.
    #[arg(long, allow_negative_numbers = true)]
    pub core: Option<usize>,
    /// Timed steps (after 200 warm-up steps).
    #[arg(long, allow_negative_numbers = true, default_value_t = 5000)]
    pub steps: u64,
    /// Kernel path (default: the best this CPU supports).
    #[arg(long)]
    pub simd: Option<KernelPath>,
    /// Weights: a built-in name (default|people-indoor) or a safetensors
    /// file (default: the shipped default weights). The step's cost
    /// does not depend on the values; this only makes the run realistic.
    #[arg(long, value_name = "default|people-indoor|PATH")]
    pub weights: Option<PathBuf>,
    /// Time the deterministic untrained initialisation instead of weights,
    /// on any grid the flags give (weights fix the cell counts; the step's
    /// cost does not depend on the values): the cost at other grid sizes.
    #[arg(long, conflicts_with = "weights")]
    pub untrained: bool,
    /// Also time an n-step forecast per step.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub predict_ahead: u32,
    /// Scans missed before every timed one (its `seq` jumps by N + 1), so
    /// each timed answer runs N empty steps first (`--gap-fill`); at most
    /// the filter's default --max-gap-steps.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub gap_steps: u64,
    /// Seed of the synthetic input's object layout.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub seed: u64,
    /// Also time the steps with a moving scanner (a pose per scan), so that
    /// every step resamples the belief.
    #[arg(long)]
    pub ego_motion: bool,
    /// Pace the steps like a scanner at N Hz (the thread sleeps until each
    /// scan is due, as a deployed filter waits for its next scan) instead of
    /// back to back: the step as deployed, caches and idle states included.
    #[arg(long, value_name = "N")]
    pub rate_hz: Option<f64>,
    /// With --rate-hz: sleep only until this many microseconds before each
    /// scan is due and spin the rest (a hybrid wait), to measure what the
    /// sleep itself costs the step.
    #[arg(long, value_name = "US", requires = "rate_hz", default_value_t = 0)]
    pub spin_us: u64,
    /// With --rate-hz: wait as `--wait hybrid` does, sleeping until this
    /// many microseconds before each scan is due and running the filter's
    /// warm-up bursts from then until it comes.
    #[arg(
        long,
        value_name = "US",
        requires = "rate_hz",
        conflicts_with = "spin_us"
    )]
    pub warm_up_us: Option<u64>,
    /// The grid (the weights' unless flags replace parts of it).
    #[command(flatten)]
    pub grid: GridOverrideArgs,
}

const WARMUP_STEPS: u64 = 200;

/// The moving scanner of `--ego-motion`: walking pace, a slow turn, a
/// typical scanner's rate; every scan moves it by a fraction of a cell and
/// turns it, so no step takes the warp's whole-cell or identity paths.
pub const MOVING_SPEED_M_S: f64 = 1.0;
pub const MOVING_TURN_RAD_S: f64 = 0.5;
pub const MOVING_RATE_HZ: f64 = 10.0;

pub fn run(args: BenchArgs) -> Result<()> {
    anyhow::ensure!(
        args.steps > 0,
        "Unable to benchmark --steps 0 since at least one step must be timed"
    );
    let max_gap = crate::gaps::GapConfig::default().max_steps;
    anyhow::ensure!(
        args.gap_steps <= max_gap,
        "Unable to benchmark --gap-steps {} since more than {max_gap} missed scans (the filter's --max-gap-steps) reset the belief instead",
        args.gap_steps
    );
    let period = match args.rate_hz {
        None => None,
        Some(hz) if hz.is_finite() && hz > 0.0 && hz <= 1e6 => {
            Some(std::time::Duration::from_secs_f64(1.0 / hz))
        }
        Some(hz) => anyhow::bail!(
            "Unable to benchmark at --rate-hz {hz} since a scanner's rate is a positive number of Hz (at most 1e6)"
        ),
    };
    let path = crate::cli::kernel_path(args.simd)?;
    let (grid, params, source) =
        crate::cli::load_params(args.weights.as_deref(), args.untrained, &args.grid)?;
    let rt = prepare_current_thread(RtRequest {
        core: args.core,
        fifo_priority: None,
        lock_memory: false,
    });
    for refusal in &rt.refusals {
        runtime::log_line!("bench: {refusal}; continuing without it");
    }
    let input = SyntheticScans::new(&grid, args.seed);
    let build = || Filter::new(grid, &params, path, args.predict_ahead);
    let warm_up = match args.warm_up_us {
        Some(us) => crate::cli::warm_up(crate::cli::WaitMode::Hybrid, Some(us))?,
        None => std::time::Duration::ZERO,
    };
    let pace = Pace {
        gap_steps: args.gap_steps,
        period,
        spin: std::time::Duration::from_micros(args.spin_us),
        warm_up,
    };
    let (p, mean_us) = time_steps(&mut build()?, &input, args.steps, pace, false)?;
    let moving = if args.ego_motion {
        let (m, mean_us) = time_steps(&mut build()?, &input, args.steps, pace, true)?;
        Some(EgoMotionBench {
            max_us: m.max,
            mean_us,
            p50_us: m.p50,
            p999_us: m.p999,
            p99_us: m.p99,
            speed_m_s: MOVING_SPEED_M_S,
            turn_rad_s: MOVING_TURN_RAD_S,
            rate_hz: MOVING_RATE_HZ,
        })
    } else {
        None
    };
    if args.json {
        let bench = FilterBench {
            core: rt.pinned_core,
            grid: format!("{}x{}", grid.width, grid.height),
            max_us: p.max,
            mean_us,
            p50_us: p.p50,
            p999_us: p.p999,
            p99_us: p.p99,
            predict_ahead: args.predict_ahead,
            gap_steps: args.gap_steps,
            rate_hz: args.rate_hz,
            warm_up_us: args.warm_up_us,
            simd: path.to_string(),
            steps: args.steps,
            weights: source,
            ego_motion: moving,
        };
        let line = sorted_keys_json(&bench).context("Unable to write the benchmark as JSON")?;
        runtime::log::result_line(format_args!("{line}"));
    } else {
        runtime::log::result_line(format_args!(
            "whole step (decode + network{}{}), {} steps{}, {}x{} grid, kernels {path}, core {:?}:\n  {p}, mean {mean_us:.1} us",
            if args.predict_ahead > 0 {
                format!(" + {}-step forecast", args.predict_ahead)
            } else {
                String::new()
            },
            if args.gap_steps > 0 {
                format!(" after {} missed scans run empty", args.gap_steps)
            } else {
                String::new()
            },
            args.steps,
            match args.rate_hz {
                Some(hz) => format!(" paced at {hz} Hz"),
                None => String::new(),
            },
            grid.width,
            grid.height,
            rt.pinned_core
        ));
        if let Some(m) = moving {
            runtime::log::result_line(format_args!(
                "  moving scanner ({MOVING_SPEED_M_S} m/s, {MOVING_TURN_RAD_S} rad/s at {MOVING_RATE_HZ} Hz, belief warped every step): p50 {:.1} us p99 {:.1} us p99.9 {:.1} us max {:.1} us, mean {:.1} us",
                m.p50_us, m.p99_us, m.p999_us, m.max_us, m.mean_us
            ));
        }
    }
    Ok(())
}

/// How the timed scans arrive.
#[derive(Debug, Clone, Copy)]
struct Pace {
    /// Scans missed before each one (its seq jumps by this + 1).
    gap_steps: u64,
    /// A scanner's period between two scans; `None`: back to back.
    period: Option<std::time::Duration>,
    /// The end of each wait that is spun instead of slept.
    spin: std::time::Duration,
    /// `--wait hybrid`'s window: zero for a plain sleep.
    warm_up: std::time::Duration,
}

/// Steps `filter` through the warm-up and `steps` timed scans, each
/// `pace.gap_steps` seqs after the previous one and, with a period, due one
/// period after it (the thread sleeps until then); with `moving`, each scan
/// carries the pose of the `--ego-motion` scanner. Only the step is timed.
/// Returns the timed steps' percentiles and mean, µs.
fn time_steps(
    filter: &mut Filter,
    input: &SyntheticScans,
    steps: u64,
    pace: Pace,
    moving: bool,
) -> Result<(Percentiles, f64)> {
    let gap_steps = pace.gap_steps;
    let mut due = std::time::Instant::now();
    // A heap scan message, filled in place like a publisher fills its samples.
    // SAFETY: all-zero bytes are a valid ScanMsg (integers and floats only).
    let mut scan: Box<ScanMsg> = unsafe { Box::new_zeroed().assume_init() };
    let mut hist = LatencyHistogram::new();
    let mut total_ns = 0u64;
    let dt = 1.0 / MOVING_RATE_HZ;
    let (mut x, mut y, mut yaw) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..WARMUP_STEPS + steps {
        input.scan_into(i, &mut scan);
        scan.seq = i * (gap_steps + 1);
        if moving {
            scan.pose = ScanPose::new(x, y, yaw);
            x += MOVING_SPEED_M_S * dt * yaw.cos();
            y += MOVING_SPEED_M_S * dt * yaw.sin();
            yaw += MOVING_TURN_RAD_S * dt;
        }
        if let Some(period) = pace.period {
            // A scanner's next scan is one period after the last one was due.
            due += period;
            if pace.warm_up.is_zero() {
                let wake = due.checked_sub(pace.spin).unwrap_or(due);
                if let Some(wait) = wake.checked_duration_since(std::time::Instant::now()) {
                    std::thread::sleep(wait);
                }
                while std::time::Instant::now() < due {
                    std::hint::spin_loop();
                }
            } else {
                wait_hybrid(filter, due, period, pace.warm_up);
            }
        }
        let t0 = now_ns();
        filter
            .step(&scan)
            .context("Unable to step on a synthetic scan")?;
        let elapsed = now_ns() - t0;
        if i >= WARMUP_STEPS {
            hist.record_ns(elapsed);
            total_ns += elapsed;
        }
    }
    Ok((hist.percentiles(), total_ns as f64 / steps as f64 / 1e3))
}

/// Waits for a scan due at `due` as `--wait hybrid` waits for one
/// expected a `period` after the last: the same [`crate::wake::plan`], the
/// scan's arrival being `due` itself.
fn wait_hybrid(
    filter: &mut Filter,
    due: std::time::Instant,
    period: std::time::Duration,
    warm_up: std::time::Duration,
) {
    let ns = |d: std::time::Duration| d.as_nanos() as u64;
    let period_ns = ns(period);
    loop {
        let now = std::time::Instant::now();
        let Some(left) = due.checked_duration_since(now).filter(|d| !d.is_zero()) else {
            return;
        };
        // Time measured from one period before `due` (the last scan).
        let now_ns = period_ns - ns(left).min(period_ns);
        match crate::wake::plan(now_ns, Some(0), Some(period_ns), ns(warm_up)) {
            crate::wake::WaitPlan::WarmUp => filter.warm_up(),
            crate::wake::WaitPlan::Sleep(t) => std::thread::sleep(t.min(left)),
        }
    }
}

/// A full-circle scanner (720 beams from −π, like the simulator's default)
/// watching discs circle the robot at their own radii and speeds.
struct SyntheticScans {
    range_max: f32,
    /// (distance m, bearing at step 0 rad, rad per step, half-width rad).
    discs: [(f32, f32, f32, f32); 4],
}

impl SyntheticScans {
    const BEAMS: usize = 720;

    fn new(grid: &common::geometry::GridSpec, seed: u64) -> Self {
        let range_max = grid.width.max(grid.height) as f32 * grid.resolution;
        // splitmix64: a few well-spread numbers from the seed.
        let mut state = seed;
        let mut unit = || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
        };
        let discs = std::array::from_fn(|_| {
            let distance = range_max * (0.1 + 0.6 * unit());
            let bearing = std::f32::consts::TAU * unit();
            let speed = (unit() - 0.5) * 0.05;
            let half_width = (grid.resolution / distance).atan();
            (distance, bearing, speed, half_width)
        });
        Self { range_max, discs }
    }

    /// Step `i`'s scan into `msg` (`seq` = `i`).
    fn scan_into(&self, i: u64, msg: &mut ScanMsg) {
        use std::f32::consts::{PI, TAU};
        msg.seq = i;
        msg.beam_count = Self::BEAMS as u32;
        msg.angle_min = -PI;
        msg.angle_increment = TAU / Self::BEAMS as f32;
        msg.range_min = 0.0;
        msg.range_max = self.range_max;
        msg.time_increment = 0.0;
        for (b, range) in msg.ranges[..Self::BEAMS].iter_mut().enumerate() {
            let bearing = msg.angle_min + b as f32 * msg.angle_increment;
            *range = f32::INFINITY;
            for &(distance, start, speed, half_width) in &self.discs {
                let at = start + speed * i as f32;
                let off = (bearing - at + PI).rem_euclid(TAU) - PI;
                if off.abs() < half_width {
                    *range = range.min(distance);
                }
            }
        }
    }
}
