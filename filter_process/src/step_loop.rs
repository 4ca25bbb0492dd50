//! The pinned step thread: scan in, occupancy out, nothing else.

use std::sync::atomic::Ordering::Relaxed;
use std::sync::{Arc, OnceLock};

use anyhow::{Context, Result};
use common::geometry::GridSpec;
use common::ipc::{IpcConfig, Topic};
use common::msg::{OccupancyMsg, RtGrant, SCAN_REJECTION_REASONS, ScanMsg};
use common::summary::{FilterSummary, LatencyUs, RejectionCounts};
use network::kernels::KernelPath;
use network::model::Params;
use runtime::clock::now_ns;
use runtime::latency::LatencyHistogram;
use runtime::rt::{RtRequest, prepare_current_thread};
use runtime::shutdown::Shutdown;

use crate::cli::WaitMode;
use crate::deadline::{Deadline, Verdict};
use crate::filter::{Filter, Snapshot, StepError};
use crate::mailbox::Mailbox;
use crate::status::StatusBoard;
use crate::wake::{self, WaitPlan};

pub struct StepConfig {
    pub ipc: IpcConfig,
    pub grid: GridSpec,
    pub params: Params,
    pub path: KernelPath,
    pub predict_ahead: u32,
    pub budget_ns: u64,
    pub wait: WaitMode,
    /// `--wait hybrid`'s warm-up window, ns.
    pub warm_up_ns: u64,
    pub core: Option<usize>,
    pub fifo_priority: Option<i32>,
    pub max_steps: u64,
    pub ego: crate::ego::EgoConfig,
    pub gap_fill: crate::gaps::GapConfig,
    pub board: Arc<StatusBoard>,
    pub mailbox: Arc<Mailbox<Snapshot>>,
    pub shutdown: Shutdown,
}

/// The first rejected scan of each [`common::msg::ScanRejection`] reason,
/// kept for the monitor's log (each set once, from the step thread;
/// decoding errors hold only numbers, so keeping one does not allocate).
static FIRST_SCAN_ERRORS: [OnceLock<StepError>; SCAN_REJECTION_REASONS] =
    [const { OnceLock::new() }; SCAN_REJECTION_REASONS];

/// The first rejected scan of the reason with counter index `reason`.
pub fn first_scan_error(reason: usize) -> Option<&'static StepError> {
    FIRST_SCAN_ERRORS[reason].get()
}

/// The first scan whose stamp was not sane: `(seq, stamp_ns, sent_ns)`.
static FIRST_FLAGGED_STAMP: OnceLock<(u64, u64, u64)> = OnceLock::new();

pub fn first_flagged_stamp() -> Option<(u64, u64, u64)> {
    FIRST_FLAGGED_STAMP.get().copied()
}

/// The start of the stderr line the filter prints once its ports are open
/// and it waits for scans: the launcher, the load test and the tests wait
/// for it.
pub const READY_LINE: &str = "filter: ready";

/// How often the step thread refreshes the status board's percentiles.
const STATUS_WINDOW_NS: u64 = 1_000_000_000;

/// Starts the step thread; it returns the run's summary line, a
/// [`FilterSummary`] as JSON.
pub fn spawn(cfg: StepConfig) -> Result<std::thread::JoinHandle<Result<String>>> {
    std::thread::Builder::new()
        .name("filter-step".into())
        .spawn(move || run(cfg))
        .context("Unable to start the step thread")
}

