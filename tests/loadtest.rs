//! `deeptrack loadtest --json` end to end: a row asked for a rate no
//! machine here keeps is marked invalid, saying why, and every row carries
//! the filter's misses by cause and what became of its real-time requests.

mod support;

use std::time::Duration;

use common::msg::RtGrant;
use common::summary::LoadtestReport;
use support::Child;

#[test]
fn a_row_far_below_its_asked_rate_is_invalid_in_the_json() {
    // 100 kHz is over 30 times what one filter step allows (~300 us): the
    // answers come at the filter's pace and the scan buffer overflows.
    // (The load test runs each row in an instance and iceoryx2 prefix named
    // after its own pid, and removes the row's shared memory.)
    let mut loadtest = Child::spawn(
        "deeptrack",
        &[
            "loadtest",
            "--rates",
            "100000",
            "--trainer",
            "off",
            "--steps",
            "300",
            "--json",
        ]
        .map(String::from),
    );
    let status = loadtest
        .process
        .wait_timeout(Duration::from_secs(180))
        .unwrap()
        .expect("one load-test row within 180 s");
    assert!(status.success(), "{:?}", loadtest.lines());
    let stdout = loadtest.process.stdout();
    let report: LoadtestReport = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("the output is a load-test report: {e}: {stdout}"));
    let [row] = &report.rows[..] else {
        panic!("one row: {report:?}");
    };
    assert_eq!(row.rate_hz, Some(100_000.0));
    assert!(row.achieved_hz < 0.9 * 100_000.0, "{row:?}");
    assert!(!row.valid, "{row:?}");
    assert!(
        row.invalid_reasons[0].starts_with("achieved ")
            && row.invalid_reasons[0].ends_with(" Hz of the 100000 Hz asked (below 90 %)"),
        "{row:?}"
    );
    assert_eq!(
        row.misses,
        row.misses_late_input + row.misses_slow_step,
        "{row:?}"
    );
    // The load test pins the filter to core 0 and asks SCHED_FIFO 50.
    assert_ne!(row.pinned, RtGrant::NotAsked, "{row:?}");
    assert_ne!(row.sched_fifo, RtGrant::NotAsked, "{row:?}");
    for key in [
        "valid",
        "invalid_reasons",
        "misses_late_input",
        "misses_slow_step",
        "pinned",
        "sched_fifo",
    ] {
        assert!(stdout.contains(&format!("\"{key}\":")), "{key}: {stdout}");
    }
}
