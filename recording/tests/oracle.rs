//! Independent oracle: the Python `mcap` + `mcap-ros2-support` packages decode
//! our MCAP files (odometry included), and `rosbags` writes a ROS 1 bag our
//! reader must read and a drive with odometry and tf (a ROS 1 bag and a rosbag2
//! MCAP) whose poses our readers must give every scan (tests/oracle/oracle.py).
//! Runs when `DEEPTRACK_PYORACLE` names a Python with those packages (`.ci/run`
//! sets one up); otherwise it says it was skipped and passes, so `cargo test`
//! works on a plain clone.

mod support;

use std::path::Path;
use std::process::Command;

use common::msg::{GridGeometry, OccupancyMsg};
use recording::mcap::{McapWriter, WriterOptions};
use recording::ros2::{Occupancy, OccupancyGrid, grid_origin};
use recording::rosbag1::BagScans;
use recording::{ReadEnd, RecordedScan};
use serde_json::Value;
use support::{Scratch, scans};

fn python() -> Option<String> {
    match std::env::var("DEEPTRACK_PYORACLE") {
        Ok(p) if !p.is_empty() => Some(p),
        _ => {
            println!("SKIPPED: DEEPTRACK_PYORACLE is not set (see .ci/run)");
            None
        }
    }
}

fn run(python: &str, args: &[&str]) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/oracle/oracle.py");
    let out = Command::new(python)
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "oracle {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The oracle's encoding of an f32: its bits, NaN as "nan".
fn oracle_bits(v: f32) -> Value {
    if v.is_nan() {
        Value::from("nan")
    } else {
        Value::from(v.to_bits())
    }
}

fn oracle_ranges(r: &[f32]) -> Value {
    Value::Array(r.iter().map(|v| oracle_bits(*v)).collect())
}

