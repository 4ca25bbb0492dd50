//! `deeptrack loadtest`: the real processes, driven at a scan rate, measured
//! from the outside.
//!
//! One **row** is one run of a fresh pipeline (its own instance and
//! iceoryx2 prefix): `filter_process` pinned to core 0, optionally the live
//! `trainer_process` on core 1, a subscriber of `occupancy` in this process
//! (a SCHED_FIFO thread below the filter's priority, when the system
//! allows), and `sim_process` publishing a fixed number of scans at the
//! row's rate. The row reports
//! * the **step** compute percentiles, from the filter's own summary (decode
//!   + network, measured on its step thread);
//! * the **end-to-end** latency, scan stamp (`CLOCK_MONOTONIC` when the
//!   scan was published) to the answer's arrival at the subscriber — what a
//!   consumer of the occupancy grid sees;
//! * deadline **misses** (the filter's count of answers published later
//!   than the budget after their scan), **dropped** scans (published, never
//!   answered) and **gaps** (places where the answered `seq` jumped);
//! * the filter's CPU use (user + system, percent of one core) and RSS at
//!   the start (the first sample after the first answer, once every segment
//!   is mapped), the end and the largest sampled.
//!
//! A row is **invalid** when the machine could not keep its rate
//! ([`Row::invalid_reasons`]): its figures then measure a backlog, not the
//! pipeline, and the table prints why instead of them.
//!
//! The latency tests in `tests/latency.rs` run the same rows and assert
//! them against the real-time budget.

pub mod cli;
pub mod plot;
pub mod proc_stats;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use common::ipc::{IpcConfig, Topic};
use common::msg::OccupancyMsg;
use common::summary::{FilterSummary, LatencyUs, LoadtestRow};
use filter_process::cli::WaitMode;
use runtime::clock::now_ns;
use runtime::latency::{LatencyHistogram, Percentiles};
use runtime::rt::{RtRequest, prepare_current_thread};

use crate::procs::{LineSink, Managed, binary, describe_exit};
use crate::stages;

/// The rate `sim_process` is asked for in an unpaced ("as fast as
/// possible") row: one scan per microsecond is beyond what the filter can
/// take, so the pipeline runs at the speed of its slowest stage.
pub const UNPACED_HZ: f64 = 1e6;

/// SCHED_FIFO priority of the measuring subscriber: below the filter's step
/// thread (50), so measuring never delays the measured.
const SUBSCRIBER_FIFO_PRIORITY: i32 = 40;

/// How long after the simulator has finished the row still waits for
/// answers before it counts the missing ones as dropped.
const DRAIN_GRACE: Duration = Duration::from_secs(2);

/// How often the filter's RSS is sampled.
const RSS_EVERY: Duration = Duration::from_millis(200);

/// A paced row whose answers arrive at less than this fraction of the
/// asked rate did not run at its rate: the simulator or the filter fell
/// behind. Above it, the first-to-last span of a short row and the
/// simulator's pacing jitter (well under 1 % at 100 Hz here) do not trip it.
pub const MIN_RATE_FRACTION: f64 = 0.9;

/// One row of the load test.
#[derive(Clone)]
pub struct RowConfig {
    /// The pipeline to run (its instance and prefix must be unused).
    pub ipc: IpcConfig,
    /// Scans per second; `None` = as fast as possible.
    pub rate_hz: Option<f64>,
    /// Scans the simulator publishes.
    pub steps: u64,
    /// Run the live trainer on the other core.
    pub trainer: bool,
    /// How the filter waits for scans.
    pub wait: WaitMode,
    /// The filter's deadline after a scan's stamp, ms.
    pub budget_ms: f64,
    /// SCHED_FIFO priority of the filter's step thread (0 = none).
    pub fifo_priority: i32,
    /// Filter weights (default: the shipped ones).
    pub weights: Option<PathBuf>,
    /// Simulator seed.
    pub seed: u64,
    /// Also run `deeptrack record` on the row's pipeline, writing this
    /// file: what recording costs the filter.
    pub record: Option<PathBuf>,
    /// Where the children's stderr lines go.
    pub log: LineSink,
}

