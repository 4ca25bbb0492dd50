//! `--wait hybrid`: sleep until shortly before the next scan is due, then
//! keep the core's vector units at speed until it comes.
//!
//! Why: on a core that slept through the 10 ms between two scans, the step
//! costs 1.3–2.2× what it costs in a hot loop, and the cause is not the
//! caches or the idle states — spinning through the wait does not help, but
//! a millisecond or so of vector work before the scan does
//! (`network::kernels::warm` has the measurements). A scanner's period is
//! known (`--scan-period-ms`, or learned from the stamps by
//! [`crate::gaps::GapDetector`]), so the filter knows when to start.
//!
//! **The plan** ([`plan`]): the next scan is expected one period after the
//! last one was received (or a whole number of periods, if scans were
//! missed). The warm-up window runs from `warm_up` before that to `warm_up`
//! after it; outside it the thread sleeps on the scan event (it still wakes
//! at once for a scan that comes early). After [`MAX_MISSED_PERIODS`]
//! periods without a scan, or before the period is known, it only sleeps,
//! as `--wait block` does: a stopped scanner costs no CPU.
//!
//! **The cost**: at most `2 × warm_up` of one core per period (≈ 30% at
//! 100 Hz with the default 1.5 ms; ≈ 3% at 10 Hz), on the filter's own
//! pinned core; each burst is a few microseconds, so a scan that arrives
//! during the window waits no longer than that.

use std::time::Duration;

/// The longest sleep between two looks at the mailbox and the stop request
/// (as `--wait block`'s timeout).
pub const MAX_SLEEP: Duration = Duration::from_millis(20);

/// Periods without a scan after which the filter stops warming up and only
/// sleeps until the stream comes back.
pub const MAX_MISSED_PERIODS: u64 = 3;

/// Rounds of [`network::kernels::Kernels::warm_up`] per burst: ≈ 3 µs on
/// AVX2, the most a scan arriving mid-burst waits.
pub const BURST_ROUNDS: u32 = 1_000;

/// The default `--warm-up-us`: measured at 100 Hz, 1.5–2 ms of warm-up
/// brings the step to within 10% of the hot loop's.
pub const DEFAULT_WARM_UP_US: u64 = 2_000;

/// What the step thread does while no scan is waiting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitPlan {
    /// Sleep on the scan event for at most this long.
    Sleep(Duration),
    /// Run one warm-up burst, then look for the scan again.
    WarmUp,
}

/// The plan at `now_ns` for a stream whose last scan was received at
/// `last_received_ns`, with a period of `period_ns` (both `None` until
/// known) and a warm-up window of `warm_up_ns` on either side of each
/// expected scan.
pub fn plan(
    now_ns: u64,
    last_received_ns: Option<u64>,
    period_ns: Option<u64>,
    warm_up_ns: u64,
) -> WaitPlan {
    let (Some(last), Some(period)) = (last_received_ns, period_ns.filter(|&p| p > 0)) else {
        return WaitPlan::Sleep(MAX_SLEEP);
    };
    let elapsed = now_ns.saturating_sub(last);
    // The first expected arrival whose window has not closed yet.
    let n = (elapsed.saturating_sub(warm_up_ns) / period + 1).max(1);
    if n > MAX_MISSED_PERIODS {
        return WaitPlan::Sleep(MAX_SLEEP);
    }
    let expected = last + n * period;
    let opens = expected.saturating_sub(warm_up_ns);
    if now_ns >= opens {
        WaitPlan::WarmUp
    } else {
        WaitPlan::Sleep(Duration::from_nanos(opens - now_ns).min(MAX_SLEEP))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn at(now_ms: f64) -> WaitPlan {
        plan((now_ms * MS as f64) as u64, Some(0), Some(10 * MS), 2 * MS)
    }

    #[test]
    fn without_a_period_or_a_scan_it_only_sleeps() {
        assert_eq!(
            plan(5 * MS, None, Some(10 * MS), MS),
            WaitPlan::Sleep(MAX_SLEEP)
        );
        assert_eq!(plan(5 * MS, Some(0), None, MS), WaitPlan::Sleep(MAX_SLEEP));
        assert_eq!(
            plan(5 * MS, Some(0), Some(0), MS),
            WaitPlan::Sleep(MAX_SLEEP)
        );
    }

    #[test]
    fn it_sleeps_until_the_window_before_the_expected_scan_then_warms_up() {
        // Period 10 ms, window 2 ms: sleep until 8 ms, warm from 8 to 12 ms.
        assert_eq!(at(1.0), WaitPlan::Sleep(Duration::from_millis(7)));
        assert_eq!(at(7.5), WaitPlan::Sleep(Duration::from_micros(500)));
        for t in [8.0, 9.9, 10.0, 11.9] {
            assert_eq!(at(t), WaitPlan::WarmUp, "at {t} ms");
        }
        // A long period: sleeps are capped so the loop looks at its mailbox.
        assert_eq!(
            plan(MS, Some(0), Some(100 * MS), 2 * MS),
            WaitPlan::Sleep(MAX_SLEEP)
        );
    }

    #[test]
    fn a_missed_scan_moves_the_window_to_the_next_period_and_a_stopped_stream_sleeps() {
        // The scan due at 10 ms did not come: past 12 ms, sleep until 18 ms.
        assert_eq!(at(12.5), WaitPlan::Sleep(Duration::from_micros(5_500)));
        assert_eq!(at(19.0), WaitPlan::WarmUp);
        assert_eq!(at(31.0), WaitPlan::WarmUp);
        // Three periods without a scan: no more warming up.
        assert_eq!(at(32.5), WaitPlan::Sleep(MAX_SLEEP));
        assert_eq!(at(500.0), WaitPlan::Sleep(MAX_SLEEP));
    }
}
