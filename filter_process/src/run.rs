//! The run: the step thread (`step_loop`) and the monitor thread
//! (weight snapshots, status lines, `status` messages).

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use common::geometry::GridSpec;
use common::ipc::IpcConfig;
use common::msg::{Role, RoleState, ScanRejection, StatusMsg, WeightsMsg};
use common::status::StatusPublisher;
use network::model::Params;
use network::snapshot;
use runtime::shutdown::Shutdown;

use crate::cli::Plan;
use crate::filter::Snapshot;
use crate::mailbox::Mailbox;
use crate::status::{self, StatusBoard};
use crate::step_loop;

/// Runs the filter until SIGINT/SIGTERM or `--steps`.
pub fn run(plan: Plan) -> Result<()> {
    let Plan {
        ipc,
        grid,
        params,
        weights_source,
        path,
        ..
    } = plan;
    runtime::log_line!(
        "filter: weights: {weights_source}; kernels: {path}; grid {}x{}",
        grid.width,
        grid.height
    );
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    let board = Arc::new(StatusBoard::default());
    let mailbox = Arc::new(Mailbox::<Snapshot>::default());
    // Before the step thread says it is ready: from then on, a snapshot
    // sent is one this subscriber holds (a publisher that sent before it
    // connected would deliver its history only at its next send).
    let ports = MonitorPorts::open(&ipc)?;

    let step_thread = step_loop::spawn(step_loop::StepConfig {
        ipc: ipc.clone(),
        grid,
        params,
        path,
        predict_ahead: plan.predict_ahead,
        budget_ns: plan.budget_ns,
        wait: plan.wait,
        warm_up_ns: plan.warm_up.as_nanos() as u64,
        core: plan.core,
        fifo_priority: plan.fifo_priority,
        max_steps: plan.steps,
        ego: plan.ego,
        gap_fill: plan.gap_fill,
        board: Arc::clone(&board),
        mailbox: Arc::clone(&mailbox),
        shutdown: shutdown.clone(),
    })?;

    let monitor = monitor(
        ports,
        &grid,
        plan.status_interval,
        &board,
        &mailbox,
        &shutdown,
        &step_thread,
    );
    shutdown.request();
    let summary = step_thread
        .join()
        .map_err(|_| anyhow::anyhow!("Unable to finish since the step thread panicked"))??;
    monitor?;
    runtime::log::result_line(format_args!("{summary}"));
    runtime::log_line!("filter: stopped: {summary}");
    Ok(())
}

/// Logs the first rejected scan of each reason once, with how many of
/// that reason there have been: every kind of bad input is named, not just
/// the first one ever seen.
fn log_first_rejections(
    now: &status::StatusSnapshot,
    logged: &mut [bool; common::msg::SCAN_REJECTION_REASONS],
) {
    for reason in ScanRejection::ALL {
        let i = reason.index();
        if !logged[i]
            && let Some(e) = step_loop::first_scan_error(i)
        {
            logged[i] = true;
            runtime::log_line!(
                "filter: rejected {} scans for {} so far; first: {e}",
                now.rejections[i],
                reason.name()
            );
        }
    }
}

/// The `status` message of a board reading; `waiting` when no scan was
/// answered since the last status.
fn status_msg(now: &status::StatusSnapshot, waiting: bool) -> StatusMsg {
    StatusMsg {
        state: if waiting {
            RoleState::Waiting
        } else {
            RoleState::Running
        } as u32,
        realtime: u32::from(now.realtime()),
        pinned: now.pinned as u32,
        sched_fifo: now.sched_fifo as u32,
        total: now.steps,
        step_p50_ns: (now.p50_us * 1e3) as u64,
        step_p99_ns: (now.p99_us * 1e3) as u64,
        step_max_ns: (now.max_us * 1e3) as u64,
        misses: now.misses,
        misses_late_input: now.misses_late_input,
        misses_slow_step: now.misses_slow_step,
        gaps: now.gaps,
        resets: now.resets,
        gap_steps: now.gap_steps,
        gap_resets: now.gap_resets,
        rejections: now.rejections,
        stamps_flagged: now.stamps_flagged,
        rejected_snapshots: now.rejected_snapshots,
        weights_version: now.weights_version,
        weights_run_id: now.weights_run_id,
        ..StatusMsg::default()
    }
}

/// The monitor thread's ports.
struct MonitorPorts {
    // Kept alive for the ports below.
    _node: iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    weights_sub:
        iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, WeightsMsg, ()>,
    weights_listener: iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>,
    status_publisher: StatusPublisher,
}

