//! The training-speed benchmark behind the `bench` subcommand: whole
//! iterations (dropout, forward, BPTT, optimiser step) on random binary
//! observations at the paper's 50×50, timed one by one after a warm-up.

use std::time::Instant;

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, VISIBLE};
use common::summary::{TrainerBench, TrainingIterations, sorted_keys_json};
use network::kernels::KernelPath;
use network::model::Params;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use anyhow::{Context, Result};
use runtime::rt::{RtRequest, prepare_current_thread};

use crate::cli::BenchArgs;
use crate::progress::Log;
use crate::run::sim_sequence_time;
use crate::train::{Sequence, Trainer, TrainerConfig, TrainerError};

/// A sequence of random binary observations on `grid`: each cell visible
/// with probability 0.6 and, if visible, occupied with probability 0.1.
/// Speed does not depend on the content; this stands in for simulator data.
pub fn random_sequence(grid: &GridSpec, steps: usize, rng: &mut impl Rng) -> Sequence {
    let cells = grid.cells();
    let observations = (0..steps)
        .map(|_| {
            let mut x = Observation::empty(grid);
            let data = x.as_slice_mut();
            for c in 0..cells {
                if rng.random_bool(0.6) {
                    data[VISIBLE * cells + c] = 1.0;
                    data[OCCUPIED * cells + c] = f32::from(u8::from(rng.random_bool(0.1)));
                }
            }
            x
        })
        .collect();
    Sequence {
        observations,
        truth: None,
        targets: None,
        poses: Vec::new(),
    }
}

/// Times `iterations` training iterations of `batch` sequences of
/// `seq_len` steps on a 50×50 grid with the official configuration on the
/// fastest kernel path, after one untimed warm-up iteration. The CLI
/// prints it inside a [`common::summary::TrainerBench`].
pub fn bench_iterations(
    batch: usize,
    seq_len: usize,
    iterations: usize,
    threads: usize,
) -> Result<TrainingIterations, TrainerError> {
    bench_iterations_on(KernelPath::detect(), batch, seq_len, iterations, threads)
}

/// [`bench_iterations`] on a chosen kernel path.
pub fn bench_iterations_on(
    path: KernelPath,
    batch: usize,
    seq_len: usize,
    iterations: usize,
    threads: usize,
) -> Result<TrainingIterations, TrainerError> {
    let grid = GridSpec::default();
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let sequences: Vec<Sequence> = (0..batch)
        .map(|_| random_sequence(&grid, seq_len, &mut rng))
        .collect();
    let config = TrainerConfig {
        max_sequence_len: seq_len,
        path,
        threads,
        ..TrainerConfig::official(1)
    };
    let mut trainer = Trainer::new(Params::init(&grid, 1), config)?;
    trainer.train_iteration(&sequences)?;
    let mut wall = Vec::with_capacity(iterations);
    let mut cpu = Vec::with_capacity(iterations);
    for _ in 0..iterations.max(1) {
        let (start, start_cpu) = (
            Instant::now(),
            (runtime::clock::thread_cpu_ns() as f64 * 1e-6),
        );
        trainer.train_iteration(&sequences)?;
        wall.push(start.elapsed().as_secs_f64() * 1e3);
        cpu.push((runtime::clock::thread_cpu_ns() as f64 * 1e-6) - start_cpu);
    }
    let median = median(&mut wall);
    Ok(TrainingIterations {
        iteration_ms_median: median,
        iteration_ms_min: wall[0],
        batch,
        seq_len,
        threads,
        per_sequence_ms: median / batch as f64,
        iteration_cpu_ms_median: self::median(&mut cpu),
        activation_bytes_per_sequence: trainer.stored_bytes_per_step() * seq_len,
        simd: trainer.path().name().to_string(),
    })
}

/// Sorts `values` and returns their median.
fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    }
}
/// Sequences timed for the simulator figure of `bench`.
const SIM_SEQUENCES: usize = 20;

/// The `bench` subcommand: [`bench_iterations`] and the simulator's
/// sequence time, as a line of text or JSON.
pub fn run(args: &BenchArgs) -> Result<()> {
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
