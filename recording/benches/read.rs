//! Reading throughput of each format (scans/s): a generated file of 1,000
//! scans of 768 beams (the legtracker scanner's size) per format, opened
//! and read through with `recording::open` (topic listing included).

#[path = "../tests/support/mod.rs"]
mod support;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use recording::mcap::{McapWriter, WriterOptions};
use support::{Conn, Scratch, bag, flaser, scan_msgs, scans};

const SCANS: usize = 1000;
const BEAMS: usize = 768;

fn read_all(path: &std::path::Path) -> usize {
    let mut n = 0;
    for scan in recording::open(path, None).unwrap() {
        n += scan.unwrap().ranges.len();
    }
    n
}

fn bench(c: &mut Criterion) {
    let input = scans(SCANS, BEAMS);
    let dir = Scratch::new("bench.mcap");
    let mut files = Vec::new();
    for (name, compression) in [
        ("mcap-none", None),
        ("mcap-zstd", Some(mcap::Compression::Zstd)),
    ] {
        let path = dir.sibling(&format!("{name}.mcap"));
        let mut w = McapWriter::create(
            &path,
            &WriterOptions {
                compression,
                ..WriterOptions::default()
            },
        )
        .unwrap();
        for s in &input {
            w.write_scan("/scan", s).unwrap();
        }
        w.finish().unwrap();
        files.push((name, path));
    }
    let bag_path = dir.sibling("bench.bag");
    std::fs::write(
        &bag_path,
        bag(&[Conn::scan("/scan")], &scan_msgs(&input, 0), 100, true),
    )
    .unwrap();
    files.push(("rosbag1", bag_path));
    let carmen_path = dir.sibling("bench.log");
    let text: String = input
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let ranges: Vec<f32> = s
                .ranges
                .iter()
                .map(|r| if r.is_finite() { *r } else { 0.0 })
                .collect();
            flaser(
                "FLASER",
                &ranges[..360],
                [0.0; 3],
                [0.0; 3],
                &format!("{}.5", 1000 + i),
            )
        })
        .collect();
    std::fs::write(&carmen_path, text).unwrap();
    files.push(("carmen-360", carmen_path));

    let mut group = c.benchmark_group("read");
    group.throughput(Throughput::Elements(SCANS as u64));
    group.sample_size(20);
    for (name, path) in &files {
        group.bench_function(*name, |b| b.iter(|| read_all(path)));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
