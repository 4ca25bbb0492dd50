//! The `trainer_process` command line as a function, so the launcher can
//! run this role from its own executable when the `trainer_process` binary
//! is not installed beside it.
use std::process::ExitCode;

use crate::bench::bench_iterations;
use crate::checkpoint;
use crate::cli::{BenchArgs, Cli, Command, ExportArgs, command_line};
use crate::progress::Log;
use crate::run::{run, sim_sequence_time};
use anyhow::{Context, Result};
use clap::Parser;
use common::geometry::GridSpec;
use common::summary::{TrainerBench, sorted_keys_json};
use network::weights::{self, WeightFileMeta};
use runtime::report::one_line;
use runtime::rt::{RtRequest, prepare_current_thread};
use runtime::shutdown::Shutdown;

/// Sequences timed for the simulator figure of `bench`.
const SIM_SEQUENCES: usize = 20;

fn bench(args: &BenchArgs) -> Result<()> {
    anyhow::ensure!(
        args.threads <= 1 || args.core.is_none(),
        "Unable to benchmark --threads {} since --core pins them all to one core",
        args.threads
    );
    if let Some(core) = args.core {
        for refusal in prepare_current_thread(RtRequest {
            core: Some(core),
            ..RtRequest::default()
        })
        .refusals
        {
            Log::plain().line(refusal);
        }
    }
    anyhow::ensure!(
        args.batch > 0 && args.seq_len > 0 && args.iterations > 0 && args.threads > 0,
        "Unable to benchmark since --batch, --seq-len, --iterations and --threads must be at least 1"
    );
    let result = bench_iterations(args.batch, args.seq_len, args.iterations, args.threads)
        .context("Unable to run the training benchmark")?;
    let sim = sim_sequence_time(GridSpec::default(), args.seq_len, SIM_SEQUENCES)?;
    let sim_ms = sim.as_secs_f64() * 1e3;
    if args.json {
        let bench = TrainerBench {
            training: result,
            iterations: args.iterations,
            sim_sequence_ms_median: sim_ms,
        };
        runtime::log::result_line(format_args!("{}", sorted_keys_json(&bench)?));
    } else {
        runtime::log::result_line(format_args!(
            "training iteration ({} x {} steps, {} thread(s), {}): median {:.2} ms, min {:.2} ms, {:.2} ms per sequence",
            result.batch,
            result.seq_len,
            result.threads,
            result.simd,
            result.iteration_ms_median,
            result.iteration_ms_min,
            result.per_sequence_ms
        ));
        runtime::log::result_line(format_args!(
            "simulator: {:.2} ms per {}-step sequence (median of {SIM_SEQUENCES})",
            sim_ms, args.seq_len
        ));
    }
    Ok(())
}

/// The weights of a checkpoint as a weight file. The note says where they
/// come from: the checkpoint's iteration and the command of its run.
fn export(args: &ExportArgs) -> Result<()> {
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
    let meta = WeightFileMeta {
        iteration: c.state.iteration,
        loss: c.state.running_loss,
        seed,
        positive_weight,
        behind_targets: c.recipe.get("target-occupied").map(String::as_str) == Some("behind"),
        grid: c.grid,
        note: format!(
            "iteration {} of the run `{}` (its checkpoint, exported by trainer_process export)",
            c.state.iteration, c.note
        ),
    };
    weights::save(&args.out, &c.params, &meta)?;
    Log::plain().line(format_args!(
        "weights of iteration {} written to {}",
        c.state.iteration,
        args.out.display()
    ));
    Ok(())
}

fn train(cli: &Cli, args: Vec<String>) -> Result<()> {
    let plan = cli.train.plan(command_line(args))?;
    let shutdown = Shutdown::install().context("Unable to install the SIGINT/SIGTERM handlers")?;
    let summary = run(&plan, &shutdown)?;
    Log::plain().line(summary);
    Ok(())
}

/// Runs `trainer_process` with `args` (the first is the program name).
pub fn main_from(args: impl IntoIterator<Item = String>) -> ExitCode {
    let args: Vec<String> = args.into_iter().collect();
    let cli = Cli::parse_from(&args);
    let result = match &cli.command {
        Some(Command::Bench(bench_args)) => bench(bench_args),
        Some(Command::Export(export_args)) => export(export_args),
        None => train(&cli, args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            Log::plain().line(format_args!("error: {}", one_line(&*e)));
            ExitCode::FAILURE
        }
    }
}
