//! Steady-rate pacing to absolute deadlines on `CLOCK_MONOTONIC`.
//!
//! Step `k` of an epoch is due at `epoch + k · period`; the work each step
//! takes does not shift later deadlines (no drift, unlike sleeping a fixed
//! period after the work). A step that starts late but within one period of
//! its deadline is simply taken at once and the schedule catches up. A step
//! more than a period late would cause a burst of catch-up steps; instead the
//! schedule restarts from now (a new epoch) and the overrun is counted.
//!
//! Waiting sleeps with `clock_nanosleep(TIMER_ABSTIME)` on the same clock as
//! the message stamps. At high rates the kernel's wake-up latency (tens of
//! µs) is a sizeable part of the period, so the pacer sleeps to
//! `deadline − spin` and spins the rest.

use runtime::clock::now_ns;

/// Rates from which the last [`SPIN_NS`] before a deadline are spun.
pub const SPIN_FROM_HZ: f64 = 1000.0;
/// How long before a deadline to stop sleeping and spin at high rates.
pub const SPIN_NS: u64 = 100_000;

/// The schedule of a fixed-rate loop.
#[derive(Debug, Clone)]
pub struct Pacer {
    period_ns: u64,
    spin_ns: u64,
    epoch_ns: u64,
    /// Index of the next step within the epoch.
    next: u64,
    overruns: u64,
}

impl Pacer {
    /// A schedule at `rate_hz` (positive and finite, checked by the caller)
    /// whose first step is due at `start_ns`.
    pub fn new(rate_hz: f64, start_ns: u64) -> Self {
        let period_ns = (1e9 / rate_hz).round().max(1.0) as u64;
        Self {
            period_ns,
            spin_ns: if rate_hz >= SPIN_FROM_HZ { SPIN_NS } else { 0 },
            epoch_ns: start_ns,
            next: 0,
            overruns: 0,
        }
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Steps that were more than a period late and restarted the schedule.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Claims the next step given the time `now_ns` and returns when it is
    /// due (possibly already past). Resynchronises if it is more than a
    /// period overdue.
    pub fn next_deadline(&mut self, now_ns: u64) -> u64 {
        let mut due = self.epoch_ns + self.next * self.period_ns;
        if now_ns > due + self.period_ns {
            self.overruns += 1;
            self.epoch_ns = now_ns;
            self.next = 0;
            due = now_ns;
        }
        self.next += 1;
        due
    }

    /// Blocks until the next step is due and returns its deadline; returns
    /// `None` early if `stop()` becomes true (checked whenever a signal
    /// interrupts the sleep).
    pub fn wait(&mut self, stop: impl Fn() -> bool) -> Option<u64> {
        let due = self.next_deadline(now_ns());
        let wake = due.saturating_sub(self.spin_ns);
        while now_ns() < wake {
            if stop() {
                return None;
            }
            sleep_until(wake);
        }
        while now_ns() < due {
            std::hint::spin_loop();
        }
        (!stop()).then_some(due)
    }
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` or a signal
/// interrupts the sleep.
fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn deadlines_are_absolute_whatever_the_work_takes() {
        let mut p = Pacer::new(100.0, 1_000 * MS);
        assert_eq!(p.period_ns(), 10 * MS);
        // Each step wakes on time, then works for a varying time.
        let mut now = 1_000 * MS;
        for k in 0..50u64 {
            let due = p.next_deadline(now);
            assert_eq!(due, 1_000 * MS + k * 10 * MS);
            now = due + (k % 7) * MS; // work, less than a period
        }
        assert_eq!(p.overruns(), 0);
    }

    #[test]
    fn a_slightly_late_step_catches_up_without_shifting_the_schedule() {
        let mut p = Pacer::new(100.0, 0);
        assert_eq!(p.next_deadline(0), 0);
        // The step due at 10 ms starts at 15 ms: late, but within a period.
        assert_eq!(p.next_deadline(15 * MS), 10 * MS);
        assert_eq!(p.next_deadline(16 * MS), 20 * MS);
        assert_eq!(p.overruns(), 0);
    }

    #[test]
    fn far_behind_resyncs_and_counts_instead_of_bursting() {
        let mut p = Pacer::new(1000.0, 0);
        assert_eq!(p.next_deadline(0), 0);
        // Stalled for 50 ms: due at 1 ms, now 50 ms.
        assert_eq!(p.next_deadline(50 * MS), 50 * MS);
        assert_eq!(p.overruns(), 1);
        // The new schedule continues from the resync point, one period apart.
        assert_eq!(p.next_deadline(50 * MS + 10), 51 * MS);
        assert_eq!(p.next_deadline(51 * MS), 52 * MS);
        assert_eq!(p.overruns(), 1);
    }
}
