//! The training-speed benchmark behind the `bench` subcommand: whole
//! iterations (dropout, forward, BPTT, optimiser step) on random binary
//! observations at the paper's 50×50, timed one by one after a warm-up.

use std::time::Instant;

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, VISIBLE};
use common::summary::TrainingIterations;
use network::kernels::KernelPath;
use network::model::Params;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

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
