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
    // Sleeping, then spinning the last 1 ms, paces the same.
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
    // So does the filter's own hybrid wait (warm-up bursts the last 1 ms),
    // and the JSON says its window.
    let started = Instant::now();
    let out = bench(&[
        "--json",
        "--steps",
        "20",
        "--rate-hz",
        "400",
        "--warm-up-us",
        "1000",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(started.elapsed().as_secs_f64() >= 220.0 / 400.0);
    let b: FilterBench = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!((b.rate_hz, b.warm_up_us), (Some(400.0), Some(1000)));
    // Back to back, no rate is reported.
    let out = bench(&["--json", "--steps", "20"]);
    let b: FilterBench = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!((b.rate_hz, b.warm_up_us), (None, None));
    // A warm-up window needs a rate, and not a spin as well.
    for args in [
        &["--warm-up-us", "500"][..],
        &[
            "--rate-hz",
            "100",
            "--warm-up-us",
            "500",
            "--spin-us",
            "100",
        ][..],
    ] {
        let out = bench(&[&["--steps", "5"][..], args].concat());
        assert!(!out.status.success(), "{args:?}");
    }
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
