//! The forward step on the paper's 50×50 grid: the encoder, tracker and
//! decoder alone and the whole step, for every kernel path this CPU runs
//! (`<layer>/<simd>`, simd = `KernelPath`'s name) and the plain reference;
//! and the ego-motion warp of the belief on the 50×50 and 80×80 grids
//! (`warp/...`: the per-step plan, the warp and its adjoint, per path).
//!
//! Measured in this thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), not wall
//! time: the development machine has 2 cores shared by several busy
//! processes, and wall-clock batches absorb every preemption (often doubling
//! the figures), while CPU time counts only the step's own execution.
//! Wall-clock latency under load is what the latency tests measure.
//!
//! `taskset -c 1 cargo bench -p common --bench net`

use std::hint::black_box;

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, Occupancy, VISIBLE};
use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use ndarray::{Axis, concatenate};
use network::forward::{Belief, Network, Workspace};
use network::kernels::{KernelPath, Kernels, PaddedHwc};
use network::model::Params;
use network::reference::{self, conv2d_same, sigmoid};
use network::warp::{OdometryPose, SensorMotion, WarpPlan};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

fn observation(grid: &GridSpec) -> Observation {
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let mut obs = Observation::empty(grid);
    for y in 0..grid.height {
        for x in 0..grid.width {
            if rng.random_bool(0.6) {
                obs.data[[VISIBLE, y, x]] = 1.0;
                obs.data[[OCCUPIED, y, x]] = if rng.random_bool(0.2) { 1.0 } else { 0.0 };
            }
        }
    }
    obs
}

/// Criterion measurement: this thread's CPU time, nanoseconds.
struct ThreadCpuTime;

impl Measurement for ThreadCpuTime {
    type Intermediate = u64;
    type Value = u64;

    fn start(&self) -> u64 {
        runtime::clock::thread_cpu_ns()
    }
    fn end(&self, start: u64) -> u64 {
        runtime::clock::thread_cpu_ns() - start
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &Nanoseconds
    }
}

/// Formats nanosecond values like criterion's wall-time formatter.
struct Nanoseconds;

impl ValueFormatter for Nanoseconds {
    fn scale_values(&self, typical_ns: f64, values: &mut [f64]) -> &'static str {
        let (factor, unit) = if typical_ns < 1e3 {
            (1.0, "ns")
        } else if typical_ns < 1e6 {
            (1e-3, "µs")
        } else if typical_ns < 1e9 {
            (1e-6, "ms")
        } else {
            (1e-9, "s")
        };
        values.iter_mut().for_each(|v| *v *= factor);
        unit
    }
    fn scale_throughputs(
        &self,
        _typical: f64,
        _t: &Throughput,
        _values: &mut [f64],
    ) -> &'static str {
        // No benchmark here declares a throughput.
        "ns"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

