//! Interoperability with an independent DDS implementation: a ROS 2 node
//! played by Eclipse Cyclone DDS from Python (tests/peer/peer.py, its own
//! IDL definitions of the ROS 2 types) publishes LaserScans to the bridge,
//! a real `filter_process` answers, and the peer decodes every
//! OccupancyGrid. Every participant is confined to loopback (Cyclone by
//! CYCLONEDDS_URI, the bridge by `--localhost-only`), each test on a DDS
//! domain of its own. Runs when `DEEPTRACK_PYORACLE` names a Python with
//! `cyclonedds` (`.ci/run` sets one up); otherwise it says it was skipped
//! and passes.

mod support;

use std::collections::BTreeSet;
use std::time::Duration;

use common::msg::{GridGeometry, ScanMsg};
use recording::ros2::grid_origin;
use serde_json::Value;
use support::{Rig, python};

/// `[sec, nanosec]` pairs of a peer report's list `key`.
fn stamps(report: &Value, key: &str) -> BTreeSet<(u64, u64)> {
    report[key]
        .as_array()
        .unwrap_or_else(|| panic!("the report has {key}: {report}"))
        .iter()
        .map(|s| (s[0].as_u64().unwrap(), s[1].as_u64().unwrap()))
        .collect()
}

/// Checks that every scan of the main phase got its grid, that every grid
/// answers a scan that was sent, with the geometry of the tiny grid and the
/// scan's frame; returns how many grids came back.
fn check_grids(report: &Value) -> usize {
    let sent = stamps(report, "sent");
    let mut all_sent = stamps(report, "warmup");
    all_sent.extend(&sent);
    let grids = report["grids"].as_array().expect("grids");
    let spec = test_support::tiny_grid();
    let origin = grid_origin(&GridGeometry::from(&spec));
    let mut answered = BTreeSet::new();
    for g in grids {
        let stamp = (
            g["stamp"][0].as_u64().unwrap(),
            g["stamp"][1].as_u64().unwrap(),
        );
        assert!(all_sent.contains(&stamp), "a grid for no sent scan: {g}");
        assert!(answered.insert(stamp), "two grids for one scan: {g}");
        assert_eq!(g["map_load_time"], g["stamp"], "{g}");
        assert_eq!(g["frame_id"], "laser_front", "{g}");
        assert_eq!(
            g["resolution"].as_f64().unwrap(),
            f64::from(spec.resolution)
        );
        assert_eq!(g["width"].as_u64().unwrap(), spec.width as u64);
        assert_eq!(g["height"].as_u64().unwrap(), spec.height as u64);
        assert_eq!(g["cells"].as_u64().unwrap(), spec.cells() as u64);
        let expected = origin.position.iter().chain(&origin.orientation);
        for (got, want) in g["origin"].as_array().unwrap().iter().zip(expected) {
            assert!((got.as_f64().unwrap() - want).abs() < 1e-9, "{g}");
        }
        let (min, max) = (g["min"].as_i64().unwrap(), g["max"].as_i64().unwrap());
        assert!((0..=100).contains(&min) && (0..=100).contains(&max), "{g}");
    }
    let missing: Vec<_> = sent.difference(&answered).collect();
    assert!(missing.is_empty(), "scans without a grid: {missing:?}");
    // The bridge's writers stayed alive for the peer throughout.
    assert_eq!(
        report["not_alive"],
        serde_json::json!([]),
        "{}",
        report["not_alive"]
    );
    grids.len()
}

fn counter(summary: &Value, key: &str) -> u64 {
    summary[key]
        .as_u64()
        .unwrap_or_else(|| panic!("the summary has {key}: {summary}"))
}

