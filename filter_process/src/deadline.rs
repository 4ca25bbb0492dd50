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
//!    scan: the step starts. A miss is blamed on the input when the scan
//!    was already older than the budget here ([`MissCause::LateInput`]),
//!    on the step otherwise ([`MissCause::SlowStep`]).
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
//! The two causes ask for different fixes: a late input is a publisher or a
//! machine that cannot keep up (or scans queued behind a backlog in the
//! filter's subscriber), nothing a faster step fixes; a slow step is the
//! filter's own compute, its wake-up or a preemption while it ran.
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

/// Why an answer missed its [`Deadline`] (module docs: the stamps).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissCause {
    /// The scan was already older than the budget when the step thread
    /// received it: no step could have answered it in time.
    LateInput,
    /// The scan arrived within the budget; decode, network, send and
    /// notify took the answer over it.
    SlowStep,
}

/// How one answer fared against its [`Deadline`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Sent within the budget, `e2e_ns` after its scan's stamp.
    OnTime { e2e_ns: u64 },
    /// Sent later than the budget: a deadline miss, and why.
    Missed { e2e_ns: u64, cause: MissCause },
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

    /// Judges an answer to the scan stamped `scan_stamp_ns`, received by
    /// the step thread at `received_ns` and sent at `sent_ns`.
    pub fn judge(&self, scan_stamp_ns: u64, received_ns: u64, sent_ns: u64) -> Verdict {
        if !stamp_is_sane(scan_stamp_ns, sent_ns) {
            return Verdict::StampFlagged;
        }
        let e2e_ns = sent_ns.saturating_sub(scan_stamp_ns);
        if e2e_ns <= self.budget_ns {
            return Verdict::OnTime { e2e_ns };
        }
        let cause = if received_ns.saturating_sub(scan_stamp_ns) > self.budget_ns {
            MissCause::LateInput
        } else {
            MissCause::SlowStep
        };
        Verdict::Missed { e2e_ns, cause }
    }

    /// Takes the **sent** stamp now and judges the answer to the scan
    /// stamped `scan_stamp_ns` and received at `received_ns`: call it once
    /// `send()` and `notify()` have returned. Returns the sent stamp with
    /// the verdict.
    pub fn judge_sent(&self, scan_stamp_ns: u64, received_ns: u64) -> (u64, Verdict) {
        let sent_ns = now_ns();
        (sent_ns, self.judge(scan_stamp_ns, received_ns, sent_ns))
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
        let received = stamp + MS;
        assert_eq!(
            deadline.judge(stamp, received, stamp + 10 * MS),
            Verdict::OnTime { e2e_ns: 10 * MS },
            "exactly the budget is on time"
        );
        assert_eq!(
            deadline.judge(stamp, received, stamp + 10 * MS + 1),
            Verdict::Missed {
                e2e_ns: 10 * MS + 1,
                cause: MissCause::SlowStep
            }
        );
        // A stamp slightly ahead (another core's clock read) is sane, and
        // the answer is not older than 0.
        assert_eq!(
            deadline.judge(stamp + MS, stamp, stamp),
            Verdict::OnTime { e2e_ns: 0 }
        );
    }

    #[test]
    fn a_miss_is_late_input_when_the_scan_arrived_older_than_the_budget() {
        let deadline = Deadline::new(10 * MS);
        let stamp = 100_000 * MS;
        let missed = |received: u64, sent: u64| match deadline.judge(stamp, received, sent) {
            Verdict::Missed { e2e_ns, cause } => {
                assert_eq!(e2e_ns, sent - stamp);
                cause
            }
            other => panic!("received {received}, sent {sent}: {other:?}"),
        };
        // Arrived 12 ms old: late before the step began, however fast it was.
        assert_eq!(
            missed(stamp + 12 * MS, stamp + 12 * MS + 1),
            MissCause::LateInput
        );
        // Arrived exactly at the budget: still answerable in time in
        // principle, so the step (and send) is to blame.
        assert_eq!(
            missed(stamp + 10 * MS, stamp + 11 * MS),
            MissCause::SlowStep
        );
        assert_eq!(
            missed(stamp + 10 * MS + 1, stamp + 11 * MS),
            MissCause::LateInput
        );
        // Arrived fresh, a 30 ms step.
        assert_eq!(missed(stamp + MS / 2, stamp + 31 * MS), MissCause::SlowStep);
        // A received stamp before the scan's own (clock skew between cores)
        // is a fresh arrival, not an underflow.
        assert_eq!(missed(stamp - 1, stamp + 11 * MS), MissCause::SlowStep);
        // On time is on time whenever it arrived.
        assert_eq!(
            deadline.judge(stamp, stamp + 9 * MS, stamp + 10 * MS),
            Verdict::OnTime { e2e_ns: 10 * MS }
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
            assert_eq!(
                deadline.judge(stamp, now, now),
                Verdict::StampFlagged,
                "{stamp}"
            );
        }
        assert!(stamp_is_sane(now - STAMP_PAST_WINDOW_NS, now));
        assert!(stamp_is_sane(now + STAMP_FUTURE_SLACK_NS, now));
    }

    #[test]
    fn the_sent_stamp_is_taken_when_judging() {
        let deadline = Deadline::new(10 * MS);
        let stamp = now_ns();
        let (sent, verdict) = deadline.judge_sent(stamp, stamp);
        assert!(sent >= stamp);
        assert_eq!(verdict, deadline.judge(stamp, stamp, sent));
    }
}