/// What one row measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub rate_hz: Option<f64>,
    pub trainer: bool,
    pub wait: WaitMode,
    pub fifo_priority: i32,
    /// Scans published.
    pub steps: u64,
    /// Answers the subscriber received.
    pub answered: u64,
    /// Answers per second at the subscriber, first to last.
    pub achieved_hz: f64,
    pub step_us: Percentiles,
    pub e2e_us: Percentiles,
    /// The `seq` of the scan whose answer took longest end to end.
    pub e2e_max_seq: u64,
    pub misses: u64,
    pub gaps: u64,
    pub dropped: u64,
    /// Whether every answer arrived in `seq` order (no duplicates, no going back).
    pub in_order: bool,
    pub filter_cpu_percent: f64,
    /// Largest sampled filter RSS, KiB.
    pub filter_rss_kb: u64,
    pub filter_rss_start_kb: u64,
    pub filter_rss_end_kb: u64,
    /// The weights version the filter ended on (> 0: it swapped in trainer snapshots).
    pub weights_version: u64,
    /// The filter's whole summary (its last stdout line).
    pub filter_summary: FilterSummary,
}

impl Row {
    /// Why this row's figures do not measure the pipeline, one sentence
    /// each; empty when they do. The machine could not keep the row's rate
    /// when (paced rows) answers came far slower than asked
    /// ([`MIN_RATE_FRACTION`]), when scans were published and never
    /// answered (any row: the filter's queue overflowed or it stopped), or
    /// when scans reached the filter already older than the budget
    /// (late-input misses: they queued, in the simulator, the transport or
    /// behind a backlog at the filter). An unpaced row is asked for no
    /// rate, so only drops and queueing count: its achieved rate is its
    /// result (the table prints it for every row), its latencies are a
    /// full queue's.
    pub fn invalid_reasons(&self) -> Vec<String> {
        let mut reasons = Vec::new();
        if let Some(asked) = self.rate_hz
            && self.achieved_hz < MIN_RATE_FRACTION * asked
        {
            reasons.push(format!(
                "achieved {:.1} Hz of the {asked} Hz asked (below {:.0} %)",
                self.achieved_hz,
                MIN_RATE_FRACTION * 100.0
            ));
        }
        if self.dropped > 0 {
            reasons.push(format!("{} of {} scans dropped", self.dropped, self.steps));
        }
        let late = self.filter_summary.misses_late_input;
        if late > 0 {
            reasons.push(format!(
                "{late} scans reached the filter already older than the budget (queued)"
            ));
        }
        reasons
    }

    /// The row as `loadtest --json` prints it (`rate_hz` is `null` for the
    /// unpaced row).
    pub fn record(&self) -> LoadtestRow {
        let invalid_reasons = self.invalid_reasons();
        LoadtestRow {
            achieved_hz: self.achieved_hz,
            answered: self.answered,
            dropped: self.dropped,
            e2e_max_seq: self.e2e_max_seq,
            e2e_us: LatencyUs::from(&self.e2e_us),
            fifo_priority: self.fifo_priority,
            filter_cpu_percent: self.filter_cpu_percent,
            filter_rss_end_kb: self.filter_rss_end_kb,
            filter_rss_kb: self.filter_rss_kb,
            filter_rss_start_kb: self.filter_rss_start_kb,
            gaps: self.gaps,
            in_order: self.in_order,
            valid: invalid_reasons.is_empty(),
            invalid_reasons,
            misses: self.misses,
            misses_late_input: self.filter_summary.misses_late_input,
            misses_slow_step: self.filter_summary.misses_slow_step,
            pinned: self.filter_summary.pinned,
            rate_hz: self.rate_hz,
            sched_fifo: self.filter_summary.sched_fifo,
            step_us: LatencyUs::from(&self.step_us),
            steps: self.steps,
            trainer: self.trainer,
            wait: self.wait.name().to_string(),
            weights_version: self.weights_version,
        }
    }
}

