//! Latency distribution of the whole forward step on the 50×50 grid, for
//! every kernel path this CPU runs: p50, p99, p99.9 and max over many steps,
//! both wall-clock and this thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`).
//! On a machine shared with other busy processes the wall-clock tail shows
//! the preemptions; the CPU-time figures show the step itself.
//!
//! `taskset -c 1 cargo run --release -p common --example step_latency [steps] [path]`
//! (`path` = portable, avx2 or avx512; default every available one)

use std::time::Instant;

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, Occupancy, VISIBLE};
use network::forward::{Belief, Network, Workspace};
use network::kernels::KernelPath;
use network::model::Params;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

fn percentiles(mut ns: Vec<u64>) -> String {
    ns.sort_unstable();
    let at = |q: f64| ns[((ns.len() - 1) as f64 * q).round() as usize] as f64 / 1e3;
    format!(
        "min {:7.1} µs  p50 {:7.1} µs  p99 {:7.1} µs  p99.9 {:7.1} µs  max {:7.1} µs",
        at(0.0),
        at(0.5),
        at(0.99),
        at(0.999),
        at(1.0)
    )
}

fn main() {
    let steps: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("steps must be a number"))
        .unwrap_or(5000);
    let only: Option<KernelPath> = std::env::args()
        .nth(2)
        .map(|s| s.parse().expect("path must be portable, avx2 or avx512"));
    let grid = GridSpec::default();
    let params = Params::init(&grid, 1);
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    let observations: Vec<Observation> = (0..16)
        .map(|_| {
            let mut obs = Observation::empty(&grid);
            for y in 0..grid.height {
                for x in 0..grid.width {
                    if rng.random_bool(0.6) {
                        obs.data[[VISIBLE, y, x]] = 1.0;
                        obs.data[[OCCUPIED, y, x]] = f32::from(rng.random_bool(0.2));
                    }
                }
            }
            obs
        })
        .collect();
    for path in KernelPath::available()
        .into_iter()
        .filter(|p| only.is_none_or(|o| o == *p))
    {
        let net = Network::new(&params, path).expect("valid params");
        let mut ws = Workspace::new(&net);
        let mut belief = Belief::new(&net);
        let mut occ = Occupancy::zeros(&grid);
        let n = if path == KernelPath::Portable {
            steps / 20 + 1
        } else {
            steps
        };
        for obs in &observations {
            net.step(&mut ws, &mut belief, obs, &mut occ).unwrap();
        }
        let (mut wall, mut cpu) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for t in 0..n {
            let (w0, c0) = (Instant::now(), runtime::clock::thread_cpu_ns());
            net.step(&mut ws, &mut belief, &observations[t % 16], &mut occ)
                .unwrap();
            cpu.push(runtime::clock::thread_cpu_ns() - c0);
            wall.push(w0.elapsed().as_nanos() as u64);
        }
        println!("{path:>8} ({n} steps) wall: {}", percentiles(wall));
        println!("{path:>8} ({n} steps) cpu:  {}", percentiles(cpu));
    }
}
