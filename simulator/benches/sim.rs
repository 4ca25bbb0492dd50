//! One full simulator step at the paper's scenario — motion, departures,
//! arrivals, a 720-beam scan and the 50×50 truth raster — the unit the
//! trainer repeats millions of times when generating sequences in-process.

use std::hint::black_box;

use common::geometry::MAX_CELLS;
use common::msg::MAX_BEAMS;
use criterion::{Criterion, criterion_group, criterion_main};
use simulator::{ScannerConfig, ShapeMode, SimConfig, Simulator};

fn bench_step(c: &mut Criterion) {
    let scenarios = [
        ("default", SimConfig::default()),
        (
            "mixed_noise_1pct",
            SimConfig {
                shape: ShapeMode::Mixed,
                scanner: ScannerConfig {
                    noise: 0.01,
                    ..ScannerConfig::default()
                },
                ..SimConfig::default()
            },
        ),
    ];
    let mut group = c.benchmark_group("sim_step");
    for (name, config) in scenarios {
        let mut sim = Simulator::new(config, 1).expect("valid config");
        let mut ranges = vec![0.0f32; MAX_BEAMS];
        let mut cells = vec![0u8; MAX_CELLS];
        // Past the initial placement, into the steady state of arrivals and departures.
        for _ in 0..500 {
            sim.step();
        }
        group.bench_function(name, |b| {
            b.iter(|| {
                sim.step();
                sim.scan_into(&mut ranges).expect("buffer fits");
                sim.truth_into(&mut cells).expect("buffer fits");
                black_box((&ranges, &cells));
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_step);
criterion_main!(benches);
