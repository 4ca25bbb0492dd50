//! `filter_process bench`'s flags through the binary.
//!
//! `--rate-hz`: the steps are paced like a scanner (the run lasts at least
//! its scans' periods) and the JSON says the rate; a rate that is no rate
//! is refused in one line naming the flag. `--untrained`: the step timed
//! on any grid the flags give (issue 22's deployment geometries), where
//! weights fix their own cell counts; with weights another cell count is
//! still refused.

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
    // Sleeping, then spinning the last 1 ms, paces the same; so does the
    // filter's own hybrid wait (warm-up bursts the last 1 ms), and the JSON
    // says its window.
    for (wait, warm_up_us) in [("--spin-us", None), ("--warm-up-us", Some(1000))] {
        let started = Instant::now();
        let out = bench(&["--json", "--steps", "20", "--rate-hz", "400", wait, "1000"]);
        assert!(
            out.status.success(),
            "{wait}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(started.elapsed().as_secs_f64() >= 220.0 / 400.0, "{wait}");
        let b: FilterBench =
            serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
        assert_eq!(
            (b.rate_hz, b.warm_up_us),
            (Some(400.0), warm_up_us),
            "{wait}"
        );
    }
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

#[test]
fn untrained_bench_times_the_grid_the_flags_give() {
    let out = bench(&[
        "--untrained",
        "--grid-width",
        "64",
        "--grid-height",
        "72",
        "--json",
        "--steps",
        "5",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let b: FilterBench = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!((b.grid.as_str(), b.steps), ("64x72", 5));
    assert!(b.weights.starts_with("UNTRAINED"), "{}", b.weights);
    assert!(b.p50_us > 0.0 && b.p50_us <= b.max_us, "{b:?}");
}

#[test]
fn weights_keep_their_cell_counts_and_untrained_excludes_weights() {
    let out = bench(&["--grid-width", "64", "--steps", "5"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("drop --grid-width/--grid-height"), "{err}");
    let out = bench(&["--untrained", "--weights", "default", "--steps", "5"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--untrained") && err.contains("--weights"),
        "{err}"
    );
}