fn run(cfg: StepConfig) -> Result<String> {
    let mut fifo_priority = cfg.fifo_priority;
    if cfg.wait == WaitMode::Spin
        && fifo_priority.is_some()
        && let Some((runtime, period)) = runtime::rt::rt_throttling()
    {
        // Measured (docs/DESIGN-DECISIONS.md): spinning under SCHED_FIFO with
        // throttling on stalls the thread for tens of ms every second.
        // (The kernel's figures are µs; the line says ms throughout.)
        runtime::log_line!(
            "filter: --wait spin: not using SCHED_FIFO since real-time throttling is on (real-time threads may run {} ms of every {} ms): a spinning FIFO thread would be stalled for {} ms every {} ms; spin at FIFO only on an isolated core with kernel.sched_rt_runtime_us=-1",
            runtime / 1000,
            period / 1000,
            (period - runtime) / 1000,
            period / 1000
        );
        fifo_priority = None;
    }
    let rt = prepare_current_thread(RtRequest {
        core: cfg.core,
        fifo_priority,
        lock_memory: true,
    });
    for refusal in &rt.refusals {
        runtime::log_line!("filter: {refusal}; continuing without it");
    }
    // Judged against what the command line asked for: SCHED_FIFO not used
    // under throttling is refused, not "not asked".
    let pinned = RtGrant::of(cfg.core.is_some(), rt.pinned_core.is_some());
    let sched_fifo = RtGrant::of(cfg.fifo_priority.is_some(), rt.fifo_priority.is_some());
    cfg.board.set_grants(pinned, sched_fifo);
    let mut filter = Filter::new(cfg.grid, &cfg.params, cfg.path, cfg.predict_ahead)?;
    filter.set_ego_motion(cfg.ego);
    filter.set_gap_fill(cfg.gap_fill);
    drop(cfg.params);

    let node = cfg.ipc.node("filter_step")?;
    let scans = cfg.ipc.subscriber::<ScanMsg>(&node)?;
    let scan_listener = cfg.ipc.listener(&node, Topic::Scan)?;
    let publisher = cfg.ipc.publisher::<OccupancyMsg>(&node)?;
    let notifier = cfg.ipc.notifier(&node, Topic::Occupancy)?;

    let board = &cfg.board;
    let deadline = Deadline::new(cfg.budget_ns);
    let mut window = LatencyHistogram::new();
    let mut step_hist = LatencyHistogram::new();
    let mut e2e_hist = LatencyHistogram::new();
    let mut window_end = now_ns() + STATUS_WINDOW_NS;
    let mut held_back: Option<Box<Snapshot>> = None;
    let mut answered = 0u64;
    // When the last scan was received (`--wait hybrid` expects the next
    // one a period later).
    let mut last_received_ns: Option<u64> = None;
    // `--wait hybrid`: the scanner's period as of the last scan (read once
    // per scan, not per warm-up burst: the learned one is a median; the
    // other modes never read it).
    let mut period_ns: Option<u64> = None;
    let mut warm_up_ns = 0u64;
    // Everything the loop itself touches is mapped now, and prefaulted
    // (mlockall's MCL_FUTURE applied to it); what the process maps from here
    // on is other processes' segments, locked page by page as touched.
    if rt.memory_locked
        && let Err(e) = runtime::rt::lock_later_mappings_on_fault()
    {
        runtime::log_line!(
            "filter: Unable to lock later mappings on fault since {e}; a new scan publisher's first scan will wait while its segment is prefaulted"
        );
    }
    runtime::log_line!(
        "{READY_LINE} (wait {:?}, budget {:.1} ms, pinned {pinned}, sched_fifo {sched_fifo})",
        cfg.wait,
        cfg.budget_ns as f64 / 1e6
    );

    'outer: while !cfg.shutdown.requested() {
        // Between two steps: take a waiting snapshot; hand the replaced one
        // back to the monitor (never freed here).
        if let Some(snapshot) = cfg.mailbox.take() {
            match filter.swap_weights(&snapshot) {
                Ok(()) => {
                    board.weights_run_id.store(snapshot.run_id, Relaxed);
                    board.weights_version.store(snapshot.version, Relaxed);
                }
                Err(_) => StatusBoard::add(&board.rejected_snapshots, 1),
            }
            if let Some(stale) = cfg.mailbox.give_back(snapshot) {
                held_back = Some(stale);
            }
        } else if let Some(stale) = held_back.take() {
            held_back = cfg.mailbox.give_back(stale);
        }

        let Some(sample) = scans.receive().context("Unable to receive a scan")? else {
            match cfg.wait {
                WaitMode::Spin => core::hint::spin_loop(),
                // The timeout bounds how late a stop request or a weight
                // snapshot is noticed when no scans come.
                WaitMode::Block => {
                    common::ipc::wait_for_notification(&scan_listener, wake::MAX_SLEEP)
                        .context("Unable to wait for scans")?;
                }
                WaitMode::Hybrid => {
                    match wake::plan(now_ns(), last_received_ns, period_ns, cfg.warm_up_ns) {
                        WaitPlan::WarmUp => {
                            let start = now_ns();
                            filter.warm_up();
                            warm_up_ns += now_ns() - start;
                        }
                        WaitPlan::Sleep(timeout) => {
                            common::ipc::wait_for_notification(&scan_listener, timeout)
                                .context("Unable to wait for scans")?;
                        }
                    }
                }
            }
            continue;
        };
        // The stamps of crate::deadline: received (the step starts) ...
        let received_ns = now_ns();
        last_received_ns = Some(received_ns);
        match filter.step(&sample) {
            Ok(ev) => {
                StatusBoard::add(&board.gaps, ev.gap);
                StatusBoard::add(&board.resets, ev.reset as u64);
                StatusBoard::add(&board.gap_steps, ev.filled);
                if let Some(missed) = ev.gap_reset {
                    StatusBoard::add(&board.gap_resets, 1);
                    crate::gaps::note_first_gap_reset(sample.seq, missed);
                }
                if let Some(jump) = ev.pose_jump {
                    StatusBoard::add(&board.pose_jumps, 1);
                    crate::ego::note_first_pose_jump(sample.seq, jump);
                }
            }
            Err(e) => {
                let reason = e.rejection();
                board.reject(reason);
                let _ = FIRST_SCAN_ERRORS[reason.index()].set(e);
                continue;
            }
        }
        // ... computed (the step ends) ...
        let compute_ns = now_ns() - received_ns;
        let mut out = publisher
            .loan_uninit()
            .context("Unable to loan an occupancy sample")?;
        // SAFETY: the loaned sample is valid for writes of one OccupancyMsg;
        // shared memory is zero-initialised, so the unused tail of the arrays
        // holds old or zero values, never uninitialised bytes. (write_answer
        // takes the written stamp, publish_stamp_ns.)
        let out = unsafe {
            filter.write_answer(&sample, compute_ns, out.payload_mut().as_mut_ptr());
            out.assume_init()
        };
        out.send().context("Unable to send occupancy")?;
        notifier
            .notify()
            .context("Unable to notify occupancy subscribers")?;
        // ... and sent, after send and notify: the deadline is judged here.
        let stamp_ns = sample.stamp_ns;
        let (sent_ns, verdict) = deadline.judge_sent(stamp_ns, received_ns);
        let seq = sample.seq;
        drop(sample);

        window.record_ns(compute_ns);
        step_hist.record_ns(compute_ns);
        match verdict {
            Verdict::OnTime { e2e_ns } => e2e_hist.record_ns(e2e_ns),
            Verdict::Missed { e2e_ns, cause } => {
                e2e_hist.record_ns(e2e_ns);
                board.miss(cause);
            }
            Verdict::StampFlagged => {
                StatusBoard::add(&board.stamps_flagged, 1);
                let _ = FIRST_FLAGGED_STAMP.set((seq, stamp_ns, sent_ns));
            }
        }
        StatusBoard::add(&board.steps, 1);
        answered += 1;
        if cfg.wait == WaitMode::Hybrid {
            period_ns = filter.scan_period_ns();
        }
        if sent_ns >= window_end {
            board.set_step_percentiles(&window.percentiles());
            window.reset();
            window_end = sent_ns + STATUS_WINDOW_NS;
        }
        if cfg.max_steps > 0 && answered >= cfg.max_steps {
            break 'outer;
        }
    }
    let s = board.snapshot();
    let summary = FilterSummary {
        steps: s.steps,
        misses: s.misses,
        misses_late_input: s.misses_late_input,
        misses_slow_step: s.misses_slow_step,
        gaps: s.gaps,
        resets: s.resets,
        gap_steps: s.gap_steps,
        gap_resets: s.gap_resets,
        warm_up_us: warm_up_ns / 1_000,
        bad_scans: s.rejected(),
        rejections: RejectionCounts(s.rejections),
        stamps_flagged: s.stamps_flagged,
        log_lines_dropped: runtime::log::dropped_lines(),
        rejected_snapshots: s.rejected_snapshots,
        weights_version: s.weights_version,
        pinned: s.pinned,
        sched_fifo: s.sched_fifo,
        simd: filter.kernel_path().to_string(),
        step_us: LatencyUs::from(&step_hist.percentiles()),
        e2e_us: LatencyUs::from(&e2e_hist.percentiles()),
    };
    serde_json::to_string(&summary).context("Unable to write the run summary as JSON")
}
