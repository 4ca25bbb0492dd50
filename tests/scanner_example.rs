//! The README's "real scanner" path: `examples/scanner_publisher` (a
//! stand-in driver, no simulator, no truth) feeds the real filter, which
//! answers every scan in order and sees the people the scans hit. The
//! example binary is built by `cargo test` (it builds every example).

mod support;

use std::time::{Duration, Instant};

use common::msg::OccupancyMsg;
use support::{Child, Pipeline};

const SCANS: u64 = 40;

#[test]
fn the_example_publisher_drives_the_filter() {
    let pipeline = Pipeline::new("scanner_example");
    let mut filter_args = pipeline.args();
    filter_args.extend(["--budget-ms", "1000"].map(String::from));
    let filter = Child::spawn("filter_process", &filter_args);
    filter.wait_for_line("filter: ready", Duration::from_secs(30));

    let ipc = &pipeline.ipc;
    let node = ipc.node("scanner_example_test").unwrap();
    let answers = ipc.subscriber::<OccupancyMsg>(&node).unwrap();

    let mut publisher_args = pipeline.args();
    publisher_args.extend(["--rate-hz", "100", "--scans", &SCANS.to_string()].map(String::from));
    let mut publisher = Child::spawn("examples/scanner_publisher", &publisher_args);

    let deadline = Instant::now() + Duration::from_secs(30);
    let mut next = 0;
    let mut confident_cells = 0;
    while next < SCANS {
        assert!(
            Instant::now() < deadline,
            "only {next} of {SCANS} scans were answered"
        );
        let Some(answer) = answers.receive().unwrap() else {
            std::thread::sleep(Duration::from_micros(200));
            continue;
        };
        assert_eq!(answer.seq, next, "one answer per scan, in order");
        let cells = (answer.geometry.width * answer.geometry.height) as usize;
        let probabilities = &answer.probabilities[..cells];
        assert!(probabilities.iter().all(|p| (0.0..=1.0).contains(p)));
        confident_cells = probabilities.iter().filter(|&&p| p >= 0.5).count();
        next += 1;
    }
    // Three people within range: the shipped weights mark what the scans hit.
    assert!(
        confident_cells > 0,
        "the last answer has no cell at p ≥ 0.5: the scans were not decoded into hits"
    );

    let status = publisher
        .process
        .wait_timeout(Duration::from_secs(10))
        .unwrap()
        .expect("the publisher exits after --scans");
    assert!(status.success(), "publisher: {status:?}");
    assert!(
        publisher
            .lines()
            .iter()
            .any(|l| l.contains(&format!("sent {SCANS} scans"))),
        "{:?}",
        publisher.lines()
    );
    drop(filter);
}
