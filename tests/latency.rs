//! Latency tests: the real pipeline on 2 cores — `sim_process` at 100 Hz,
//! `filter_process` pinned to core 0, the live `trainer_process` training
//! on core 1 — over iceoryx2 for 3,000 scans, measured by a subscriber in
//! this test (the load test's own row, [`deeptrack::loadtest::run_row`]).
//!
//! They assert against the real-time budget — the paper's 10 ms per pass —
//! not against the tight performance targets (those are benchmarks:
//! `filter_process bench`, `deeptrack loadtest`), so they hold on a noisy
//! machine.

mod support;

use std::io::Write as _;
use std::sync::Arc;

use deeptrack::loadtest::{Row, RowConfig, run_row};
use filter_process::cli::WaitMode;
use support::Pipeline;

/// The paper's per-pass time: every step and every answer must fit in it.
const BUDGET_MS: f64 = 10.0;
const BUDGET_US: f64 = BUDGET_MS * 1e3;
const STEPS: u64 = 3000;

fn row(pipeline: &Pipeline, wait: WaitMode, trainer: bool) -> Row {
    let cfg = RowConfig {
        ipc: pipeline.ipc.clone(),
        rate_hz: Some(100.0),
        steps: STEPS,
        trainer,
        wait,
        budget_ms: BUDGET_MS,
        fifo_priority: 50,
        weights: None,
        seed: 7,
        record: None,
        log: Arc::new(|who: &str, line: &str| {
            // Keep the log readable: the children's errors and summaries only.
            if line.contains("error") || line.contains("refus") || line.contains("stopped") {
                eprintln!("[{who}] {line}");
            }
        }),
    };
    let row = run_row(&cfg).unwrap_or_else(|e| panic!("{e:#}"));
    // Written to stderr directly, not through `println!`, so the test
    // harness does not capture it: CI logs show the percentiles of every run.
    let _ = writeln!(
        std::io::stderr().lock(),
        "latency test (100 Hz, {STEPS} scans, wait {:?}, trainer {}):\n  step compute: {}\n  end to end:   {} (slowest: seq {})\n  achieved {:.2} Hz, misses {}, gaps {}, dropped {}, filter CPU {:.1}%, RSS {} KiB (start {} KiB, end {} KiB), weights v{}",
        row.wait,
        if row.trainer { "on" } else { "off" },
        row.step_us,
        row.e2e_us,
        row.e2e_max_seq,
        row.achieved_hz,
        row.misses,
        row.gaps,
        row.dropped,
        row.filter_cpu_percent,
        row.filter_rss_kb,
        row.filter_rss_start_kb,
        row.filter_rss_end_kb,
        row.weights_version
    );
    row
}

fn assert_within_budget(row: &Row) {
    assert_eq!(row.answered, STEPS, "every scan gets its occupancy answer");
    assert_eq!(
        (row.dropped, row.gaps),
        (0, 0),
        "no scan dropped or skipped"
    );
    assert!(row.in_order, "answers arrive in seq order");
    assert_eq!(
        row.step_us.count, STEPS,
        "the filter's summary counts every step"
    );
    assert!(
        row.step_us.max <= BUDGET_US,
        "a step took {} us, over the {BUDGET_US} us budget",
        row.step_us.max
    );
    assert_eq!(row.misses, 0, "no answer published after its deadline");
    assert!(
        row.e2e_us.p99 <= BUDGET_US,
        "end-to-end p99 {} us is over the {BUDGET_US} us budget",
        row.e2e_us.p99
    );
}

#[test]
fn every_scan_is_answered_within_budget_at_100_hz_while_the_trainer_loads_the_other_core() {
    let pipeline = Pipeline::new("latency_block");
    let row = row(&pipeline, WaitMode::Block, true);
    assert_within_budget(&row);
    assert!(
        row.weights_version >= 1,
        "the trainer trained and the filter swapped in its snapshots during the run"
    );
    assert!(
        pipeline.leftover_shm().is_empty(),
        "{:?}",
        pipeline.leftover_shm()
    );
}