/// What the subscriber thread counted.
struct Received {
    answered: u64,
    gaps: u64,
    in_order: bool,
    e2e: LatencyHistogram,
    first_ns: u64,
    last_ns: u64,
    /// The `seq` of the slowest answer, and its latency in ns.
    worst: (u64, u64),
}

/// Runs one row: starts the processes, measures, stops them all.
pub fn run_row(cfg: &RowConfig) -> Result<Row> {
    anyhow::ensure!(
        cfg.steps >= 2,
        "Unable to run a load-test row of {} steps since it needs at least 2",
        cfg.steps
    );
    let budget = format!("{}", cfg.budget_ms);
    let fifo = cfg.fifo_priority.to_string();
    let filter_args = stages::filter_args(
        &cfg.ipc,
        cfg.weights.as_deref(),
        &[
            "--budget-ms",
            &budget,
            "--wait",
            cfg.wait.name(),
            "--status-interval",
            "1",
            "--fifo-priority",
            &fifo,
        ],
    );
    let mut filter = start(
        "filter_process",
        &filter_args,
        cfg,
        Some(stages::FILTER_READY),
    )?;
    let trainer = match cfg.trainer {
        true => {
            let args = stages::live_trainer_args(&cfg.ipc, cfg.weights.as_deref())
                .context("Unable to set up the live trainer")?;
            Some(start(
                "trainer_process",
                &args,
                cfg,
                Some(stages::TRAINER_READY),
            )?)
        }
        false => None,
    };

    // The subscriber exists before the first scan, so it sees every answer.
    let stop = Arc::new(AtomicBool::new(false));
    let answered = Arc::new(AtomicU64::new(0));
    let (ready_tx, ready_rx) = mpsc::channel();
    let (done_tx, done_rx) = mpsc::channel();
    let subscriber = {
        let (ipc, stop, last_seq) = (cfg.ipc.clone(), Arc::clone(&stop), cfg.steps - 1);
        let answered = Arc::clone(&answered);
        std::thread::Builder::new()
            .name("loadtest-subscriber".into())
            .spawn(move || {
                let result = subscribe(&ipc, last_seq, &stop, &answered, &ready_tx);
                let _ = done_tx.send(());
                result
            })
            .context("Unable to start the subscriber thread")?
    };
    ready_rx
        .recv()
        .context("Unable to start the subscriber since its thread ended")??;

    // Subscribed before the first scan, like the measuring subscriber.
    let recorder = match &cfg.record {
        Some(out) => {
            let mut args = vec![
                "record".to_string(),
                "--out".into(),
                out.display().to_string(),
            ];
            args.extend(stages::pipeline_args(&cfg.ipc));
            Some(start(
                "deeptrack",
                &args,
                cfg,
                Some(crate::record::READY_LINE),
            )?)
        }
        None => None,
    };

    let pid = filter.pid();
    // Until the first answer the filter is still connecting to the
    // simulator's (and the trainer's) segments; "start" is the first
    // sample after it.
    let mut rss_start: Option<u64> = None;
    let mut rss_max = proc_stats::rss_kb(pid)?;
    let cpu_start = proc_stats::cpu_seconds(pid)?;
    let started = Instant::now();
    let rate = cfg.rate_hz.unwrap_or(UNPACED_HZ);
    let sim_args = stages::sim_args(&cfg.ipc, rate, cfg.seed, cfg.steps);
    let mut sim = start("sim_process", &sim_args, cfg, None)?;

    let mut sim_done: Option<Instant> = None;
    let watched = loop {
        match done_rx.recv_timeout(RSS_EVERY) {
            Ok(()) | Err(mpsc::RecvTimeoutError::Disconnected) => break Ok(()),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
        }
        let rss = proc_stats::rss_kb(pid).unwrap_or(0);
        rss_max = rss_max.max(rss);
        if rss_start.is_none() && answered.load(Ordering::Relaxed) > 0 {
            rss_start = Some(rss);
        }
        if let Some(status) = filter.try_exit()? {
            break Err(anyhow::anyhow!(
                "filter_process {} during the row; its last line was: {}",
                describe_exit(status),
                filter.last_line()
            ));
        }
        if sim_done.is_none()
            && let Some(status) = sim.try_exit()?
        {
            if !status.success() {
                break Err(anyhow::anyhow!(
                    "sim_process {} during the row; its last line was: {}",
                    describe_exit(status),
                    sim.last_line()
                ));
            }
            sim_done = Some(Instant::now());
        }
        if sim_done.is_some_and(|t| t.elapsed() > DRAIN_GRACE) {
            break Ok(()); // the last answers are not coming: count them dropped
        }
    };
    stop.store(true, Ordering::Relaxed);
    let received = subscriber
        .join()
        .map_err(|_| anyhow::anyhow!("Unable to measure since the subscriber thread panicked"));
    let elapsed = started.elapsed().as_secs_f64();
    let cpu_end = proc_stats::cpu_seconds(pid).unwrap_or(cpu_start);
    let rss_end = proc_stats::rss_kb(pid).unwrap_or(0);
    rss_max = rss_max.max(rss_end);
    if let Some(mut t) = trainer {
        t.stop(Duration::from_secs(10))?;
    }
    sim.stop(Duration::from_secs(5))?;
    if let Some(mut r) = recorder {
        let status = r.stop(Duration::from_secs(10))?;
        anyhow::ensure!(
            status.success(),
            "Unable to record the row since deeptrack record {}; its last line was: {}",
            describe_exit(status),
            r.last_line()
        );
    }
    let filter_status = filter.stop(Duration::from_secs(5))?;
    watched?;
    let received = received??;
    if !filter_status.success() {
        bail!(
            "filter_process {} at the end of the row; its last line was: {}",
            describe_exit(filter_status),
            filter.last_line()
        );
    }
    let summary = parse_summary(&filter.stdout())?;
    let span_s = received.last_ns.saturating_sub(received.first_ns) as f64 / 1e9;
    Ok(Row {
        rate_hz: cfg.rate_hz,
        trainer: cfg.trainer,
        wait: cfg.wait,
        fifo_priority: cfg.fifo_priority,
        steps: cfg.steps,
        answered: received.answered,
        achieved_hz: if span_s > 0.0 {
            (received.answered.saturating_sub(1)) as f64 / span_s
        } else {
            0.0
        },
        step_us: percentiles_of(&summary.step_us, summary.steps),
        e2e_us: received.e2e.percentiles(),
        e2e_max_seq: received.worst.0,
        misses: summary.misses,
        gaps: received.gaps,
        dropped: cfg.steps.saturating_sub(received.answered),
        in_order: received.in_order,
        filter_cpu_percent: 100.0 * (cpu_end - cpu_start) / elapsed.max(1e-9),
        filter_rss_kb: rss_max,
        filter_rss_start_kb: rss_start.unwrap_or(rss_end),
        filter_rss_end_kb: rss_end,
        weights_version: summary.weights_version,
        filter_summary: summary,
    })
}

