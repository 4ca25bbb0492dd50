//! MCAP: write → read round trips, the `mcap` crate's own reader on our
//! files, recorders killed mid-file, damaged files.

mod support;

use std::collections::BTreeMap;

use common::msg::{GridGeometry, OccupancyMsg};
use recording::mcap::{McapScans, McapWriter, ReadError, WriterOptions};
use recording::ros2::{
    CdrMessage, Header, LaserScan, Occupancy, OccupancyGrid, Status, Time, Truth, TruthObject,
    WeightsVersion, grid_origin,
};
use recording::{ReadEnd, RecordedScan};
use support::{Scratch, bits, scans};

fn write_scans(path: &std::path::Path, scans: &[RecordedScan], options: &WriterOptions) {
    let mut w = McapWriter::create(path, options).unwrap();
    for s in scans {
        w.write_scan("/scan", s).unwrap();
    }
    w.finish().unwrap();
}

fn read_all(path: &std::path::Path) -> (Vec<RecordedScan>, Option<ReadEnd>) {
    let mut reader = McapScans::open(path, None).unwrap();
    let out = (&mut reader).map(|s| s.unwrap()).collect();
    (out, reader.end())
}

fn uncompressed(chunk_size: u64) -> WriterOptions {
    WriterOptions {
        chunk_size,
        compression: None,
    }
}

#[test]
fn scans_round_trip_bit_identical_in_every_compression() {
    let input = scans(120, 541);
    for compression in [
        None,
        Some(mcap::Compression::Zstd),
        Some(mcap::Compression::Lz4),
    ] {
        let file = Scratch::new("round.mcap");
        let options = WriterOptions {
            chunk_size: 16 * 1024,
            compression,
        };
        write_scans(file.path(), &input, &options);
        let (output, end) = read_all(file.path());
        assert_eq!(end, Some(ReadEnd::Complete), "{compression:?}");
        assert_eq!(output.len(), input.len(), "{compression:?}");
        for (a, b) in input.iter().zip(&output) {
            assert_eq!(bits(&a.ranges), bits(&b.ranges));
            assert_eq!(a.geometry, b.geometry);
            assert_eq!((a.stamp_ns, &a.frame_id), (b.stamp_ns, &b.frame_id));
        }
    }
}

fn occupancy_msg() -> Box<OccupancyMsg> {
    // SAFETY: OccupancyMsg is plain old data (integers and floats), for
    // which all-zero bytes are a valid value.
    let mut m: Box<OccupancyMsg> = unsafe { Box::new_zeroed().assume_init() };
    m.seq = 42;
    m.scan_stamp_ns = 3_000_000_123;
    m.run_id = 9;
    m.weights_version = 3;
    m.geometry = GridGeometry {
        width: 4,
        height: 3,
        resolution: 0.5,
        robot_row: 2,
        robot_col: 1,
    };
    for i in 0..12 {
        m.probabilities[i] = i as f32 / 11.0 + 1e-7;
    }
    m
}

