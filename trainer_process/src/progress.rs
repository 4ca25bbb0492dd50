//! What the trainer tells its operator: a progress bar when stderr is a
//! terminal, plain `key value` log lines every few seconds otherwise (logs,
//! the launcher, tests), and one line per event (checkpoint written, live
//! data problems, the end).

use std::fmt::Display;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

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
            None => common::log_line!("{PREFIX} {message}"),
        }
    }
}

/// The state of training after one iteration.
#[derive(Debug, Clone, Copy)]
pub struct Status {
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
}

/// The progress display of one run.
#[derive(Debug)]
pub struct Progress {
    log: Log,
    bar: Option<ProgressBar>,
    /// Target iteration count (0 = until stopped).
    target: u64,
    interval: Duration,
    /// Start of the current reporting interval and the iteration count then.
    since: Instant,
    since_iteration: u64,
    /// Iterations per second over the last interval (None before the first).
    rate: Option<f64>,
    last_wait_report: Option<Instant>,
    /// No iteration reported yet: the first one gets a line at once.
    first: bool,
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
        Self {
            log: Log { bar: bar.clone() },
            bar,
            target,
            interval,
            since: Instant::now(),
            since_iteration: start,
            rate: None,
            last_wait_report: None,
            first: true,
            max_grad_norm: 0.0,
        }
    }

    /// The handle for event lines.
    pub fn log(&self) -> Log {
        self.log.clone()
    }

    /// Reports an iteration: the bar moves every time, a plain line comes
    /// at most once per interval.
    pub fn iteration(&mut self, s: &Status) {
        self.last_wait_report = None;
        self.max_grad_norm = self.max_grad_norm.max(s.grad_norm);
        let elapsed = self.since.elapsed();
        // The bar refreshes its rate every second, log lines per interval.
        let rate_window = match self.bar {
            Some(_) => self.interval.min(Duration::from_secs(1)),
            None => self.interval,
        };
        if elapsed >= rate_window {
            self.rate =
                Some((s.iteration - self.since_iteration) as f64 / elapsed.as_secs_f64().max(1e-9));
            self.since = Instant::now();
            self.since_iteration = s.iteration;
        }
        let rate = self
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
            None if elapsed >= self.interval || self.first => {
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
        self.first = false;
    }

    /// Reports waiting for data after `iteration` iterations, at most once
    /// per interval.
    pub fn waiting(&mut self, iteration: u64, what: impl Display) {
        let due = self
            .last_wait_report
            .is_none_or(|t| t.elapsed() >= self.interval);
        if due {
            self.last_wait_report = Some(Instant::now());
            match &self.bar {
                Some(bar) => bar.set_message(format!("waiting: {what}")),
                None => self.log.line(format_args!("waiting: {what}")),
            }
        }
        // Time spent waiting does not count towards iterations per second.
        self.since = Instant::now();
        self.since_iteration = iteration;
    }

    /// Removes the bar (event lines printed so far stay).
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}
