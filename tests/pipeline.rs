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
