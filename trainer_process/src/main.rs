//! `trainer_process`: trains the network (see `--help`) or, with `bench`,
//! measures how fast it trains.

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use common::geometry::GridSpec;
use common::rt::{RtRequest, prepare_current_thread};
use common::shutdown::Shutdown;
use trainer_process::bench::bench_iterations;
use trainer_process::cli::{BenchArgs, Cli, Command, command_line};
use trainer_process::progress::Log;
use trainer_process::run::{run, sim_sequence_time};

/// Sequences timed for the simulator figure of `bench`.
const SIM_SEQUENCES: usize = 20;

fn bench(args: &BenchArgs) -> Result<()> {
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
        args.batch > 0 && args.seq_len > 0 && args.iterations > 0,
        "Unable to benchmark since --batch, --seq-len and --iterations must be at least 1"
    );
    let result = bench_iterations(args.batch, args.seq_len, args.iterations)
        .context("Unable to run the training benchmark")?;
    let sim = sim_sequence_time(GridSpec::default(), args.seq_len, SIM_SEQUENCES)?;
    let sim_ms = sim.as_secs_f64() * 1e3;
    if args.json {
        let mut json = serde_json::to_value(&result)?;
        json["sim_sequence_ms_median"] = serde_json::json!(sim_ms);
        json["iterations"] = serde_json::json!(args.iterations);
        println!("{json}");
    } else {
        println!(
            "training iteration ({} x {} steps, {}): median {:.2} ms, min {:.2} ms, {:.2} ms per sequence",
            result.batch,
            result.seq_len,
            result.simd,
            result.iteration_ms_median,
            result.iteration_ms_min,
            result.per_sequence_ms
        );
        println!(
            "simulator: {:.2} ms per {}-step sequence (median of {SIM_SEQUENCES})",
            sim_ms, args.seq_len
        );
    }
    Ok(())
}

fn train(cli: &Cli) -> Result<()> {
    let plan = cli.train.plan(command_line(std::env::args()))?;
    let shutdown = Shutdown::install().context("Unable to install the SIGINT/SIGTERM handlers")?;
    let summary = run(&plan, &shutdown)?;
    Log::plain().line(summary);
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Some(Command::Bench(args)) => bench(args),
        None => train(&cli),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the context chain joined by ": ".
            Log::plain().line(format_args!("error: {e:#}"));
            ExitCode::FAILURE
        }
    }
}