impl MonitorPorts {
    fn open(ipc: &IpcConfig) -> Result<Self> {
        let node = ipc.node("filter_monitor")?;
        let weights_sub = ipc.subscriber::<WeightsMsg>(&node)?;
        let weights_listener = ipc.listener(&node, common::ipc::Topic::Weights)?;
        let status_publisher = StatusPublisher::open(ipc, &node, Role::Filter)?;
        Ok(Self {
            _node: node,
            weights_sub,
            weights_listener,
            status_publisher,
        })
    }
}

/// The main thread's work: weight snapshots, status lines and `status` messages.
fn monitor(
    ports: MonitorPorts,
    grid: &GridSpec,
    status_interval: Duration,
    board: &StatusBoard,
    mailbox: &Mailbox<Snapshot>,
    shutdown: &Shutdown,
    step_thread: &std::thread::JoinHandle<Result<String>>,
) -> Result<()> {
    let MonitorPorts {
        _node,
        weights_sub,
        weights_listener,
        mut status_publisher,
    } = ports;
    let mut next_status = Instant::now() + status_interval;
    let mut previous = board.snapshot();
    let mut previous_at = Instant::now();
    let mut spare: Option<Box<Snapshot>> = None;
    // (trainer run id, version) of the last snapshot handled: versions
    // restart with every trainer run, so the pair names a snapshot.
    let mut last_seen = (0u64, 0u64);
    let mut reasons_logged = [false; common::msg::SCAN_REJECTION_REASONS];
    let mut pose_jumps_logged = 0u64;
    let mut gap_resets_logged = 0u64;
    let mut flagged_stamp_logged = false;
    while !shutdown.requested() && !step_thread.is_finished() {
        // Free (or keep for reuse) snapshots the step thread is done with.
        if let Some(back) = mailbox.reclaim() {
            spare = Some(back);
        }
        while let Some(sample) = weights_sub.receive().context("Unable to receive weights")? {
            if (sample.run_id, sample.version) == last_seen {
                continue; // the history sample we already handled
            }
            last_seen = (sample.run_id, sample.version);
            let mut slot = spare.take().unwrap_or_else(|| {
                Box::new(Snapshot {
                    params: Params::zeros(grid),
                    version: 0,
                    run_id: 0,
                })
            });
            match snapshot::read_snapshot(&sample, grid, &mut slot.params) {
                Ok(_) => {
                    slot.version = sample.version;
                    slot.run_id = sample.run_id;
                    if let Some(stale) = mailbox.post(slot) {
                        spare = Some(stale);
                    }
                }
                Err(e) => {
                    StatusBoard::add(&board.rejected_snapshots, 1);
                    runtime::log_line!(
                        "filter: rejected weights snapshot: {e}; keeping weights v{}",
                        board.snapshot().weights_version
                    );
                    spare = Some(slot);
                }
            }
        }
        if Instant::now() >= next_status {
            let now = board.snapshot();
            runtime::log_line!(
                "{}",
                now.line(&previous, previous_at.elapsed().as_secs_f64())
            );
            log_first_rejections(&now, &mut reasons_logged);
            crate::ego::log_pose_jumps(
                board.pose_jumps.load(std::sync::atomic::Ordering::Relaxed),
                &mut pose_jumps_logged,
            );
            crate::gaps::log_gap_resets(
                board.gap_resets.load(std::sync::atomic::Ordering::Relaxed),
                &mut gap_resets_logged,
            );
            if !flagged_stamp_logged
                && let Some((seq, stamp, at)) = step_loop::first_flagged_stamp()
            {
                flagged_stamp_logged = true;
                runtime::log_line!(
                    "filter: scan seq {seq} has stamp {stamp} ns, outside [now - {} s, now + {} ms] of this host's CLOCK_MONOTONIC (now {at} ns): answered, but its age cannot be judged; counted as stamps flagged",
                    crate::deadline::STAMP_PAST_WINDOW_NS / 1_000_000_000,
                    crate::deadline::STAMP_FUTURE_SLACK_NS / 1_000_000
                );
            }
            previous = now;
            previous_at = Instant::now();
            next_status += status_interval;
        }
        if status_publisher.due() {
            let now = board.snapshot();
            let waiting = now.steps == status_publisher.last_total();
            if let Err(e) = status_publisher.publish(status_msg(&now, waiting)) {
                runtime::log_line!("filter: {e}");
            }
        }
        common::ipc::wait_for_notification(&weights_listener, Duration::from_millis(50))
            .context("Unable to wait for weights")?;
    }
    let last = StatusMsg {
        state: RoleState::Stopping as u32,
        ..status_msg(&board.snapshot(), false)
    };
    if let Err(e) = status_publisher.publish(last) {
        runtime::log_line!("filter: {e}");
    }
    Ok(())
}
