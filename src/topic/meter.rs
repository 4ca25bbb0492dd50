//! `topic hz` and `topic bw`: rate, sequence gaps, age and bandwidth of
//! a topic, over a bounded run or a rolling window.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use anyhow::Result;
use runtime::clock::now_ns;

use super::header::Header;
use super::{MeterArgs, subscribe};

/// What `measure` prints.
#[derive(Debug, Clone, Copy)]
pub(super) enum Report {
    /// `topic hz`: rate, sequence gaps, age.
    Rate,
    /// `topic bw`: payload size × rate.
    Bandwidth,
}

/// The arrivals of one topic: all of them over `--seconds`, the last
/// `--window` in the every-second mode.
struct Meter {
    capacity: usize,
    /// Messages replayed from the topic's history: they arrive when the
    /// writer connects to this reader, not when they were published, so
    /// they count for neither rate nor age (a rate of the weights topic
    /// from its replay and one fresh snapshot would be the reader's
    /// start-up, not the trainer's publishing period).
    replayed: u64,
    /// Arrival time, age (µs, when the message carries a stamp) and
    /// writer.
    arrivals: VecDeque<(Instant, Option<u64>, u64)>,
    /// Messages since the start, and since the last line.
    total: u64,
    fresh: u64,
    /// Sequence gaps since the start, per writer.
    gaps: u64,
    last_seq: HashMap<u64, u64>,
}

impl Meter {
    fn new(capacity: usize) -> Self {
        Self {
            capacity,
            replayed: 0,
            arrivals: VecDeque::new(),
            total: 0,
            fresh: 0,
            gaps: 0,
            last_seq: HashMap::new(),
        }
    }

    fn record<T: Header>(&mut self, m: &T) {
        let prev = self.last_seq.insert(m.writer(), m.seq());
        if let Some(prev) = prev
            && m.seq() > prev.saturating_add(1)
        {
            self.gaps += m.seq() - prev - 1;
        }
        // A writer's first message on a topic with history is its replay:
        // iceoryx2 hands a new reader the writer's latest when the writer
        // next updates its connections, which its next send does first, so
        // even a message stamped after this reader subscribed can come as
        // history, a period late. Wrong only for a writer that starts
        // after the reader, which costs the rate one interval.
        if T::QOS.history > 0 && prev.is_none() {
            self.replayed += 1;
            return;
        }
        let age_us = m.stamp_ns().map(|s| now_ns().saturating_sub(s) / 1000);
        if self.arrivals.len() == self.capacity {
            self.arrivals.pop_front();
        }
        self.arrivals
            .push_back((Instant::now(), age_us, m.writer()));
        self.total += 1;
        self.fresh += 1;
    }

    /// "2 messages in 2.1 s (1 from history)": what a bounded run saw.
    fn counted(&self, elapsed: Duration) -> String {
        let history = match self.replayed {
            0 => String::new(),
            n => format!(" ({n} from history)"),
        };
        format!(
            "{} messages in {:.1} s{history}",
            self.total + self.replayed,
            elapsed.as_secs_f64()
        )
    }

    /// Messages per second: per writer between its first and its last
    /// arrival kept, summed over the writers (interleaved writers, as on
    /// status, would otherwise read n/span for n - 1 intervals: 2.2 Hz for
    /// two at 1 Hz over 3 s). `None` when no writer has two arrivals (a
    /// rate needs an interval).
    fn rate_hz(&self) -> Option<f64> {
        let mut spans: HashMap<u64, (Instant, Instant, usize)> = HashMap::new();
        for &(at, _, writer) in &self.arrivals {
            let span = spans.entry(writer).or_insert((at, at, 0));
            span.1 = at;
            span.2 += 1;
        }
        let rates: Vec<f64> = spans
            .values()
            .filter_map(|&(first, last, n)| {
                let span = last.duration_since(first).as_secs_f64();
                (n >= 2 && span > 0.0).then(|| (n - 1) as f64 / span)
            })
            .collect();
        (!rates.is_empty()).then(|| rates.iter().sum())
    }

    /// "age p50 120 us p99 300 us p99.9 600 us max 900 us" over the arrivals kept, "age
    /// n/a" for messages without a stamp (weights) or none yet.
    fn ages(&self) -> String {
        let mut ages: Vec<u64> = self.arrivals.iter().filter_map(|a| a.1).collect();
        if ages.is_empty() {
            return "age n/a".into();
        }
        ages.sort_unstable();
        let at = |q: f64| ages[((ages.len() - 1) as f64 * q).round() as usize];
        format!(
            "age p50 {} us p99 {} us p99.9 {} us max {} us",
            at(0.5),
            at(0.99),
            at(0.999),
            ages[ages.len() - 1]
        )
    }

    /// The figures of `report` for a payload of `size` bytes.
    fn figures(&self, report: Report, size: usize) -> String {
        let rate = self.rate_hz();
        match report {
            Report::Rate => format!(
                "rate {}, seq gaps {}, {}",
                hertz(rate),
                self.gaps,
                self.ages()
            ),
            Report::Bandwidth => format!(
                "{}, {size} B per message, rate {}",
                rate.map_or("n/a".into(), |r| bytes_per_second(size as f64 * r)),
                hertz(rate)
            ),
        }
    }
}

/// "49.9 Hz", or "n/a" without a rate (a unit after "n/a" would read as
/// a measurement).
fn hertz(rate: Option<f64>) -> String {
    rate.map_or("n/a".into(), |r| format!("{} Hz", significant(r)))
}

