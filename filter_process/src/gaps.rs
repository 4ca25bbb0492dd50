//! Time between scans: how many scans a stream missed before this one, so
//! that the filter runs them as empty observations (the network's cheap
//! prediction ahead, [`network::forward::Network::advance_empty`]) before it
//! steps the new scan, and the belief's dynamics keep the pace of the world
//! rather than of the scans that arrived.
//!
//! Two signs of missed scans, whichever says more:
//! * the `seq` jumped forward (scans lost in transport or by the driver);
//! * the stamps are further apart than 1.5 nominal periods (a driver that
//!   drops scans without counting them, a log with irregular stamps). The
//!   period is `--scan-period-ms` if given, else the median of the last
//!   [`WINDOW`] stamp intervals (once that many were seen): a median, so the
//!   gaps themselves and the jitter do not move it. The scans' own
//!   `scan_time` is not used: a replay at another rate keeps the scanner's.
//!   A learned period below [`MIN_LEARNED_PERIOD_NS`] is no scanner's but a
//!   burst (a test or a replay flooding the topic), and stamp gaps are not
//!   judged on it.
//!
//! A gap of `round(interval / period) − 1` scans is filled; jitter below 1.5
//! periods fills nothing, so a regular stream steps exactly as without this.
//! More missed scans than `--max-gap-steps` is an outage: the belief is
//! reset rather than spinning through it (counted, one log line).
//!
//! Everything is fixed-size: judging a scan does not allocate.

use std::sync::OnceLock;

/// Stamp intervals the learned period is the median of.
pub const WINDOW: usize = 16;

/// Learned periods below this (2 ms, 500 Hz) are bursts, not a scanner.
pub const MIN_LEARNED_PERIOD_NS: u64 = 2_000_000;

/// The `--gap-fill`, `--max-gap-steps` and `--scan-period-ms` settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GapConfig {
    /// Off: missed scans are only counted (`gaps`), as before this existed.
    pub enabled: bool,
    /// Most missed scans run as empty steps; more reset the belief.
    pub max_steps: u64,
    /// The scanner's period, ns; `None`: learned from the stamps.
    pub period_ns: Option<u64>,
}

impl Default for GapConfig {
    /// On, at most 10 empty steps (1 s at 10 Hz: beyond that the belief's
    /// prediction has faded anyway), the period learned.
    fn default() -> Self {
        Self {
            enabled: true,
            max_steps: 10,
            period_ns: None,
        }
    }
}

/// What to do about the scans missed before this one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GapAction {
    /// None missed (or gap filling is off).
    None,
    /// Run this many empty steps first.
    Fill(u64),
    /// This many were missed, more than `max_steps`: reset the belief.
    Reset(u64),
}

/// The per-stream state: the last stamp and the recent intervals.
#[derive(Debug, Clone)]
pub struct GapDetector {
    config: GapConfig,
    last_stamp_ns: Option<u64>,
    intervals: [u64; WINDOW],
    seen: usize,
}

impl GapDetector {
    pub fn new(config: GapConfig) -> Self {
        Self {
            config,
            last_stamp_ns: None,
            intervals: [0; WINDOW],
            seen: 0,
        }
    }

    pub fn set_config(&mut self, config: GapConfig) {
        self.config = config;
    }

    /// The stream started over: the next stamp starts a new interval. The
    /// learned period stays (the same scanner, most likely).
    pub fn restart(&mut self, stamp_ns: u64) {
        self.last_stamp_ns = Some(stamp_ns);
    }

    /// The period stamp gaps are judged on, ns, if known.
    pub fn period_ns(&self) -> Option<u64> {
        if let Some(p) = self.config.period_ns {
            return Some(p);
        }
        if self.seen < WINDOW {
            return None;
        }
        let mut sorted = self.intervals;
        sorted.sort_unstable();
        let median = sorted[WINDOW / 2];
        (median >= MIN_LEARNED_PERIOD_NS).then_some(median)
    }

    /// Judges a scan of a continuing stream stamped `stamp_ns`, `seq_missed`
    /// scans after the previous one by `seq`, then learns its interval.
    pub fn judge(&mut self, seq_missed: u64, stamp_ns: u64) -> GapAction {
        let interval = self
            .last_stamp_ns
            .replace(stamp_ns)
            .and_then(|last| stamp_ns.checked_sub(last))
            .filter(|&dt| dt > 0);
        let stamp_missed = match (interval, self.period_ns()) {
            // More than 1.5 periods: round(dt / period) − 1 missed.
            (Some(dt), Some(p)) if dt > p + p / 2 => (dt + p / 2) / p - 1,
            _ => 0,
        };
        if let Some(dt) = interval {
            self.intervals[self.seen % WINDOW] = dt;
            self.seen += 1;
            if self.seen == 2 * WINDOW {
                self.seen = WINDOW; // keeps the slot index cycling, never overflows
            }
        }
        let missed = seq_missed.max(stamp_missed);
        match missed {
            _ if !self.config.enabled => GapAction::None,
            0 => GapAction::None,
            n if n > self.config.max_steps => GapAction::Reset(n),
            n => GapAction::Fill(n),
        }
    }
}

