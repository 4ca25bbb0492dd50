//! What the trainer tells its operator: a progress bar when stderr is a
//! terminal, plain `key value` log lines every few seconds otherwise (logs,
//! the launcher, tests), and one line per event (checkpoint written, live
//! data problems, the end).

use std::fmt::Display;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::source::live::InstanceCounts;

/// Every line starts with this, so that lines from several processes can be told apart.
const PREFIX: &str = "trainer_process:";

/// A cloneable handle for event lines, usable from any thread; with a
/// progress bar the lines are printed above it instead of through it.
#[derive(Debug, Clone)]
pub struct Log {
    bar: Option<ProgressBar>,
}

impl Log {
    /// Lines straight to stderr.
    pub fn plain() -> Self {
        Self { bar: None }
    }

    pub fn line(&self, message: impl Display) {
        match &self.bar {
            Some(bar) => bar.println(format!("{PREFIX} {message}")),
            None => runtime::log_line!("{PREFIX} {message}"),
        }
    }
}

/// The state of training after one iteration.
#[derive(Debug, Clone, Copy)]
pub struct Status<'a> {
    /// Iterations done.
    pub iteration: u64,
    /// Running mean of the loss.
    pub loss: f32,
    /// Version of the last weights snapshot published (0 = none yet).
    pub snapshot_version: u64,
    /// Time spent getting the batch's data this iteration.
    pub data: Duration,
    /// Time spent in the training iteration proper.
    pub train: Duration,
    /// The learning rate of the next update, when a schedule changes it.
    pub scheduled_lr: Option<f32>,
    /// This iteration's gradient norm, before clipping.
    pub grad_norm: f32,
    /// Snapshots the gate did not publish, and the last one's reason.
    pub rejected_snapshots: u64,
    pub last_rejection: Option<&'a str>,
    /// A live run's scans and windows per instance (empty: not live).
    pub live: &'a [InstanceCounts],
}

/// When plain lines are due, and the iteration rate: the clock-driven part
/// of [`Progress`], given the time of each event so that tests drive it
/// without waiting.
///
/// Status lines and waiting lines have a clock each: a run that waits for
/// data before every iteration (a live run keeping pace with the stream)
/// still gets its status line every interval, and at most one waiting line
/// per interval.
#[derive(Debug)]
struct Pacing {
    interval: Duration,
    /// The span the rate is measured over (the bar refreshes it faster
    /// than the log lines come).
    rate_window: Duration,
    /// Start of the current rate window, the iteration count then, and the
    /// time spent waiting within it (which does not count towards the rate).
    window_start: Instant,
    window_iteration: u64,
    waited: Duration,
    /// A wait was reported since the last iteration: that iteration's data
    /// time was spent waiting.
    waited_for_data: bool,
    /// Iterations per second over the last window (None before the first).
    rate: Option<f64>,
    /// When the last status line and the last waiting line were due (None:
    /// none yet, so the first of each comes at once).
    last_status: Option<Instant>,
    last_wait_report: Option<Instant>,
}

impl Pacing {
    fn new(start: u64, interval: Duration, rate_window: Duration, now: Instant) -> Self {
        Self {
            interval,
            rate_window,
            window_start: now,
            window_iteration: start,
            waited: Duration::ZERO,
            waited_for_data: false,
            rate: None,
            last_status: None,
            last_wait_report: None,
        }
    }

    /// True if `last` (the previous line of a kind) is at least an interval before `now`.
    fn due(&self, last: Option<Instant>, now: Instant) -> bool {
        last.is_none_or(|t| now.saturating_duration_since(t) >= self.interval)
    }

