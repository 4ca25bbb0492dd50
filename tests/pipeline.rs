//! sim_process → filter_process → a subscriber in this test, all separate
//! processes over iceoryx2: every scan gets exactly one occupancy answer,
//! in order, with its seq and stamp, and the filter reports no gaps.

mod support;

use std::time::{Duration, Instant};

use common::msg::{OccupancyMsg, ScanMsg};
use support::{Child, Pipeline};

const STEPS: u64 = 1000;

#[test]
fn every_scan_gets_exactly_one_answer_with_its_seq() {
    let pipeline = Pipeline::new("pipeline");
    let node = pipeline.ipc.node("pipeline_test").unwrap();
    let scans = pipeline.ipc.subscriber::<ScanMsg>(&node).unwrap();
    let answers = pipeline.ipc.subscriber::<OccupancyMsg>(&node).unwrap();

    let mut filter_args = pipeline.args();
    filter_args.extend(["--untrained", "--wait", "block", "--budget-ms", "100"].map(String::from));
    let filter = Child::spawn("filter_process", &filter_args);
    filter.wait_for_line(filter_process::READY_LINE, Duration::from_secs(30));

    let mut sim_args = pipeline.args();
    sim_args.extend(
        [
            "--rate-hz",
            "200",
            "--steps",
            &STEPS.to_string(),
            "--seed",
            "3",
        ]
        .map(String::from),
    );
    let mut sim = Child::spawn("sim_process", &sim_args);

    let (mut scan_seqs, mut answered) = (Vec::new(), Vec::new());
    let deadline = Instant::now() + Duration::from_secs(60);
    while answered.len() < STEPS as usize {
        while let Some(s) = scans.receive().unwrap() {
            scan_seqs.push((s.seq, s.stamp_ns));
        }
        while let Some(a) = answers.receive().unwrap() {
            assert!(
                a.publish_stamp_ns >= a.scan_stamp_ns,
                "answers come after their scan"
            );
            answered.push((a.seq, a.scan_stamp_ns));
        }
        assert!(
            Instant::now() < deadline,
            "only {} of {STEPS} answers arrived (sim: {:?})",
            answered.len(),
            sim.lines().last()
        );
        std::hint::spin_loop();
    }
    assert!(
        sim.process
            .wait_timeout(Duration::from_secs(30))
            .unwrap()
            .is_some(),
        "sim_process finishes"
    );
    while let Some(s) = scans.receive().unwrap() {
        scan_seqs.push((s.seq, s.stamp_ns));
    }
    assert_eq!(scan_seqs.len(), STEPS as usize, "the test saw every scan");
    assert_eq!(
        answered, scan_seqs,
        "one answer per scan, in order, with its seq and stamp"
    );
    assert!(answers.receive().unwrap().is_none(), "no extra answers");
}

/// `filter_process --weights people-indoor` with no grid flags runs the
/// grid those built-in weights carry (80x80 cells of 0.2 m) and answers the
/// people-indoor world's scans on it.
#[test]
fn the_people_indoor_weights_run_their_own_grid_without_grid_flags() {
    const SCANS: usize = 60;
    let pipeline = Pipeline::new("pipeline_people");
    let node = pipeline.ipc.node("pipeline_test").unwrap();
    let answers = pipeline.ipc.subscriber::<OccupancyMsg>(&node).unwrap();

    let mut filter_args = pipeline.args();
    filter_args.extend(
        [
            "--weights",
            "people-indoor",
            "--wait",
            "block",
            "--budget-ms",
            "1000",
        ]
        .map(String::from),
    );
    let filter = Child::spawn("filter_process", &filter_args);
    filter.wait_for_line(filter_process::READY_LINE, Duration::from_secs(30));

    let grid = simulator::PEOPLE_INDOOR_GRID;
    let mut sim_args = pipeline.args();
    sim_args.extend(
        [
            "--world",
            "people-indoor",
            "--rate-hz",
            "100",
            "--seed",
            "3",
        ]
        .map(String::from),
    );
    sim_args.extend(["--steps".to_string(), SCANS.to_string()]);
    sim_args.extend(deeptrack::stages::grid_args(&grid));
    let _sim = Child::spawn("sim_process", &sim_args);

    let mut answered = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while answered.len() < SCANS {
        while let Some(a) = answers.receive().unwrap() {
            answered.push(a.geometry);
        }
        assert!(
            Instant::now() < deadline,
            "only {} of {SCANS} answers arrived (filter: {:?})",
            answered.len(),
            filter.lines().last()
        );
        std::hint::spin_loop();
    }
    let expected = common::msg::GridGeometry::from(&grid);
    assert!(
        answered.iter().all(|g| *g == expected),
        "every answer is on the weights' grid {expected:?}: {:?}",
        answered.first()
    );
}