fn bench(c: &mut Criterion<ThreadCpuTime>) {
    let grid = GridSpec::default();
    let mut params = Params::init(&grid, 1);
    let mut rng = Pcg64Mcg::seed_from_u64(2);
    params
        .initial_belief
        .mapv_inplace(|_| rng.random_range(0.0..1.0));
    let obs = observation(&grid);
    let mut g = c.benchmark_group("net");

    for path in KernelPath::available() {
        let net = Network::new(&params, path).expect("valid params");
        let mut ws = Workspace::new(&net);
        let mut belief = Belief::new(&net);
        let mut next = Belief::new(&net);
        let mut encoded = PaddedHwc::zeros(grid.height, grid.width, 8);
        let mut occ = Occupancy::zeros(&grid);
        g.bench_function(BenchmarkId::new("encoder", path), |b| {
            b.iter(|| net.encode(&mut ws, black_box(&obs), &mut encoded).unwrap())
        });
        g.bench_function(BenchmarkId::new("tracker", path), |b| {
            b.iter(|| {
                net.track(&mut ws, black_box(&encoded), &belief, &mut next)
                    .unwrap()
            })
        });
        g.bench_function(BenchmarkId::new("decoder", path), |b| {
            b.iter(|| net.decode(black_box(&belief), &mut occ).unwrap())
        });
        g.bench_function(BenchmarkId::new("step", path), |b| {
            b.iter(|| {
                net.step(&mut ws, &mut belief, black_box(&obs), &mut occ)
                    .unwrap()
            })
        });
        // `filter_process --predict-ahead 10`'s forecast: ten belief-only
        // tracker steps plus one decode (compare with ten `tracker`s).
        g.bench_function(BenchmarkId::new("predict10", path), |b| {
            b.iter(|| {
                net.predict(&mut ws, black_box(&belief), 10, &mut occ)
                    .unwrap()
            })
        });
    }

    let belief = params.initial_belief.clone();
    let encoded = reference::step(&params, belief.view(), &obs).encoded;
    g.bench_function(BenchmarkId::new("encoder", "reference"), |b| {
        b.iter(|| {
            conv2d_same(
                black_box(obs.data.view()),
                params.encoder_weight.view(),
                params.encoder_bias.view(),
            )
            .mapv(sigmoid)
        })
    });
    g.bench_function(BenchmarkId::new("tracker", "reference"), |b| {
        b.iter(|| {
            let input = concatenate(Axis(0), &[encoded.view(), belief.view()]).unwrap();
            conv2d_same(
                black_box(input.view()),
                params.tracker_weight.view(),
                params.tracker_bias.view(),
            )
            .mapv(sigmoid)
        })
    });
    g.bench_function(BenchmarkId::new("decoder", "reference"), |b| {
        b.iter(|| {
            conv2d_same(
                black_box(belief.view()),
                params.decoder_weight.view(),
                params.decoder_bias.view(),
            )
            .mapv(sigmoid)
        })
    });
    g.bench_function(BenchmarkId::new("step", "reference"), |b| {
        b.iter(|| reference::step(&params, black_box(belief.view()), &obs))
    });
    g.finish();
}

/// The warp of a 16-channel belief for a typical step's motion (0.3 m
/// forward, 3° left: every cell blends four sources, a row enters).
fn bench_warp(c: &mut Criterion<ThreadCpuTime>) {
    let mut g = c.benchmark_group("warp");
    for side in [50, 80] {
        let grid = GridSpec {
            width: side,
            height: side,
            resolution: 1.0,
            robot_row: side - 5,
            robot_col: side / 2,
        };
        let size = format!("{side}x{side}");
        let prev = OdometryPose::default();
        let now = OdometryPose {
            x: 0.3,
            y: 0.0,
            yaw: 3f64.to_radians(),
        };
        let motion = SensorMotion::from_poses(&grid, &prev, &now).expect("valid poses");
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let mut belief = || {
            PaddedHwc::from_chw(
                ndarray::Array3::from_shape_simple_fn((16, side, side), || {
                    rng.random_range(0.0..1.0)
                })
                .view(),
            )
        };
        let (src, initial) = (belief(), belief());
        let mut dst = PaddedHwc::zeros(side, side, 16);
        let mut grad_src = PaddedHwc::zeros(side, side, 16);
        let mut grad_initial = PaddedHwc::zeros(side, side, 16);
        let mut plan = WarpPlan::new(side, side);
        g.bench_function(BenchmarkId::new("plan", &size), |b| {
            b.iter(|| plan.set(black_box(&motion)))
        });
        for path in KernelPath::available() {
            let kernels = Kernels::new(path).expect("available path");
            g.bench_function(BenchmarkId::new(format!("forward/{path}"), &size), |b| {
                b.iter(|| plan.warp(kernels, black_box(&src), &initial, &mut dst))
            });
            g.bench_function(BenchmarkId::new(format!("adjoint/{path}"), &size), |b| {
                b.iter(|| {
                    plan.warp_adjoint(
                        kernels,
                        black_box(&dst),
                        &mut grad_src,
                        Some(&mut grad_initial),
                    )
                })
            });
        }
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(ThreadCpuTime);
    targets = bench, bench_warp
}
criterion_main!(benches);