    /// Records that `iteration` iterations were done at `now`, the last
    /// having taken `data` to get its data; true if a status line is due.
    ///
    /// The data time of an iteration that waited is the wait (the copy of
    /// the batch itself takes microseconds), measured by the caller from
    /// the start to the end of the wait: the waiting reports only mark
    /// that a wait happened, since they come at its start.
    fn iteration(&mut self, iteration: u64, data: Duration, now: Instant) -> bool {
        if std::mem::take(&mut self.waited_for_data) {
            self.waited += data;
        }
        let elapsed = now.saturating_duration_since(self.window_start);
        if elapsed >= self.rate_window {
            let working = elapsed.saturating_sub(self.waited).as_secs_f64().max(1e-9);
            self.rate = Some(iteration.saturating_sub(self.window_iteration) as f64 / working);
            self.window_start = now;
            self.window_iteration = iteration;
            self.waited = Duration::ZERO;
        }
        let due = self.due(self.last_status, now);
        if due {
            self.last_status = Some(now);
        }
        due
    }

    /// Records waiting for data at `now`; true if a waiting line is due.
    fn waiting(&mut self, now: Instant) -> bool {
        self.waited_for_data = true;
        let due = self.due(self.last_wait_report, now);
        if due {
            self.last_wait_report = Some(now);
        }
        due
    }
}

/// The progress display of one run.
#[derive(Debug)]
pub struct Progress {
    log: Log,
    bar: Option<ProgressBar>,
    /// Target iteration count (0 = until stopped).
    target: u64,
    pacing: Pacing,
    /// Largest gradient norm since the last plain line: a loss spike starts
    /// with one, and a line per interval would miss it otherwise.
    max_grad_norm: f32,
}

