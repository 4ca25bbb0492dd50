//! The README's "Bring your own scanner" path end to end, through the two examples:
//! `examples/scanner_publisher` (a stand-in driver, no simulator, no truth)
//! feeds the real filter, and `examples/occupancy_consumer` (what a planner
//! downstream does) reads every answer, in order, and finds the person the
//! scans hit nearest. `cargo test` builds every example.

mod support;

use std::time::Duration;

use support::{Child, Pipeline};

const SCANS: u64 = 40;

/// One stdout line of the consumer: `seq S age A ms weights vW occupied N
/// cells nearest D m at B° (p P)` (or `nearest none`).
struct Answer {
    seq: u64,
    occupied: usize,
    nearest: Option<(f32, f32)>,
}

fn parse(line: &str) -> Answer {
    let words: Vec<&str> = line.split_whitespace().collect();
    let after = |key: &str| {
        let i = words
            .iter()
            .position(|w| *w == key)
            .unwrap_or_else(|| panic!("no {key:?} in {line:?}"));
        words[i + 1]
    };
    let number = |s: &str| {
        s.trim_end_matches('°')
            .parse::<f32>()
            .unwrap_or_else(|e| panic!("{s:?} in {line:?}: {e}"))
    };
    Answer {
        seq: after("seq").parse().unwrap(),
        occupied: after("occupied").parse().unwrap(),
        nearest: (after("nearest") != "none")
            .then(|| (number(after("nearest")), number(after("at")))),
    }
}

#[test]
fn the_example_publisher_drives_the_filter_and_the_example_consumer_reads_it() {
    let pipeline = Pipeline::new("scanner_example");
    let mut filter_args = pipeline.args();
    filter_args.extend(["--budget-ms", "1000"].map(String::from));
    let filter = Child::spawn("filter_process", &filter_args);
    filter.wait_for_line(filter_process::READY_LINE, Duration::from_secs(30));

    let mut consumer_args = pipeline.args();
    consumer_args.extend(["--count", &SCANS.to_string()].map(String::from));
    let mut consumer = Child::spawn("examples/occupancy_consumer", &consumer_args);
    consumer.wait_for_line("occupancy_consumer: ready", Duration::from_secs(30));

    let mut publisher_args = pipeline.args();
    publisher_args.extend(["--rate-hz", "100", "--scans", &SCANS.to_string()].map(String::from));
    let mut publisher = Child::spawn("examples/scanner_publisher", &publisher_args);

    for (who, child) in [("publisher", &mut publisher), ("consumer", &mut consumer)] {
        let status = child
            .process
            .wait_timeout(Duration::from_secs(30))
            .unwrap()
            .unwrap_or_else(|| panic!("the {who} did not finish its {SCANS} messages"));
        assert!(status.success(), "{who}: {status:?}");
    }
    assert!(
        publisher
            .lines()
            .iter()
            .any(|l| l.contains(&format!("sent {SCANS} scans"))),
        "{:?}",
        publisher.lines()
    );
    assert!(
        !consumer.lines().iter().any(|l| l.starts_with("gap")),
        "{:?}",
        consumer.lines()
    );

    let answers: Vec<Answer> = consumer.process.stdout().lines().map(parse).collect();
    let seqs: Vec<u64> = answers.iter().map(|a| a.seq).collect();
    assert_eq!(
        seqs,
        (0..SCANS).collect::<Vec<_>>(),
        "one answer per scan, in order"
    );
    // The nearest person orbits at 6 m (body radius 0.5 m), starting straight
    // ahead and turning 0.3 rad/s: 0.4 s of scans leave it within 7° of +x.
    let last = answers.last().unwrap();
    assert!(
        last.occupied > 0,
        "the shipped weights mark what the scans hit"
    );
    let (distance, bearing) = last.nearest.expect("an occupied cell");
    assert!(
        (4.5..=7.0).contains(&distance),
        "nearest occupied cell at {distance} m"
    );
    assert!(bearing.abs() <= 20.0, "nearest occupied cell at {bearing}°");
    drop(filter);
}
