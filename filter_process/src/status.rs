//! Counters the step thread publishes for the monitor thread's status line:
//! plain relaxed atomics, so the step thread never locks or does I/O.

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

use common::latency::Percentiles;

#[derive(Debug, Default)]
pub struct StatusBoard {
    pub steps: AtomicU64,
    pub misses: AtomicU64,
    pub gaps: AtomicU64,
    pub resets: AtomicU64,
    pub bad_scans: AtomicU64,
    pub rejected_snapshots: AtomicU64,
    pub weights_version: AtomicU64,
    /// Step compute percentiles of the last status window, in ns.
    p50_ns: AtomicU64,
    p99_ns: AtomicU64,
    max_ns: AtomicU64,
}

/// One consistent-enough reading of the board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatusSnapshot {
    pub steps: u64,
    pub misses: u64,
    pub gaps: u64,
    pub resets: u64,
    pub bad_scans: u64,
    pub rejected_snapshots: u64,
    pub weights_version: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

impl StatusBoard {
    pub fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Relaxed);
    }

    /// Step thread: the latest window's step percentiles.
    pub fn set_step_percentiles(&self, p: &Percentiles) {
        self.p50_ns.store((p.p50 * 1e3) as u64, Relaxed);
        self.p99_ns.store((p.p99 * 1e3) as u64, Relaxed);
        self.max_ns.store((p.max * 1e3) as u64, Relaxed);
    }

    pub fn snapshot(&self) -> StatusSnapshot {
        StatusSnapshot {
            steps: self.steps.load(Relaxed),
            misses: self.misses.load(Relaxed),
            gaps: self.gaps.load(Relaxed),
            resets: self.resets.load(Relaxed),
            bad_scans: self.bad_scans.load(Relaxed),
            rejected_snapshots: self.rejected_snapshots.load(Relaxed),
            weights_version: self.weights_version.load(Relaxed),
            p50_us: self.p50_ns.load(Relaxed) as f64 / 1e3,
            p99_us: self.p99_ns.load(Relaxed) as f64 / 1e3,
            max_us: self.max_ns.load(Relaxed) as f64 / 1e3,
        }
    }
}

impl StatusSnapshot {
    /// The one-line status: rate over `window_s` since `previous`.
    pub fn line(&self, previous: &StatusSnapshot, window_s: f64) -> String {
        let rate = (self.steps - previous.steps) as f64 / window_s.max(1e-9);
        format!(
            "filter: {rate:.1} Hz, steps {}, step p50 {:.0} us p99 {:.0} us max {:.0} us, misses {}, gaps {}, resets {}, bad scans {}, weights v{} (rejected {})",
            self.steps,
            self.p50_us,
            self.p99_us,
            self.max_us,
            self.misses,
            self.gaps,
            self.resets,
            self.bad_scans,
            self.weights_version,
            self.rejected_snapshots
        )
    }
}