impl Progress {
    /// A display for a run from iteration `start` to `target` (0 = until
    /// stopped), with a bar iff stderr is a terminal; plain lines come every
    /// `interval`.
    pub fn new(start: u64, target: u64, interval: Duration) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = if target == 0 {
                ProgressBar::new_spinner()
            } else {
                ProgressBar::new(target)
            };
            bar.set_draw_target(ProgressDrawTarget::stderr_with_hz(4));
            let template = if target == 0 {
                "{spinner} iteration {pos} {msg} [{elapsed_precise}]"
            } else {
                "{bar:30} {pos}/{len} {msg} [{elapsed_precise}, eta {eta}]"
            };
            bar.set_style(ProgressStyle::with_template(template).expect("valid template"));
            bar.set_position(start);
            bar
        });
        // The bar refreshes its rate every second, log lines per interval.
        let rate_window = match bar {
            Some(_) => interval.min(Duration::from_secs(1)),
            None => interval,
        };
        Self {
            log: Log { bar: bar.clone() },
            bar,
            target,
            pacing: Pacing::new(start, interval, rate_window, Instant::now()),
            max_grad_norm: 0.0,
        }
    }

    /// The handle for event lines.
    pub fn log(&self) -> Log {
        self.log.clone()
    }

    /// Reports an iteration: the bar moves every time, a plain line comes
    /// at most once per interval (the first at once).
    pub fn iteration(&mut self, s: &Status<'_>) {
        self.max_grad_norm = self.max_grad_norm.max(s.grad_norm);
        let due = self.pacing.iteration(s.iteration, s.data, Instant::now());
        let rate = self
            .pacing
            .rate
            .map_or_else(|| "-".to_string(), |r| format!("{r:.2}"));
        let mut fields = format!(
            "loss {:.5} it/s {rate} snapshot v{} data_ms {:.2} train_ms {:.1}",
            s.loss,
            s.snapshot_version,
            s.data.as_secs_f64() * 1e3,
            s.train.as_secs_f64() * 1e3,
        );
        if let Some(lr) = s.scheduled_lr {
            fields.push_str(&format!(" lr {lr:.3e}"));
        }
        // Compact: `scans/windows r1 120/40 r2 118/38`.
        if !s.live.is_empty() {
            fields.push_str(" scans/windows");
            for c in s.live {
                fields.push_str(&format!(" {} {}/{}", c.instance, c.scans, c.windows));
            }
        }
        if s.rejected_snapshots > 0 {
            fields.push_str(&format!(
                " rejected_snapshots {} (last: {})",
                s.rejected_snapshots,
                s.last_rejection.unwrap_or("-")
            ));
        }
        // The bar shows this iteration's; a line, the largest since the last.
        match self.bar {
            Some(_) => fields.push_str(&format!(" grad_norm {:.3}", s.grad_norm)),
            None => fields.push_str(&format!(" grad_norm_max {:.3}", self.max_grad_norm)),
        }
        match &self.bar {
            Some(bar) => {
                bar.set_position(s.iteration);
                bar.set_message(fields);
            }
            None if due => {
                let of = if self.target == 0 {
                    String::new()
                } else {
                    format!("/{}", self.target)
                };
                self.log
                    .line(format_args!("iteration {}{of} {fields}", s.iteration));
                self.max_grad_norm = 0.0;
            }
            None => {}
        }
    }

    /// Reports waiting for data after `iteration` iterations, at most once
    /// per interval; the time waited does not count towards iterations per
    /// second.
    pub fn waiting(&mut self, iteration: u64, what: impl Display) {
        if !self.pacing.waiting(Instant::now()) {
            return;
        }
        match &self.bar {
            Some(bar) => bar.set_message(format!("waiting after iteration {iteration}: {what}")),
            None => self.log.line(format_args!("waiting: {what}")),
        }
    }

    /// Removes the bar (event lines printed so far stay).
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const INTERVAL: Duration = Duration::from_secs(10);

    /// Lines of each kind in `seconds` of a live run keeping pace with a
    /// 10 Hz stream: each 100 ms, 70 ms waiting for the step (reported
    /// `waits` times, 20 ms apart, from its start: the flood the issue
    /// measured) then 30 ms of training.
    fn live_run(seconds: u64, waits: u32) -> (u32, u32, Pacing) {
        let start = Instant::now();
        let mut pacing = Pacing::new(0, INTERVAL, INTERVAL, start);
        let (mut status, mut waiting) = (0, 0);
        let ms = |t: u64| start + Duration::from_millis(t);
        for i in 1..=seconds * 10 {
            let t = (i - 1) * 100;
            for k in 0..waits {
                waiting += u32::from(pacing.waiting(ms(t + 20 * u64::from(k))));
            }
            let data = Duration::from_millis(if waits == 0 { 0 } else { 70 });
            status += u32::from(pacing.iteration(i, data, ms(t + 100)));
        }
        (status, waiting, pacing)
    }

    #[test]
    fn a_run_that_waits_before_every_iteration_still_reports_every_interval() {
        let (status, waiting, pacing) = live_run(240, 3);
        // The first at once, then one per 10 s: 0.1, 10.1, ..., 230.1 s.
        assert_eq!(status, 24);
        // 0, 10, ..., 230 s.
        assert_eq!(waiting, 24);
        // 100 iterations in each window's 3 s of work (the waits left out).
        let rate = pacing.rate.expect("measured");
        assert!((rate - 100.0 / 3.0).abs() < 0.01, "{rate}");
    }

    #[test]
    fn a_run_that_never_waits_reports_every_interval_with_its_rate() {
        let (status, waiting, pacing) = live_run(100, 0);
        assert_eq!((status, waiting), (10, 0));
        let rate = pacing.rate.expect("measured");
        assert!((rate - 10.0).abs() < 0.01, "{rate}");
    }

    #[test]
    fn a_stalled_run_reports_its_wait_once_per_interval() {
        let start = Instant::now();
        let mut pacing = Pacing::new(7, INTERVAL, INTERVAL, start);
        let lines = (0..600)
            .filter(|k| pacing.waiting(start + Duration::from_millis(100 * k)))
            .count();
        // 0, 10, ..., 50 s.
        assert_eq!(lines, 6);
        assert_eq!(pacing.rate, None);
        // The first iteration after the stall gets its line at once.
        let at = |s| start + Duration::from_secs(s);
        assert!(pacing.iteration(8, Duration::from_secs(60), at(61)));
        // One iteration in the 1 s of that window that was not waiting.
        assert_eq!(pacing.rate, Some(1.0));
        assert!(!pacing.iteration(9, Duration::ZERO, at(62)));
    }
}