/// Three significant digits below 10, one decimal above: 0.512, 9.87,
/// 99.8, 1000.0.
fn significant(x: f64) -> String {
    let decimals = if x >= 10.0 {
        1
    } else if x >= 1.0 {
        2
    } else {
        3
    };
    format!("{x:.decimals$}")
}

/// "13.12 MB/s" (decimal units, as network rates are given).
fn bytes_per_second(bps: f64) -> String {
    let (value, unit) = match bps {
        b if b >= 1e9 => (b / 1e9, "GB/s"),
        b if b >= 1e6 => (b / 1e6, "MB/s"),
        b if b >= 1e3 => (b / 1e3, "KB/s"),
        b => (b, "B/s"),
    };
    format!("{value:.2} {unit}")
}

/// `topic hz` and `topic bw`: one line after `--seconds`, or a line a
/// second over the last `--window` messages until Ctrl-C ("no new
/// messages" when none came in that second, as `ros2 topic hz` says).
pub(super) fn measure<T: Header>(a: &MeterArgs, report: Report) -> Result<()> {
    let topic = T::TOPIC.name();
    let size = size_of::<T>();
    if let Some(seconds) = a.seconds {
        anyhow::ensure!(
            seconds.is_finite() && seconds > 0.0,
            "Unable to measure for --seconds {seconds} since it must be a positive number"
        );
        let start = Instant::now();
        let deadline = start + Duration::from_secs_f64(seconds);
        let mut meter = Meter::new(usize::MAX);
        subscribe::<T>(
            &a.ipc,
            Some(deadline),
            |m| {
                meter.record(m);
                Ok(true)
            },
            |_| Ok(()),
        )?;
        runtime::out_line!(
            "{topic}: {}, {}",
            meter.counted(start.elapsed()),
            meter.figures(report, size)
        )?;
        return Ok(());
    }
    anyhow::ensure!(
        a.window >= 2,
        "Unable to measure over --window {} since a rate needs at least 2 messages",
        a.window
    );
    let meter = std::cell::RefCell::new(Meter::new(a.window));
    let mut next_line = Instant::now() + Duration::from_secs(1);
    subscribe::<T>(
        &a.ipc,
        None,
        |m| {
            meter.borrow_mut().record(m);
            Ok(true)
        },
        |now| {
            if now < next_line {
                return Ok(());
            }
            next_line += Duration::from_secs(1);
            let mut meter = meter.borrow_mut();
            if meter.fresh == 0 {
                runtime::out_line!("{topic}: no new messages")?;
            } else {
                runtime::out_line!(
                    "{topic}: {} over {} messages",
                    meter.figures(report, size),
                    meter.arrivals.len()
                )?;
            }
            meter.fresh = 0;
            Ok(())
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::{StatusMsg, WeightsMsg};

    #[test]
    fn rates_need_an_interval_and_ages_need_stamps() {
        let mut meter = Meter::new(10);
        assert_eq!(meter.rate_hz(), None);
        assert!(
            meter.figures(Report::Rate, 8).starts_with("rate n/a, "),
            "{}",
            meter.figures(Report::Rate, 8)
        );
        assert!(meter.figures(Report::Bandwidth, 8).starts_with("n/a, 8 B"));
        let start = Instant::now();
        let at = |ms| start + Duration::from_millis(ms);
        meter.arrivals.push_back((start, None, 0));
        assert_eq!(meter.rate_hz(), None, "one message has no rate");
        meter.arrivals.push_back((at(500), None, 1));
        assert_eq!(meter.rate_hz(), None, "nor one from each of two writers");
        meter.arrivals.push_back((at(1000), None, 0));
        let rate = meter.rate_hz().unwrap();
        assert!((rate - 1.0).abs() < 1e-9, "{rate}");
        meter.arrivals.push_back((at(1500), None, 1));
        let rate = meter.rate_hz().unwrap();
        assert!((rate - 2.0).abs() < 1e-9, "two writers at 1 Hz: {rate}");
        meter.arrivals.pop_back();
        assert_eq!(meter.ages(), "age n/a");
        assert_eq!(
            meter.figures(Report::Bandwidth, 2000),
            "2.00 KB/s, 2000 B per message, rate 1.00 Hz"
        );
    }

    #[test]
    fn history_replays_count_for_neither_rate_nor_age() {
        let mut meter = Meter::new(10);
        // Status: each writer's first is its replayed latest, whatever its
        // stamp says; the next ones are fresh.
        let status = |run_id, seq, stamp_ns| StatusMsg {
            run_id,
            seq,
            stamp_ns,
            ..StatusMsg::default()
        };
        let now = now_ns();
        meter.record(&status(7, 40, now));
        meter.record(&status(8, 3, now));
        meter.record(&status(7, 41, now));
        assert_eq!((meter.replayed, meter.total, meter.gaps), (2, 1, 0));
        assert_eq!(meter.rate_hz(), None, "one fresh message has no rate");
        assert_eq!(
            meter.counted(Duration::from_millis(2100)),
            "3 messages in 2.1 s (2 from history)"
        );
        // Weights: the same, per trainer run; gaps counted per run too.
        let mut meter = Meter::new(10);
        // SAFETY: all-zero bytes are a valid WeightsMsg (integers, floats).
        let mut weights = unsafe { test_support::boxed_filled::<WeightsMsg>(0) };
        for (run_id, version) in [(1, 5), (1, 6), (2, 6), (2, 8)] {
            weights.run_id = run_id;
            weights.version = version;
            meter.record(&*weights);
        }
        assert_eq!((meter.replayed, meter.total, meter.gaps), (2, 2, 1));
        assert_eq!(meter.ages(), "age n/a");
    }
}