#[test]
fn python_mcap_ros2_decodes_our_scans_and_grids() {
    let Some(python) = python() else { return };
    let file = Scratch::new("oracle.mcap");
    let input = scans(30, 97);
    // SAFETY: OccupancyMsg is plain old data, valid as all-zero bytes.
    let mut occ: Box<OccupancyMsg> = unsafe { Box::new_zeroed().assume_init() };
    occ.seq = 77;
    occ.scan_stamp_ns = input[0].stamp_ns;
    occ.geometry = GridGeometry {
        width: 5,
        height: 3,
        resolution: 0.25,
        robot_row: 2,
        robot_col: 2,
    };
    for i in 0..15 {
        occ.probabilities[i] = i as f32 / 14.0;
    }
    let grid = OccupancyGrid::from_occupancy(&occ, "laser").unwrap();
    let mut w = McapWriter::create(
        file.path(),
        &WriterOptions {
            chunk_size: 8192,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    for s in &input {
        w.write_scan("/scan", s).unwrap();
    }
    w.write("/occupancy", 1, 1, &grid).unwrap();
    w.write(
        "/occupancy_full",
        1,
        1,
        &Occupancy::from_msg(&occ, "laser").unwrap(),
    )
    .unwrap();
    let odom_header = recording::ros2::Header {
        stamp: recording::ros2::Time::from_ns(input[0].stamp_ns),
        frame_id: "odom".into(),
    };
    let odometry = recording::ros2::Odometry::planar(odom_header, "laser", 1.5, -0.25, 2.0);
    w.write("/odom", 2, 2, &odometry).unwrap();
    w.finish().unwrap();

    let decoded = run(&python, &["decode", file.path().to_str().unwrap()]);
    let items = decoded.as_array().unwrap();
    assert_eq!(items.len(), 33);
    let scans: Vec<&Value> = items.iter().filter(|m| m["topic"] == "/scan").collect();
    assert_eq!(scans.len(), input.len());
    for (a, m) in input.iter().zip(scans) {
        assert_eq!(m["schema"], "sensor_msgs/msg/LaserScan");
        assert_eq!(m["encoding"], "cdr");
        let ns = m["sec"].as_u64().unwrap() * 1_000_000_000 + m["nanosec"].as_u64().unwrap();
        assert_eq!(ns, a.stamp_ns);
        assert_eq!(m["log_time"].as_u64().unwrap(), a.stamp_ns);
        assert_eq!(m["frame_id"], "laser");
        let g = a.geometry;
        assert_eq!(m["angle_min"], oracle_bits(g.angle_min));
        assert_eq!(m["angle_increment"], oracle_bits(g.angle_increment));
        assert_eq!(m["range_min"], oracle_bits(g.range_min));
        assert_eq!(m["range_max"], oracle_bits(g.range_max));
        assert_eq!(m["scan_time"], oracle_bits(g.scan_time));
        assert_eq!(m["time_increment"], oracle_bits(g.time_increment));
        assert_eq!(m["ranges"], oracle_ranges(&a.ranges));
    }
    let g = items.iter().find(|m| m["topic"] == "/occupancy").unwrap();
    assert_eq!(g["schema"], "nav_msgs/msg/OccupancyGrid");
    assert_eq!(
        (g["width"].as_u64(), g["height"].as_u64()),
        (Some(5), Some(3))
    );
    assert_eq!(g["resolution"], oracle_bits(0.25));
    let origin = grid_origin(&occ.geometry);
    let expect: Vec<f64> = origin
        .position
        .iter()
        .chain(&origin.orientation)
        .copied()
        .collect();
    assert_eq!(g["origin"], serde_json::json!(expect));
    let data: Vec<i64> = grid.data.iter().map(|v| *v as i64).collect();
    assert_eq!(g["data"], serde_json::json!(data));
    let f = items
        .iter()
        .find(|m| m["topic"] == "/occupancy_full")
        .unwrap();
    assert_eq!(f["schema"], "deeptrack_msgs/msg/Occupancy");
    assert_eq!(f["seq"], 77);
    assert_eq!(f["probabilities"], oracle_ranges(&occ.probabilities[..15]));
    let o = items.iter().find(|m| m["topic"] == "/odom").unwrap();
    assert_eq!(o["schema"], "nav_msgs/msg/Odometry");
    assert_eq!(
        (&o["frame_id"], &o["child_frame_id"]),
        (&"odom".into(), &"laser".into())
    );
    let p = &odometry.pose;
    let expect: Vec<f64> = p.position.iter().chain(&p.orientation).copied().collect();
    assert_eq!(o["pose"], serde_json::json!(expect));
}

#[test]
fn our_reader_reads_a_bag_written_by_rosbags() {
    let Some(python) = python() else { return };
    let file = Scratch::new("rosbags.bag");
    let written = run(
        &python,
        &["write-bag", file.path().to_str().unwrap(), "40", "121"],
    );
    let written = written.as_array().unwrap();
    let mut reader = BagScans::open(file.path(), None).unwrap();
    assert_eq!(reader.topic(), "/oracle_scan");
    let got: Vec<RecordedScan> = (&mut reader).map(|s| s.unwrap()).collect();
    assert_eq!(reader.end(), Some(ReadEnd::Complete));
    assert_eq!(got.len(), written.len());
    assert_eq!(got.len(), 40);
    for (s, w) in got.iter().zip(written) {
        assert_eq!(s.stamp_ns, w["stamp_ns"].as_u64().unwrap());
        assert_eq!(s.frame_id, w["frame_id"].as_str().unwrap());
        assert_eq!(s.geometry.beam_count, 121);
        assert_eq!(oracle_bits(s.geometry.angle_min), w["angle_min"]);
        assert_eq!(
            oracle_bits(s.geometry.angle_increment),
            w["angle_increment"]
        );
        assert_eq!(oracle_bits(s.geometry.range_min), w["range_min"]);
        assert_eq!(oracle_bits(s.geometry.range_max), w["range_max"]);
        assert_eq!(oracle_ranges(&s.ranges), w["ranges"]);
    }
}

#[test]
fn poses_of_a_drive_written_by_rosbags_reach_every_scan() {
    use recording::poses::PoseSource;
    let Some(python) = python() else { return };
    let dir = Scratch::new("drive.bag");
    let mcap_dir = dir.sibling("drive_mcap");
    let bag_expect = run(
        &python,
        &["write-drive", dir.path().to_str().unwrap(), "bag"],
    );
    let mcap_expect = run(
        &python,
        &["write-drive", mcap_dir.to_str().unwrap(), "mcap"],
    );
    let mcap = mcap_dir.join("drive_mcap.mcap");
    let sources = [
        (
            PoseSource::Odometry {
                topic: "/odom".into(),
            },
            "base",
        ),
        (
            PoseSource::Tf {
                parent: "odom".into(),
                child: "base_link".into(),
            },
            "base",
        ),
        (
            PoseSource::Tf {
                parent: "odom".into(),
                child: "laser".into(),
            },
            "laser",
        ),
    ];
    for (path, expect) in [(dir.path(), &bag_expect), (mcap.as_path(), &mcap_expect)] {
        let expect = expect.as_array().unwrap();
        for (source, frame) in &sources {
            let mut reader = recording::open_with_poses(path, Some("/scan"), Some(source)).unwrap();
            let got: Vec<RecordedScan> = (&mut reader).map(|s| s.unwrap()).collect();
            assert_eq!(got.len(), expect.len(), "{path:?}");
            assert_eq!(reader.unposed(), 0);
            for (s, e) in got.iter().zip(expect) {
                assert_eq!(s.stamp_ns, e["stamp_ns"].as_u64().unwrap());
                let p = s.pose.unwrap();
                let want: Vec<f64> = e[*frame]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect();
                let dyaw = (p.yaw - want[2] + std::f64::consts::PI)
                    .rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                assert!(
                    (p.x - want[0]).abs() < 1e-9
                        && (p.y - want[1]).abs() < 1e-9
                        && dyaw.abs() < 1e-9,
                    "{path:?} {source:?} at {}: {p:?} vs {want:?}",
                    s.stamp_ns
                );
            }
        }
    }
}
