//! Counters the step thread publishes for the monitor thread's status line
//! and `status` messages: plain relaxed atomics, so the step thread never
//! locks or does I/O.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering::Relaxed};

use common::msg::{RtGrant, SCAN_REJECTION_REASONS, ScanRejection};
use runtime::latency::Percentiles;

use crate::deadline::MissCause;

#[derive(Debug, Default)]
pub struct StatusBoard {
    pub steps: AtomicU64,
    /// Deadline misses by [`MissCause`]: late input, slow step.
    misses_late_input: AtomicU64,
    misses_slow_step: AtomicU64,
    pub gaps: AtomicU64,
    pub resets: AtomicU64,
    /// Resets of the belief on a scan pose jump (also counted in `resets`;
    /// the monitor logs when it grows, `crate::ego::log_pose_jumps`).
    pub pose_jumps: AtomicU64,
    /// Empty steps run for missed scans (`crate::gaps`).
    pub gap_steps: AtomicU64,
    /// Resets of the belief on an outage beyond `--max-gap-steps` (also
    /// counted in `resets`; the monitor logs when it grows,
    /// `crate::gaps::log_gap_resets`).
    pub gap_resets: AtomicU64,
    /// Scans rejected, by [`ScanRejection`] index.
    rejections: [AtomicU64; SCAN_REJECTION_REASONS],
    /// Answered scans whose stamp was outside the sane window of this
    /// host's clock (see `crate::deadline::stamp_is_sane`).
    pub stamps_flagged: AtomicU64,
    pub rejected_snapshots: AtomicU64,
    pub weights_version: AtomicU64,
    pub weights_run_id: AtomicU64,
    /// [`RtGrant`]s of the step thread's core and SCHED_FIFO priority, as
    /// wire values (set once, when the step thread starts).
    pinned: AtomicU32,
    sched_fifo: AtomicU32,
    /// Step compute percentiles of the last status window, in ns.
    p50_ns: AtomicU64,
    p99_ns: AtomicU64,
    max_ns: AtomicU64,
}

/// One consistent-enough reading of the board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatusSnapshot {
    pub steps: u64,
    /// All deadline misses: `misses_late_input + misses_slow_step`.
    pub misses: u64,
    pub misses_late_input: u64,
    pub misses_slow_step: u64,
    pub gaps: u64,
    pub resets: u64,
    pub gap_steps: u64,
    pub gap_resets: u64,
    pub rejections: [u64; SCAN_REJECTION_REASONS],
    pub stamps_flagged: u64,
    pub rejected_snapshots: u64,
    pub weights_version: u64,
    pub weights_run_id: u64,
    pub pinned: RtGrant,
    pub sched_fifo: RtGrant,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

impl StatusBoard {
    pub fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Relaxed);
    }

    /// Step thread: one scan rejected for `reason`.
    pub fn reject(&self, reason: ScanRejection) {
        Self::add(&self.rejections[reason.index()], 1);
    }

    /// Step thread: one deadline miss, of `cause`.
    pub fn miss(&self, cause: MissCause) {
        Self::add(
            match cause {
                MissCause::LateInput => &self.misses_late_input,
                MissCause::SlowStep => &self.misses_slow_step,
            },
            1,
        );
    }

    /// Step thread: what became of the core and the SCHED_FIFO priority it asked for.
    pub fn set_grants(&self, pinned: RtGrant, sched_fifo: RtGrant) {
        self.pinned.store(pinned as u32, Relaxed);
        self.sched_fifo.store(sched_fifo as u32, Relaxed);
    }

    /// Step thread: the latest window's step percentiles.
    pub fn set_step_percentiles(&self, p: &Percentiles) {
        self.p50_ns.store((p.p50 * 1e3) as u64, Relaxed);
        self.p99_ns.store((p.p99 * 1e3) as u64, Relaxed);
        self.max_ns.store((p.max * 1e3) as u64, Relaxed);
    }

    pub fn snapshot(&self) -> StatusSnapshot {
        let (late_input, slow_step) = (
            self.misses_late_input.load(Relaxed),
            self.misses_slow_step.load(Relaxed),
        );
        // Only set_grants writes them, from RtGrant values.
        let grant =
            |g: &AtomicU32| RtGrant::from_wire(g.load(Relaxed)).unwrap_or(RtGrant::NotAsked);
        StatusSnapshot {
            steps: self.steps.load(Relaxed),
            misses: late_input + slow_step,
            misses_late_input: late_input,
            misses_slow_step: slow_step,
            gaps: self.gaps.load(Relaxed),
            resets: self.resets.load(Relaxed),
            gap_steps: self.gap_steps.load(Relaxed),
            gap_resets: self.gap_resets.load(Relaxed),
            rejections: std::array::from_fn(|i| self.rejections[i].load(Relaxed)),
            stamps_flagged: self.stamps_flagged.load(Relaxed),
            rejected_snapshots: self.rejected_snapshots.load(Relaxed),
            weights_version: self.weights_version.load(Relaxed),
            weights_run_id: self.weights_run_id.load(Relaxed),
            pinned: grant(&self.pinned),
            sched_fifo: grant(&self.sched_fifo),
            p50_us: self.p50_ns.load(Relaxed) as f64 / 1e3,
            p99_us: self.p99_ns.load(Relaxed) as f64 / 1e3,
            max_us: self.max_ns.load(Relaxed) as f64 / 1e3,
        }
    }
}

