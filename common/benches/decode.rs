//! Decoding one 720-beam scan into the default 50×50 observation: the work
//! the filter does before every network step.

use std::hint::black_box;

use common::geometry::GridSpec;
use common::grid::Observation;
use common::scan::{ScanDecoder, ScanGeometry};
use criterion::{Criterion, criterion_group, criterion_main};

/// A plausible scene: hits between 2 and 40 m, every 16th beam without a
/// return, every 37th an error.
fn ranges(beams: usize) -> Vec<f32> {
    (0..beams)
        .map(|k| match k {
            k if k % 37 == 0 => f32::NAN,
            k if k % 16 == 0 => f32::INFINITY,
            k => 2.0 + (k * 7919 % 380) as f32 / 10.0,
        })
        .collect()
}

fn bench_decode(c: &mut Criterion) {
    let grid = GridSpec::default();
    let geometry = ScanGeometry::full_circle(720, 0.1, 60.0);
    let decoder = ScanDecoder::new(&grid, &geometry).expect("valid geometry");
    let scan = ranges(720);
    let mut obs = Observation::empty(&grid);
    c.bench_function("decode_720_beams_50x50", |b| {
        b.iter(|| decoder.decode(black_box(&scan), black_box(&mut obs)))
    });
    c.bench_function("decode_720_beams_50x50_portable", |b| {
        b.iter(|| decoder.decode_portable(black_box(&scan), black_box(&mut obs)))
    });
    c.bench_function("build_table_720_beams_50x50", |b| {
        b.iter(|| ScanDecoder::new(black_box(&grid), black_box(&geometry)))
    });
}

criterion_group!(benches, bench_decode);
criterion_main!(benches);