/// Starts a stage and, given a ready line, waits up to 60 s for it.
fn start(name: &str, args: &[String], cfg: &RowConfig, ready: Option<&str>) -> Result<Managed> {
    let mut child =
        Managed::spawn_with_ready(name, &binary(name)?, args, Arc::clone(&cfg.log), ready)?;
    if ready.is_some() && !child.wait_ready(Duration::from_secs(60))? {
        bail!("Unable to start {name} since it was not ready within 60 s");
    }
    Ok(child)
}

/// The subscriber thread: every answer until `last_seq` arrives or `stop`.
fn subscribe(
    ipc: &IpcConfig,
    last_seq: u64,
    stop: &AtomicBool,
    answered: &AtomicU64,
    ready: &mpsc::Sender<Result<()>>,
) -> Result<Received> {
    // Best effort: without the privilege the thread runs at normal priority.
    let _ = prepare_current_thread(RtRequest {
        core: None,
        fifo_priority: Some(SUBSCRIBER_FIFO_PRIORITY),
        lock_memory: false,
    });
    let open = || -> Result<_> {
        let node = ipc.node("loadtest")?;
        let answers = ipc.subscriber::<OccupancyMsg>(&node)?;
        let listener = ipc.listener(&node, Topic::Occupancy)?;
        Ok((node, answers, listener))
    };
    let (_node, answers, listener) = match open() {
        Ok(ports) => {
            let _ = ready.send(Ok(()));
            ports
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            bail!("the subscriber could not start");
        }
    };
    let mut r = Received {
        answered: 0,
        gaps: 0,
        in_order: true,
        e2e: LatencyHistogram::new(),
        first_ns: 0,
        last_ns: 0,
        worst: (0, 0),
    };
    let mut previous: Option<u64> = None;
    while !stop.load(Ordering::Relaxed) {
        while let Some(sample) = answers.receive().context("Unable to receive occupancy")? {
            let now = now_ns();
            let e2e = now.saturating_sub(sample.scan_stamp_ns);
            r.e2e.record_ns(e2e);
            if e2e > r.worst.1 {
                r.worst = (sample.seq, e2e);
            }
            if r.answered == 0 {
                r.first_ns = now;
            }
            r.last_ns = now;
            r.answered += 1;
            answered.store(r.answered, Ordering::Relaxed);
            match previous {
                Some(p) if sample.seq <= p => r.in_order = false,
                Some(p) if sample.seq > p + 1 => r.gaps += 1,
                _ => {}
            }
            previous = Some(sample.seq);
            if sample.seq == last_seq {
                return Ok(r);
            }
        }
        common::ipc::wait_for_notification(&listener, Duration::from_millis(20))
            .context("Unable to wait for occupancy")?;
    }
    Ok(r)
}

