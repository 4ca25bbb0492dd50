//! `filter_process bench --untrained`: the step timed on any grid the flags
//! give (issue 22's deployment geometries), where weights fix their own
//! cell counts; with weights another cell count is still refused.

use std::process::Command;

use common::summary::FilterBench;

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_filter_process"))
        .arg("bench")
        .args(args)
        .output()
        .expect("the filter binary runs")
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