impl StatusSnapshot {
    /// Whether the step thread got every real-time setting it asked for,
    /// having asked for at least one ([`common::msg::StatusMsg::realtime`]).
    pub fn realtime(&self) -> bool {
        let grants = [self.pinned, self.sched_fifo];
        grants.contains(&RtGrant::Granted) && !grants.contains(&RtGrant::Refused)
    }

    /// Scans rejected for any reason.
    pub fn rejected(&self) -> u64 {
        self.rejections.iter().sum()
    }

    /// "angle_increment 50, beam_count 30": the reasons with a count, most first.
    pub fn rejections_by_reason(&self) -> String {
        let mut counted: Vec<(u64, ScanRejection)> = ScanRejection::ALL
            .into_iter()
            .map(|r| (self.rejections[r.index()], r))
            .filter(|(n, _)| *n > 0)
            .collect();
        counted.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.index().cmp(&b.1.index())));
        counted
            .iter()
            .map(|(n, r)| format!("{} {n}", r.name()))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The one-line status: rate over `window_s` since `previous`.
    pub fn line(&self, previous: &StatusSnapshot, window_s: f64) -> String {
        let rate = (self.steps - previous.steps) as f64 / window_s.max(1e-9);
        let rejected = self.rejected();
        let by_reason = if rejected > 0 {
            format!(" ({})", self.rejections_by_reason())
        } else {
            String::new()
        };
        format!(
            "filter: {rate:.1} Hz, steps {}, step p50 {:.0} us p99 {:.0} us max {:.0} us, misses {} (late input {}, slow step {}), gaps {}, resets {}, gap fill {} empty steps ({} outage resets), bad scans {rejected}{by_reason}, stamps flagged {}, weights v{} (rejected {})",
            self.steps,
            self.p50_us,
            self.p99_us,
            self.max_us,
            self.misses,
            self.misses_late_input,
            self.misses_slow_step,
            self.gaps,
            self.resets,
            self.gap_steps,
            self.gap_resets,
            self.stamps_flagged,
            self.weights_version,
            self.rejected_snapshots
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejections_are_counted_and_named_per_reason() {
        let board = StatusBoard::default();
        for _ in 0..3 {
            board.reject(ScanRejection::AngleIncrement);
        }
        board.reject(ScanRejection::BeamCount);
        let s = board.snapshot();
        assert_eq!(s.rejected(), 4);
        assert_eq!(s.rejections_by_reason(), "angle_increment 3, beam_count 1");
        let json = serde_json::to_value(common::summary::RejectionCounts(s.rejections)).unwrap();
        assert_eq!(json["angle_increment"], 3);
        assert_eq!(json["beam_count"], 1);
        assert_eq!(json["range_count"], 0);
        assert_eq!(json.as_object().unwrap().len(), ScanRejection::ALL.len());
        let line = s.line(&s, 1.0);
        assert!(
            line.contains("bad scans 4 (angle_increment 3, beam_count 1)"),
            "{line}"
        );
    }

    #[test]
    fn misses_are_counted_by_cause_and_grants_say_realtime() {
        let board = StatusBoard::default();
        board.miss(MissCause::LateInput);
        board.miss(MissCause::LateInput);
        board.miss(MissCause::SlowStep);
        let s = board.snapshot();
        assert_eq!(
            (s.misses, s.misses_late_input, s.misses_slow_step),
            (3, 2, 1)
        );
        let line = s.line(&s, 1.0);
        assert!(
            line.contains("misses 3 (late input 2, slow step 1)"),
            "{line}"
        );
        assert!(!s.realtime(), "nothing asked is not real time");
        for (pinned, fifo, realtime) in [
            (RtGrant::Granted, RtGrant::Granted, true),
            (RtGrant::Granted, RtGrant::NotAsked, true),
            (RtGrant::Granted, RtGrant::Refused, false),
            (RtGrant::NotAsked, RtGrant::Refused, false),
        ] {
            board.set_grants(pinned, fifo);
            let s = board.snapshot();
            assert_eq!((s.pinned, s.sched_fifo), (pinned, fifo));
            assert_eq!(s.realtime(), realtime, "{pinned} {fifo}");
        }
    }
}
