//! `filter_process bench`: times whole steps (decode + network, plus the
//! forecast if asked) on a pinned core with realistic simulator input, and
//! prints the percentiles; `--json` prints one object for scripts.

use std::path::PathBuf;

use anyhow::{Context, Result};
use common::cli::GridArgs;
use common::clock::now_ns;
use common::latency::LatencyHistogram;
use common::msg::ScanMsg;
use common::net::kernels::KernelPath;
use common::rt::{RtRequest, prepare_current_thread};
use common::sim::{SimConfig, Simulator};

use crate::filter::Filter;

#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Core to pin the benchmark thread to.
    #[arg(long)]
    pub core: Option<usize>,
    /// Timed steps (after 200 warm-up steps).
    #[arg(long, default_value_t = 5000)]
    pub steps: u64,
    /// Kernel path (default: the best this CPU supports).
    #[arg(long)]
    pub simd: Option<KernelPath>,
    /// Weight file (default: the shipped default weights). The step's cost
    /// does not depend on the values; this only makes the run realistic.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Also time an n-step forecast per step.
    #[arg(long, default_value_t = 0)]
    pub predict_ahead: u32,
    /// Simulator seed of the input stream.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(flatten)]
    pub grid: GridArgs,
}

const WARMUP_STEPS: u64 = 200;

pub fn run(args: BenchArgs) -> Result<()> {
    anyhow::ensure!(
        args.steps > 0,
        "Unable to benchmark --steps 0 since at least one step must be timed"
    );
    let grid = args.grid.spec()?;
    let path = crate::kernel_path(args.simd)?;
    let (params, source) = crate::load_params(args.weights.as_deref(), false, &grid)?;
    let rt = prepare_current_thread(RtRequest {
        core: args.core,
        fifo_priority: None,
        lock_memory: false,
    });
    for refusal in &rt.refusals {
        common::log_line!("bench: {refusal}; continuing without it");
    }
    let mut filter = Filter::new(grid, &params, path, args.predict_ahead)?;
    let mut sim = Simulator::new(
        SimConfig {
            grid,
            ..SimConfig::default()
        },
        args.seed,
    )?;
    // A heap scan message, filled like sim_process fills its samples.
    // SAFETY: all-zero bytes are a valid ScanMsg (integers and floats only).
    let mut scan: Box<ScanMsg> = unsafe { Box::new_zeroed().assume_init() };
    let mut hist = LatencyHistogram::new();
    let mut total_ns = 0u64;
    for i in 0..WARMUP_STEPS + args.steps {
        sim.step();
        sim.scan_into_msg(&mut scan);
        scan.seq = i;
        let t0 = now_ns();
        filter
            .step(&scan)
            .context("Unable to step on a simulated scan")?;
        let dt = now_ns() - t0;
        if i >= WARMUP_STEPS {
            hist.record_ns(dt);
            total_ns += dt;
        }
    }
    let p = hist.percentiles();
    let mean_us = total_ns as f64 / args.steps as f64 / 1e3;
    if args.json {
        common::log::result_line(format_args!(
            "{}",
            serde_json::json!({
                "p50_us": p.p50, "p99_us": p.p99, "p999_us": p.p999, "max_us": p.max,
                "mean_us": mean_us, "steps": args.steps, "simd": path.to_string(),
                "core": rt.pinned_core, "grid": format!("{}x{}", grid.width, grid.height),
                "predict_ahead": args.predict_ahead, "weights": source,
            })
        ));
    } else {
        common::log::result_line(format_args!(
            "whole step (decode + network{}), {} steps, {}x{} grid, kernels {path}, core {:?}:\n  {p}, mean {mean_us:.1} us",
            if args.predict_ahead > 0 {
                format!(" + {}-step forecast", args.predict_ahead)
            } else {
                String::new()
            },
            args.steps,
            grid.width,
            grid.height,
            rt.pinned_core
        ));
    }
    Ok(())
}