#[test]
fn every_channel_type_is_read_back_by_the_mcap_crates_own_reader() {
    let file = Scratch::new("all.mcap");
    let input = scans(5, 16);
    let occ = occupancy_msg();
    let truth = Truth {
        header: Header {
            stamp: Time::from_ns(5),
            frame_id: "laser".into(),
        },
        seq: 1,
        episode: 2,
        geometry: occ.geometry,
        objects: vec![TruthObject {
            id: 7,
            shape: 1,
            centre: [1.5, -2.0],
            velocity: [0.1, 0.2],
            size: 0.4,
        }],
        cells: (0..12).map(|i| (i % 2) as u8).collect(),
    };
    let weights = WeightsVersion {
        header: Header::default(),
        run_id: 11,
        version: 4,
        iteration: 1000,
        loss: 0.25,
        geometry: occ.geometry,
        checksum: 0xdead_beef,
    };
    let status = Status::from_msg(&common::msg::StatusMsg {
        seq: 3,
        role: 2,
        rejections: [1, 2, 3, 4, 5, 6, 7],
        ..Default::default()
    });
    let mut w = McapWriter::create(file.path(), &WriterOptions::default()).unwrap();
    for s in &input {
        w.write_scan("/dt/scan", s).unwrap();
    }
    let grid = OccupancyGrid::from_occupancy(&occ, "laser").unwrap();
    let full = Occupancy::from_msg(&occ, "laser").unwrap();
    w.write("/dt/occupancy", 10, 10, &grid).unwrap();
    w.write("/dt/occupancy_full", 10, 10, &full).unwrap();
    w.write("/dt/truth", 11, 11, &truth).unwrap();
    w.write("/dt/weights", 12, 12, &weights).unwrap();
    w.write("/dt/status", 13, 13, &status).unwrap();
    // One topic, one type.
    let err = w
        .write("/dt/status", 14, 14, &weights)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("already carries deeptrack_msgs/msg/Status"),
        "{err}"
    );
    w.finish().unwrap();

    // The mcap crate's reader, on the bytes, independent of McapScans.
    let bytes = std::fs::read(file.path()).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, 5 + 5);
    let mut by_topic: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().expect("a schema");
        assert_eq!(m.channel.message_encoding, "cdr");
        assert_eq!(schema.encoding, "ros2msg");
        let text = std::str::from_utf8(&schema.data).unwrap();
        assert!(text.contains("MSG: std_msgs/Header\n"), "{}", schema.name);
        let expect = match m.channel.topic.as_str() {
            "/dt/scan" => LaserScan::TYPE_NAME,
            "/dt/occupancy" => OccupancyGrid::TYPE_NAME,
            "/dt/occupancy_full" => Occupancy::TYPE_NAME,
            "/dt/truth" => Truth::TYPE_NAME,
            "/dt/weights" => WeightsVersion::TYPE_NAME,
            "/dt/status" => Status::TYPE_NAME,
            t => panic!("unexpected topic {t}"),
        };
        assert_eq!(schema.name, expect);
        by_topic
            .entry(m.channel.topic.clone())
            .or_default()
            .push(m.data.into_owned());
    }
    let decoded: Vec<LaserScan> = by_topic["/dt/scan"]
        .iter()
        .map(|d| LaserScan::decode(d).unwrap())
        .collect();
    for (a, b) in input.iter().zip(&decoded) {
        assert_eq!(bits(&a.ranges), bits(&b.ranges));
    }
    let g = OccupancyGrid::decode(&by_topic["/dt/occupancy"][0]).unwrap();
    assert_eq!(g, grid);
    assert_eq!(
        (g.info.width, g.info.height, g.info.resolution),
        (4, 3, 0.5)
    );
    assert_eq!(g.info.origin, grid_origin(&occ.geometry));
    // Map row 0 is the project's bottom row (row 2): probabilities 8..12 of 11.
    assert_eq!(g.data[..4], [73, 82, 91, 100]);
    assert_eq!(g.data[8..], [0, 9, 18, 27]);
    let f = Occupancy::decode(&by_topic["/dt/occupancy_full"][0]).unwrap();
    assert_eq!(bits(&f.probabilities), bits(&occ.probabilities[..12]));
    assert_eq!((f.seq, f.weights_version), (42, 3));
    assert_eq!(Truth::decode(&by_topic["/dt/truth"][0]).unwrap(), truth);
    assert_eq!(
        WeightsVersion::decode(&by_topic["/dt/weights"][0]).unwrap(),
        weights
    );
    assert_eq!(Status::decode(&by_topic["/dt/status"][0]).unwrap(), status);
}

