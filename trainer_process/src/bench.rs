//! The training-speed benchmark behind the `bench` subcommand: whole
//! iterations (dropout, forward, BPTT, optimiser step) on random binary
//! observations (the paper's 50×50 unless the grid flags say otherwise),
//! timed one by one after a warm-up; with `--ego-motion`, for a moving
//! scanner whose belief is warped before every step.
//!
//!
//! Measured (one 100-step sequence, official configuration, AVX2, release;
//! `trainer_process bench --json --seq-len 100 --iterations 20
//! [--ego-motion] [--grid-width 80 --grid-height 80 --robot-row 72
//! --robot-col 40]`; the iteration's CPU time, median of three runs, on a
//! 2-core EPYC shared with a training run, whose wall times are 1.5–2× as
//! long): standing still 114.8 ms at 50×50 and 288.6 ms at 80×80; moving
//! 122.9 ms (+7%) and 317.0 ms (+10%).

use std::time::Instant;

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, VISIBLE};
use common::summary::{TrainerBench, TrainingIterations, sorted_keys_json};
use network::kernels::KernelPath;
use network::model::Params;
use network::warp::OdometryPose;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use anyhow::{Context, Result};
use runtime::rt::{RtRequest, prepare_current_thread};

use crate::cli::{BenchArgs, grid_spec};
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

/// The moving scanner of `--ego-motion`, the filter bench's: walking pace,
/// a slow turn, a typical scanner's rate; every step moves it by a fraction
/// of a cell and turns it, so no step takes the warp's whole-cell or
/// identity paths.
pub const MOVING_SPEED_M_S: f64 = 1.0;
pub const MOVING_TURN_RAD_S: f64 = 0.5;
pub const MOVING_RATE_HZ: f64 = 10.0;

/// The poses of `steps` steps of the `--ego-motion` scanner.
pub fn moving_poses(steps: usize) -> Vec<Option<OdometryPose>> {
    let dt = 1.0 / MOVING_RATE_HZ;
    let mut pose = OdometryPose::default();
    (0..steps)
        .map(|_| {
            let now = pose;
            pose.x += MOVING_SPEED_M_S * dt * pose.yaw.cos();
            pose.y += MOVING_SPEED_M_S * dt * pose.yaw.sin();
            pose.yaw += MOVING_TURN_RAD_S * dt;
            Some(now)
        })
        .collect()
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
    bench_scanner(
        path,
        &GridSpec::default(),
        false,
        batch,
        seq_len,
        iterations,
        threads,
    )
}

/// [`bench_iterations_on`] on `grid`, for a scanner `moving` as the
/// `--ego-motion` scanner does (else standing still).
pub fn bench_scanner(
    path: KernelPath,
    grid: &GridSpec,
    moving: bool,
    batch: usize,
    seq_len: usize,
    iterations: usize,
    threads: usize,
) -> Result<TrainingIterations, TrainerError> {
    let grid = *grid;
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let sequences: Vec<Sequence> = (0..batch)
        .map(|_| Sequence {
            poses: if moving {
                moving_poses(seq_len)
            } else {
                Vec::new()
            },
            ..random_sequence(&grid, seq_len, &mut rng)
        })
        .collect();
    let config = TrainerConfig {
        max_sequence_len: seq_len,
        path,
        threads,
        grid: Some(grid),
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
    let grid = grid_spec(&args.grid)?;
    let result = bench_scanner(
        KernelPath::detect(),
        &grid,
        args.ego_motion,
        args.batch,
        args.seq_len,
        args.iterations,
        args.threads,
    )
    .context("Unable to run the training benchmark")?;
    let sim = sim_sequence_time(grid, args.seq_len, SIM_SEQUENCES)?;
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
            "training iteration ({} x {} steps, {}x{} grid, {}{} thread(s), {}): median {:.2} ms, min {:.2} ms, {:.2} ms per sequence",
            result.batch,
            result.seq_len,
            grid.width,
            grid.height,
            if args.ego_motion {
                "moving scanner, "
            } else {
                ""
            },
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