/// The filter's final summary: the last JSON line of its stdout, every key
/// of [`FilterSummary`] required.
fn parse_summary(stdout: &str) -> Result<FilterSummary> {
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .with_context(|| {
            format!(
                "Unable to read the filter's summary since its stdout has no JSON line: {stdout:?}"
            )
        })?;
    serde_json::from_str(line)
        .with_context(|| format!("Unable to parse the filter's summary {line:?}"))
}

/// A summary's percentiles back into [`Percentiles`] of `count` values.
fn percentiles_of(l: &LatencyUs, count: u64) -> Percentiles {
    Percentiles {
        p50: l.p50,
        p99: l.p99,
        p999: l.p999,
        max: l.max,
        count,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn the_summary_is_the_last_json_line() {
        let last = FilterSummary {
            steps: 3000,
            step_us: LatencyUs {
                p50: 300.5,
                p99: 400.0,
                p999: 450.0,
                max: 500.0,
            },
            ..FilterSummary::default()
        };
        let first = FilterSummary {
            steps: 1,
            ..FilterSummary::default()
        };
        let out = format!(
            "noise\n{}\n{}\n",
            serde_json::to_string(&first).unwrap(),
            serde_json::to_string(&last).unwrap()
        );
        let s = parse_summary(&out).unwrap();
        assert_eq!(s.steps, 3000);
        let p = percentiles_of(&s.step_us, 3000);
        assert_eq!((p.p50, p.p99, p.p999, p.max), (300.5, 400.0, 450.0, 500.0));
        let e = parse_summary("filter: error\n").unwrap_err().to_string();
        assert!(e.contains("no JSON line"), "{e}");
        // A summary without a key fails, naming the key, rather than reading 0.
        let renamed = out.replace("\"misses\"", "\"deadline_misses\"");
        let e = format!("{:#}", parse_summary(&renamed).unwrap_err());
        assert!(e.contains("unknown field `deadline_misses`"), "{e}");
        let missing = out.replace("\"misses\":0,", "");
        let e = format!("{:#}", parse_summary(&missing).unwrap_err());
        assert!(e.contains("missing field `misses`"), "{e}");
    }

    /// A valid row as a test needs one: `rate_hz` paced (or unpaced),
    /// trainer on or off, every end-to-end percentile at `e2e_us`.
    pub(crate) fn test_row(rate_hz: Option<f64>, trainer: bool, e2e_us: f64) -> Row {
        Row {
            rate_hz,
            trainer,
            wait: WaitMode::Spin,
            fifo_priority: 50,
            steps: 10,
            answered: 10,
            achieved_hz: rate_hz.unwrap_or(2500.0),
            step_us: Percentiles::default(),
            e2e_us: Percentiles {
                count: 10,
                p50: e2e_us,
                p99: e2e_us,
                p999: e2e_us,
                max: e2e_us,
            },
            e2e_max_seq: 0,
            misses: 0,
            gaps: 0,
            dropped: 0,
            in_order: true,
            filter_cpu_percent: 99.0,
            filter_rss_kb: 20000,
            filter_rss_start_kb: 19000,
            filter_rss_end_kb: 20000,
            weights_version: 0,
            filter_summary: FilterSummary::default(),
        }
    }

    #[test]
    fn an_unpaced_row_has_a_null_rate_in_json() {
        let record = test_row(None, true, 0.0).record();
        let j = serde_json::to_value(&record).unwrap();
        assert!(j["rate_hz"].is_null());
        assert_eq!(j["wait"], "spin");
        for key in ["step_us", "e2e_us"] {
            for p in ["p50", "p99", "p999", "max"] {
                assert!(j[key][p].is_number(), "{key}.{p}");
            }
        }
        assert_eq!(serde_json::from_value::<LoadtestRow>(j).unwrap(), record);
    }

    #[test]
    fn a_row_that_could_not_keep_its_rate_is_invalid_saying_why() {
        let kept = Row {
            achieved_hz: 99.6,
            ..test_row(Some(100.0), false, 400.0)
        };
        assert_eq!(kept.invalid_reasons(), Vec::<String>::new());
        let record = kept.record();
        assert!(record.valid && record.invalid_reasons.is_empty());
        // Asked 100 Hz, got 70: the figures are a backlog's.
        let slow = Row {
            achieved_hz: 70.0,
            ..kept.clone()
        };
        let reasons = slow.invalid_reasons();
        assert_eq!(
            reasons,
            ["achieved 70.0 Hz of the 100 Hz asked (below 90 %)"],
            "{reasons:?}"
        );
        let slow = Row {
            rate_hz: Some(2000.0),
            ..slow
        };
        assert!(slow.invalid_reasons()[0].contains("of the 2000 Hz asked"));
        assert!(!slow.record().valid);
        // Just above the line is kept; just below is not.
        let edge = |achieved_hz| Row {
            achieved_hz,
            ..kept.clone()
        };
        assert!(edge(MIN_RATE_FRACTION * 100.0).invalid_reasons().is_empty());
        assert_eq!(
            edge(MIN_RATE_FRACTION * 100.0 - 0.1)
                .invalid_reasons()
                .len(),
            1
        );
        // Drops and queueing count on their own, each named.
        let mut queued = Row {
            dropped: 3,
            ..kept.clone()
        };
        queued.filter_summary.misses_late_input = 5;
        assert_eq!(
            queued.invalid_reasons(),
            [
                "3 of 10 scans dropped",
                "5 scans reached the filter already older than the budget (queued)"
            ]
        );
        // Slow steps alone are the pipeline's own misses: the row stays valid.
        let mut slow_steps = kept.clone();
        slow_steps.filter_summary.misses_slow_step = 4;
        assert!(slow_steps.invalid_reasons().is_empty());
        // An unpaced row has no rate to fall behind.
        let unpaced = Row {
            achieved_hz: 1.0,
            dropped: 1,
            ..test_row(None, false, 400.0)
        };
        assert_eq!(unpaced.invalid_reasons(), ["1 of 10 scans dropped"]);
    }
}