#[test]
fn a_recorder_killed_mid_file_reads_to_its_last_complete_chunk() {
    let file = Scratch::new("full.mcap");
    let input = scans(200, 128);
    write_scans(file.path(), &input, &uncompressed(8 * 1024));
    let bytes = std::fs::read(file.path()).unwrap();
    // Top-level record offsets, walked by hand: the chunks' ends.
    let mut chunk_ends = Vec::new();
    let mut data_end = 0;
    let mut pos = 8;
    while pos + 9 <= bytes.len() - 8 {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        match op {
            0x06 => chunk_ends.push(pos + 9 + len),
            0x0f => data_end = pos + 9 + len,
            _ => {}
        }
        pos += 9 + len;
    }
    // Messages per chunk, by the mcap crate's own readers (same order).
    let per_chunk: Vec<usize> = mcap::read::LinearReader::new(&bytes)
        .unwrap()
        .filter_map(|r| match r.unwrap() {
            mcap::records::Record::Chunk { header, data } => Some(
                mcap::read::ChunkReader::new(header, &data)
                    .unwrap()
                    .filter(|r| matches!(r, Ok(mcap::records::Record::Message { .. })))
                    .count(),
            ),
            _ => None,
        })
        .collect();
    assert_eq!(per_chunk.len(), chunk_ends.len());
    assert_eq!(per_chunk.iter().sum::<usize>(), input.len());
    assert!(chunk_ends.len() > 10, "{} chunks", chunk_ends.len());
    let cut_file = Scratch::new("cut.mcap");
    for cut in [
        9,
        chunk_ends[0] - 1,
        chunk_ends[0],
        chunk_ends[3] + 5,
        chunk_ends[7] + 40,
        bytes.len() / 2,
        data_end - 1,
        data_end,
        bytes.len() - 9,
    ] {
        std::fs::write(cut_file.path(), &bytes[..cut]).unwrap();
        if cut < chunk_ends[0] {
            // Not even the channel is complete: opening says so.
            let msg = McapScans::open(cut_file.path(), None)
                .err()
                .unwrap()
                .to_string();
            assert!(msg.contains("file truncated at byte"), "{msg}");
            continue;
        }
        let (output, end) = read_all(cut_file.path());
        // Every scan of every chunk that ends before the cut, and no other.
        let expected: usize = chunk_ends
            .iter()
            .zip(&per_chunk)
            .filter(|(end, _)| **end <= cut)
            .map(|(_, n)| n)
            .sum();
        assert_eq!(output.len(), expected, "cut at {cut}");
        for (a, b) in input.iter().zip(&output) {
            assert_eq!(bits(&a.ranges), bits(&b.ranges));
        }
        match end {
            // The data section is whole: a cut summary loses no scan.
            Some(ReadEnd::Complete) if cut >= data_end => {}
            Some(ReadEnd::Truncated { offset, file_len }) if cut < data_end => {
                assert_eq!(file_len, cut as u64);
                assert!(
                    offset <= cut as u64 && offset >= 8,
                    "cut {cut} offset {offset}"
                );
                let msg = end.unwrap().to_string();
                assert!(
                    msg.contains(&format!("truncated at byte {offset} of {cut}")),
                    "{msg}"
                );
            }
            other => panic!("cut at {cut}: {other:?}"),
        }
    }
}

