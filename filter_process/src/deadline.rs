//! Deadline accounting: when an answer is late, and which clock reading says so.
//!
//! Every stamp is this host's `CLOCK_MONOTONIC` in nanoseconds
//! ([`runtime::clock::now_ns`]). For each scan they are taken in this order:
//!
//! 1. **scan stamp** — [`ScanMsg::stamp_ns`](common::msg::ScanMsg::stamp_ns),
//!    taken by the scan's publisher (`sim_process` stamps when it starts
//!    filling the sample, before it casts the rays and sends; a driver stamps
//!    the acquisition). The deadline runs from here. It comes from another
//!    process, so it is only trusted inside [`stamp_is_sane`]'s window.
//! 2. **received** — the step thread, right after `receive()` returned the
//!    scan: the step starts.
//! 3. **computed** — the step thread, after [`Filter::step`](crate::filter::Filter::step)
//!    returned (decode, network, forecast). `computed − received` is the step
//!    compute: [`OccupancyMsg::compute_ns`](common::msg::OccupancyMsg::compute_ns),
//!    the summary's `step_us` and the status percentiles.
//! 4. **written** — [`OccupancyMsg::publish_stamp_ns`](common::msg::OccupancyMsg::publish_stamp_ns),
//!    the last field [`Filter::write_answer`](crate::filter::Filter::write_answer)
//!    writes into the loaned sample, before `send()`. It travels in the
//!    answer, so it can only say when the answer was complete, not when it was
//!    sent; nothing is judged on it.
//! 5. **sent** — the step thread, after `send()` and `notify()` returned: the
//!    answer is in every subscriber's queue and they are woken.
//!    [`Deadline::judge_sent`] takes it and judges the answer: its end-to-end
//!    time is `sent − scan stamp` (the summary's `e2e_us`), and it is a
//!    **miss** when that exceeds the budget.
//!
//! A subscriber measures its own end-to-end time from the scan stamp to its
//! arrival clock (the load test's `e2e_us`, `tests/latency.rs`): the sent
//! stamp plus its wake-up.

use runtime::clock::now_ns;

/// A scan stamp is judged against this host's `CLOCK_MONOTONIC`: one later
/// than `now + STAMP_FUTURE_SLACK_NS` or earlier than `now −
/// STAMP_PAST_WINDOW_NS` (0 included) comes from another clock or a broken
/// driver, and an age computed from it means nothing (a stamp from the
/// future would make every late answer look on time).
pub const STAMP_FUTURE_SLACK_NS: u64 = 100_000_000;
pub const STAMP_PAST_WINDOW_NS: u64 = 60_000_000_000;

/// Whether `stamp_ns` lies in the sane window around `now_ns`.
pub fn stamp_is_sane(stamp_ns: u64, now_ns: u64) -> bool {
    stamp_ns != 0
        && stamp_ns <= now_ns.saturating_add(STAMP_FUTURE_SLACK_NS)
        && now_ns.saturating_sub(stamp_ns) <= STAMP_PAST_WINDOW_NS
}

/// The real-time budget of one answer, from its scan's stamp to the answer
/// sent and notified (see the module docs for every stamp).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Deadline {
    budget_ns: u64,
}

/// How one answer fared against its [`Deadline`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Sent within the budget, `e2e_ns` after its scan's stamp.
    OnTime { e2e_ns: u64 },
    /// Sent later than the budget: a deadline miss.
    Missed { e2e_ns: u64 },
    /// The scan's stamp is outside [`stamp_is_sane`]'s window, so the
    /// answer's age cannot be judged (counted as a flagged stamp).
    StampFlagged,
}

impl Deadline {
    pub fn new(budget_ns: u64) -> Self {
        Self { budget_ns }
    }

    pub fn budget_ns(&self) -> u64 {
        self.budget_ns
    }

    /// Judges an answer to the scan stamped `scan_stamp_ns` that was sent
    /// at `sent_ns`.
    pub fn judge(&self, scan_stamp_ns: u64, sent_ns: u64) -> Verdict {
        if !stamp_is_sane(scan_stamp_ns, sent_ns) {
            return Verdict::StampFlagged;
        }
        let e2e_ns = sent_ns.saturating_sub(scan_stamp_ns);
        if e2e_ns > self.budget_ns {
            Verdict::Missed { e2e_ns }
        } else {
            Verdict::OnTime { e2e_ns }
        }
    }

    /// Takes the **sent** stamp now and judges the answer to the scan
    /// stamped `scan_stamp_ns`: call it once `send()` and `notify()` have
    /// returned. Returns the sent stamp with the verdict.
    pub fn judge_sent(&self, scan_stamp_ns: u64) -> (u64, Verdict) {
        let sent_ns = now_ns();
        (sent_ns, self.judge(scan_stamp_ns, sent_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn an_answer_is_judged_from_its_scan_stamp_to_its_send() {
        let deadline = Deadline::new(10 * MS);
        let stamp = 100_000 * MS;
        assert_eq!(
            deadline.judge(stamp, stamp + 10 * MS),
            Verdict::OnTime { e2e_ns: 10 * MS },
            "exactly the budget is on time"
        );
        assert_eq!(
            deadline.judge(stamp, stamp + 10 * MS + 1),
            Verdict::Missed {
                e2e_ns: 10 * MS + 1
            }
        );
        // A stamp slightly ahead (another core's clock read) is sane, and
        // the answer is not older than 0.
        assert_eq!(
            deadline.judge(stamp + MS, stamp),
            Verdict::OnTime { e2e_ns: 0 }
        );
    }

    #[test]
    fn insane_stamps_are_flagged_not_judged() {
        let deadline = Deadline::new(10 * MS);
        let now = 100_000 * MS;
        for stamp in [
            0,
            now + STAMP_FUTURE_SLACK_NS + 1,
            now - STAMP_PAST_WINDOW_NS - 1,
            u64::MAX,
        ] {
            assert_eq!(deadline.judge(stamp, now), Verdict::StampFlagged, "{stamp}");
        }
        assert!(stamp_is_sane(now - STAMP_PAST_WINDOW_NS, now));
        assert!(stamp_is_sane(now + STAMP_FUTURE_SLACK_NS, now));
    }

    #[test]
    fn the_sent_stamp_is_taken_when_judging() {
        let deadline = Deadline::new(10 * MS);
        let stamp = now_ns();
        let (sent, verdict) = deadline.judge_sent(stamp);
        assert!(sent >= stamp);
        assert_eq!(verdict, deadline.judge(stamp, sent));
    }
}