#[test]
fn a_cyclone_node_gets_a_grid_for_every_scan_with_the_scans_pose_and_probabilities() {
    let Some(python) = python() else { return };
    let mut rig = Rig::start(
        "ros2_default",
        0,
        &[
            "--odom-topic",
            "/odom",
            "--probabilities-topic",
            "/deeptrack/probabilities",
        ],
    );
    let ipc = &rig.pipeline.ipc;
    let node = ipc.node("ros2_test").unwrap();
    let scans = ipc.subscriber::<ScanMsg>(&node).unwrap();
    let report = rig.peer(
        &python,
        &["--count", "20", "--rate", "20", "--odom", "--probabilities"],
    );
    let grids = check_grids(&report);

    let spec = test_support::tiny_grid();
    let probabilities = report["probabilities"].as_array().unwrap();
    assert_eq!(probabilities.len(), grids);
    for p in probabilities {
        let (w, h) = (spec.width as u64, spec.height as u64);
        assert_eq!(
            p["dims"],
            serde_json::json!([["height", h, w * h], ["width", w, w]])
        );
        assert_eq!(p["cells"].as_u64().unwrap(), w * h);
        assert_eq!(p["in_unit_range"], true, "{p}");
    }

    // The peer's odometry put the base 0.1 m further along x and 0.05 rad
    // further round at each scan's stamp: every scan carries that pose.
    let mut poses = Vec::new();
    while let Some(scan) = scans.receive().unwrap() {
        poses.push(scan.pose.get().expect("every scan has a pose"));
    }
    assert_eq!(poses.len(), grids, "one scan published per grid");
    for (i, (x, y, yaw)) in poses.iter().enumerate() {
        let k = (x / 0.1).round();
        assert!(
            (x - 0.1 * k).abs() < 1e-9 && y.abs() < 1e-12,
            "{i}: {x} {y}"
        );
        assert!((yaw - 0.05 * k).abs() < 1e-9, "{i}: {x} {yaw}");
    }

    let summary = rig.stop_bridge();
    assert_eq!(counter(&summary, "grids_sent"), grids as u64, "{summary}");
    assert_eq!(counter(&summary, "probabilities_sent"), grids as u64);
    assert_eq!(counter(&summary, "scans_unposed"), 0);
    assert_eq!(summary["malformed"], serde_json::json!({}));
    assert!(counter(&summary, "peers_appeared") >= 1, "{summary}");
    assert_eq!(
        summary["scan_to_grid_us"]["count"].as_u64().unwrap(),
        grids as u64
    );
}

#[test]
fn the_same_on_a_non_default_domain_with_reliable_scans() {
    let Some(python) = python() else { return };
    let mut rig = Rig::start("ros2_domain", 42, &["--reliable"]);
    let report = rig.peer(&python, &["--count", "20", "--rate", "40", "--reliable"]);
    let grids = check_grids(&report);
    let summary = rig.stop_bridge();
    assert_eq!(counter(&summary, "grids_sent"), grids as u64, "{summary}");
    assert_eq!(counter(&summary, "scans_published"), grids as u64);
}

#[test]
fn malformed_samples_are_counted_by_reason_and_the_bridge_keeps_answering() {
    let Some(python) = python() else { return };
    let mut rig = Rig::start("ros2_malformed", 43, &["--reliable"]);
    let report = rig.peer(
        &python,
        &["--count", "10", "--rate", "20", "--reliable", "--malformed"],
    );
    check_grids(&report);
    let sent = report["malformed_sent"].as_object().unwrap();
    assert_eq!(sent.len(), 5, "{report}");
    // Each reason is logged on its first sample (the truncated one comes
    // from a second writer, so it may land after the valid scans).
    for reason in sent.keys() {
        rig.bridge.log.wait_for(
            &format!("malformed LaserScan ({reason}, 1 so far)"),
            Duration::from_secs(10),
        );
    }
    let summary = rig.stop_bridge();
    assert_eq!(
        summary["malformed"],
        Value::Object(sent.clone()),
        "{summary}"
    );
    assert_eq!(counter(&summary, "dds_read_errors"), 0);
    assert_eq!(
        counter(&summary, "scans_received"),
        counter(&summary, "scans_published") + sent.len() as u64,
        "{summary}"
    );
}

#[test]
fn a_peer_that_leaves_is_noticed_and_one_that_comes_back_is_served() {
    let Some(python) = python() else { return };
    let mut rig = Rig::start("ros2_peers", 44, &[]);
    let ipc = &rig.pipeline.ipc;
    let node = ipc.node("ros2_test").unwrap();
    let scans = ipc.subscriber::<ScanMsg>(&node).unwrap();
    let first = check_grids(&rig.peer(&python, &["--count", "5", "--rate", "20"]));
    rig.bridge
        .log
        .wait_for("ros2: peer lost", Duration::from_secs(20));
    // The second peer stamps its scans from the same start as the first,
    // as a bag played again does: its first scan resets the belief.
    let second = check_grids(&rig.peer(&python, &["--count", "5", "--rate", "20"]));
    let mut flags = Vec::new();
    while let Some(scan) = scans.receive().unwrap() {
        flags.push(scan.is_reset());
    }
    assert_eq!(flags.len(), first + second);
    assert!(flags[0] && flags[first], "{flags:?}");
    assert_eq!(flags.iter().filter(|r| **r).count(), 2, "{flags:?}");
    let summary = rig.stop_bridge();
    assert_eq!(
        counter(&summary, "grids_sent"),
        (first + second) as u64,
        "{summary}"
    );
    assert!(counter(&summary, "peers_appeared") >= 2, "{summary}");
    assert!(counter(&summary, "peers_lost") >= 1, "{summary}");
}