#[test]
fn damaged_files_name_the_file_and_what_was_expected() {
    let file = Scratch::new("good.mcap");
    write_scans(file.path(), &scans(30, 64), &uncompressed(4096));
    let bytes = std::fs::read(file.path()).unwrap();
    let bad = Scratch::new("bad.mcap");

    let mut b = bytes.clone();
    b[1] = b'X';
    std::fs::write(bad.path(), &b).unwrap();
    let err = McapScans::open(bad.path(), None).err().unwrap();
    assert!(matches!(err, ReadError::BadMagic { .. }));
    let msg = err.to_string();
    assert!(
        msg.contains("bad.mcap") && msg.contains("MCAP magic"),
        "{msg}"
    );

    // A flipped byte inside the first chunk's records: its CRC fails.
    let first_chunk = 8 + 9 + u64::from_le_bytes(bytes[9..17].try_into().unwrap()) as usize;
    assert_eq!(bytes[first_chunk], 0x06, "the chunk follows the header");
    let mut b = bytes.clone();
    let inside = first_chunk + 9 + 60 + 200;
    b[inside] ^= 0x40;
    std::fs::write(bad.path(), &b).unwrap();
    let err = McapScans::open(bad.path(), None).err().unwrap();
    let msg = err.to_string();
    assert!(
        msg.contains("bad.mcap")
            && msg.contains(&format!("at byte {first_chunk}"))
            && msg.contains("CRC"),
        "{msg}"
    );

    // Wrong type on the chosen topic, unknown topics, no choice among several.
    let mixed = Scratch::new("mixed.mcap");
    let mut w = McapWriter::create(mixed.path(), &WriterOptions::default()).unwrap();
    let s = &scans(1, 8)[0];
    w.write_scan("/front", s).unwrap();
    w.write_scan("/rear", s).unwrap();
    w.write(
        "/grid",
        1,
        1,
        &OccupancyGrid::from_occupancy(&occupancy_msg(), "laser").unwrap(),
    )
    .unwrap();
    w.finish().unwrap();
    let msg = McapScans::open(mixed.path(), Some("/grid"))
        .err()
        .unwrap()
        .to_string();
    assert!(
        msg.contains("nav_msgs/msg/OccupancyGrid in cdr")
            && msg.contains("expected sensor_msgs/msg/LaserScan in cdr")
            && msg.contains("mixed.mcap"),
        "{msg}"
    );
    let msg = McapScans::open(mixed.path(), Some("/nope"))
        .err()
        .unwrap()
        .to_string();
    assert!(
        msg.contains("no such topic") && msg.contains("/front, /rear"),
        "{msg}"
    );
    let msg = McapScans::open(mixed.path(), None)
        .err()
        .unwrap()
        .to_string();
    assert!(msg.contains("several (/front, /rear)"), "{msg}");
    let rear: Vec<_> = McapScans::open(mixed.path(), Some("/rear"))
        .unwrap()
        .collect();
    assert_eq!(rear.len(), 1);
}

/// The child side of the `kill -9` test: writes scan `i` (every range `i`)
/// to `path` until it is killed (or, bounded, a million scans).
fn write_until_killed(path: &std::path::Path) {
    let mut w = McapWriter::create(path, &uncompressed(4096)).unwrap();
    let template = &scans(1, 64)[0];
    for i in 0..1_000_000u64 {
        let scan = RecordedScan {
            stamp_ns: 1_000 + i,
            ranges: vec![i as f32; 64],
            ..template.clone()
        };
        w.write_scan("/scan", &scan).unwrap();
    }
}

#[test]
fn a_writer_killed_with_sigkill_leaves_its_complete_chunks_readable() {
    const CHILD: &str = "DT_REC_SIGKILL_CHILD";
    if let Some(path) = std::env::var_os(CHILD) {
        write_until_killed(std::path::Path::new(&path));
        return;
    }
    let file = Scratch::new("killed.mcap");
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "a_writer_killed_with_sigkill_leaves_its_complete_chunks_readable",
            "--nocapture",
        ])
        .env(CHILD, file.path())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait (bounded) until the writer has put a good part of a file down.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while std::fs::metadata(file.path()).map_or(0, |m| m.len()) < 200_000 {
        assert!(
            std::time::Instant::now() < deadline,
            "the writer wrote too little"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the writer ended early"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let len = std::fs::metadata(file.path()).unwrap().len();
    let (got, end) = read_all(file.path());
    assert!(got.len() > 100, "{} scans", got.len());
    for (i, s) in got.iter().enumerate() {
        assert_eq!(s.stamp_ns, 1_000 + i as u64);
        assert!(s.ranges.iter().all(|r| *r == i as f32), "scan {i}");
    }
    match end {
        Some(ReadEnd::Truncated { offset, file_len }) => {
            assert_eq!(file_len, len);
            // At most one chunk (4 KiB of records and its indexes) is lost.
            assert!(len - offset < 16 * 1024, "stopped at {offset} of {len}");
        }
        other => panic!("{other:?}"),
    }
}
