//! One full simulator step — motion, departures, arrivals, a scan and the
//! truth raster — the unit the trainer repeats millions of times when
//! generating sequences in-process: the paper's scenario (720 beams, 50×50
//! grid) and people-indoor (768 beams with quirks, 80×80 grid of 0.2 m,
//! structure), the same with the robot driving (`--robot-motion drive`: the
//! paper's objects moved into every step's sensor frame and each arrival
//! checked against the robot's planned path; the structure's beam ranges
//! and raster recomputed in every step's sensor frame), plus a people-indoor
//! episode reset (new structure, its beam ranges and raster).

use std::hint::black_box;

use common::geometry::MAX_CELLS;
use common::msg::MAX_BEAMS;
use criterion::{Criterion, criterion_group, criterion_main};
use simulator::{
    DriveConfig, PEOPLE_INDOOR_GRID, RobotMotion, ScannerConfig, ShapeMode, SimConfig, Simulator,
};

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
        (
            "default_driving",
            SimConfig {
                robot: RobotMotion::Drive(DriveConfig::paper(1.0)),
                ..SimConfig::default()
            },
        ),
        (
            "people_indoor",
            SimConfig::people_indoor(PEOPLE_INDOOR_GRID),
        ),
        (
            "people_indoor_driving",
            SimConfig {
                robot: RobotMotion::Drive(DriveConfig::default()),
                ..SimConfig::people_indoor(PEOPLE_INDOOR_GRID)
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
    let mut sim = Simulator::new(SimConfig::people_indoor(PEOPLE_INDOOR_GRID), 1).expect("valid");
    let mut seed = 0;
    group.bench_function("people_indoor_reset", |b| {
        b.iter(|| {
            seed += 1;
            sim.reset(seed);
            black_box(sim.objects());
        })
    });
    group.finish();
}

criterion_group!(benches, bench_step);
criterion_main!(benches);
