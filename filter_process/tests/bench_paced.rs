//! `filter_process bench --rate-hz`: the steps are paced like a scanner
//! (the run lasts at least its scans' periods) and the JSON says the rate;
//! a rate that is no rate is refused in one line naming the flag.

use std::process::Command;
use std::time::Instant;

use common::summary::FilterBench;

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_filter_process"))
        .arg("bench")
        .args(args)
        .output()
        .expect("the filter binary runs")
}

#[test]
fn paced_steps_wait_for_each_scans_period_and_say_their_rate() {
    let started = Instant::now();
    let out = bench(&["--json", "--steps", "20", "--rate-hz", "400"]);
    let wall = started.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = String::from_utf8_lossy(&out.stdout);
    let b: FilterBench = serde_json::from_str(line.trim()).unwrap();
    assert_eq!((b.rate_hz, b.steps), (Some(400.0), 20));
    // 200 warm-up and 20 timed scans, each due 2.5 ms after the one before.
    assert!(wall >= 220.0 / 400.0, "{wall} s");
    // A hybrid wait (sleep, then spin the last 1 ms) paces the same.
    let started = Instant::now();
    let out = bench(&[
        "--json",
        "--steps",
        "20",
        "--rate-hz",
        "400",
        "--spin-us",
        "1000",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(started.elapsed().as_secs_f64() >= 220.0 / 400.0);
    // Back to back, no rate is reported.
    let out = bench(&["--json", "--steps", "20"]);
    let b: FilterBench = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!(b.rate_hz, None);
}

#[test]
fn a_rate_that_is_no_rate_is_refused_naming_the_flag() {
    for bad in ["0", "-5", "NaN", "inf"] {
        let out = bench(&["--steps", "5", &format!("--rate-hz={bad}")]);
        assert!(!out.status.success(), "{bad}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--rate-hz"), "{bad}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{bad}: {err}");
    }
}