/// The first outage beyond `--max-gap-steps`: `(seq, missed scans)`, noted
/// by the step thread (once, numbers only), logged by the monitor.
static FIRST_GAP_RESET: OnceLock<(u64, u64)> = OnceLock::new();

/// Called by the step thread when scan `seq` reset the belief after
/// `missed` missed scans (after counting it on the status board).
pub fn note_first_gap_reset(seq: u64, missed: u64) {
    let _ = FIRST_GAP_RESET.set((seq, missed));
}

/// Called by the monitor with the board's `gap_resets` so far and the count
/// it logged last: one log line when an outage reset the belief since.
pub fn log_gap_resets(resets: u64, logged: &mut u64) {
    if resets == *logged {
        return;
    }
    *logged = resets;
    if let Some((seq, missed)) = FIRST_GAP_RESET.get() {
        runtime::log_line!(
            "filter: outages longer than --max-gap-steps so far: {resets}, each resetting the belief (counted in resets); the first before scan seq {seq}: {missed} scans missed"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// A detector that has learned a 100 ms period from a regular stream.
    fn learned() -> (GapDetector, u64) {
        let mut d = GapDetector::new(GapConfig::default());
        let mut t = 1_000 * MS;
        d.restart(t);
        for _ in 0..WINDOW {
            t += 100 * MS;
            assert_eq!(d.judge(0, t), GapAction::None);
        }
        assert_eq!(d.period_ns(), Some(100 * MS));
        (d, t)
    }

    #[test]
    fn jitter_below_one_and_a_half_periods_fills_nothing() {
        let (mut d, mut t) = learned();
        for dt in [140, 60, 149, 51, 120, 80, 100, 145] {
            t += dt * MS;
            assert_eq!(d.judge(0, t), GapAction::None, "interval {dt} ms");
        }
        assert_eq!(d.period_ns(), Some(100 * MS));
    }

    #[test]
    fn stamp_gaps_fill_the_rounded_missed_periods_and_long_ones_reset() {
        let (mut d, mut t) = learned();
        for (dt, want) in [
            (300, GapAction::Fill(2)),
            (160, GapAction::Fill(1)),
            (100, GapAction::None),
            (1_100, GapAction::Fill(10)),
            (1_200, GapAction::Reset(11)),
        ] {
            t += dt * MS;
            assert_eq!(d.judge(0, t), want, "interval {dt} ms");
        }
        // The gaps did not move the median.
        assert_eq!(d.period_ns(), Some(100 * MS));
    }

    #[test]
    fn seq_gaps_fill_without_a_period_and_the_larger_sign_wins() {
        let mut d = GapDetector::new(GapConfig::default());
        d.restart(0);
        assert_eq!(d.judge(3, 10 * MS), GapAction::Fill(3));
        let (mut d, t) = learned();
        assert_eq!(d.judge(1, t + 400 * MS), GapAction::Fill(3));
        assert_eq!(d.judge(11, t + 500 * MS), GapAction::Reset(11));
    }

    #[test]
    fn bursts_are_no_period_and_off_fills_nothing() {
        let mut d = GapDetector::new(GapConfig::default());
        d.restart(0);
        for i in 1..=WINDOW as u64 {
            d.judge(0, i * 10_000);
        }
        assert_eq!(d.period_ns(), None, "a 10 µs burst is not a scanner");
        assert_eq!(d.judge(0, 10_000 * MS), GapAction::None);
        let mut off = GapDetector::new(GapConfig {
            enabled: false,
            ..GapConfig::default()
        });
        off.restart(0);
        assert_eq!(off.judge(5, MS), GapAction::None);
    }

    #[test]
    fn a_configured_period_judges_from_the_second_scan() {
        let mut d = GapDetector::new(GapConfig {
            period_ns: Some(50 * MS),
            ..GapConfig::default()
        });
        d.restart(0);
        assert_eq!(d.judge(0, 150 * MS), GapAction::Fill(2));
        // Stamps going back say nothing.
        assert_eq!(d.judge(0, 100 * MS), GapAction::None);
    }
}
