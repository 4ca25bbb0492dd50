//! `deeptrack replay FILE`: publishes a recording's scans on an instance's
//! `scan` topic, as `sim_process` publishes simulated ones, so the filter
//! (and every tool) runs on real data.
//!
//! The file is an MCAP with `sensor_msgs/msg/LaserScan`, a ROS 1 bag or a
//! CARMEN log, detected by content ([`recording::open`]); each scan keeps
//! its own geometry, and REP 117 applies (readings below `range_min` are
//! invalid). Timing: the recording's own (default: scan k at its recorded
//! offset from the first replayed scan), `--rate-hz N`, or `--max`: each
//! scan as soon as the filter answered the previous one, so nothing is
//! dropped however slow the filter is. Published scans are stamped with the
//! monotonic clock when sent (the filter judges their age by it); `seq`
//! counts from 0, each pass of `--loop` is a new episode whose first scan
//! carries the reset flag. A truncated recording plays what is complete
//! and says where it stopped.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use common::ipc::{IpcArgs, IpcConfig, Topic, wait_for_notification};
use common::msg::{OccupancyMsg, SCAN_FLAG_RESET, ScanMsg};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use recording::{ReadEnd, RecordedScan};
use runtime::clock::now_ns;
use runtime::shutdown::Shutdown;

/// The `replay` command line.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The recording: MCAP (ROS 2 LaserScan, cdr), ROS 1 bag or CARMEN log.
    pub file: PathBuf,

    #[command(flatten)]
    pub ipc: IpcArgs,

    /// Publish N scans per second instead of at the recorded timing.
    #[arg(long, conflicts_with = "max")]
    pub rate_hz: Option<f64>,

    /// Publish each scan as soon as the filter answered the previous one
    /// (back-pressure: nothing is dropped).
    #[arg(long)]
    pub max: bool,

    /// Start over at the end, each pass a new episode.
    #[arg(long = "loop")]
    pub repeat: bool,

    /// Skip the scans before this many seconds into the recording.
    #[arg(long, default_value_t = 0.0)]
    pub start: f64,

    /// Stop at this many seconds into the recording.
    #[arg(long)]
    pub end: Option<f64>,

    /// The scan topic to replay (CARMEN: FLASER, RLASER or ROBOTLASER1);
    /// needed when the recording has several.
    #[arg(long)]
    pub topic: Option<String>,

    /// Under --max, seconds to wait for the filter's answer to a scan
    /// before giving up.
    #[arg(long, default_value_t = 5.0)]
    pub answer_timeout: f64,

    /// Where a ROS recording's scanner poses come from (the filter's
    /// ego-motion compensation uses them; CARMEN lines carry their own).
    #[command(flatten)]
    pub poses: recording::cli::PoseArgs,
}

/// What a replay did.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplaySummary {
    /// Scans published, all passes.
    pub scans: u64,
    /// Passes over the recording (more than one with `--loop`).
    pub passes: u64,
    pub seconds: f64,
    /// How the last pass's read ended.
    pub end: ReadEnd,
}

/// When to publish the next scan.
enum Pace {
    /// At the recorded offsets.
    Recorded,
    /// Every `1 / rate` seconds.
    Rate(f64),
    /// When the filter answered the previous scan.
    Max { timeout: Duration },
}

/// The ports a replay uses.
struct Ports {
    scan: Publisher<ipc::Service, ScanMsg, ()>,
    scan_event: Notifier<ipc::Service>,
    /// The filter's answers and their wake-up, for `--max`.
    answers: Option<(
        Subscriber<ipc::Service, OccupancyMsg, ()>,
        Listener<ipc::Service>,
    )>,
}

impl ReplayArgs {
    /// The recording's scans, with their poses from `--odom-topic` or
    /// `--tf-frames` when one is given.
    fn open(&self) -> Result<recording::ScanReader> {
        Ok(recording::open_with_poses(
            &self.file,
            self.topic.as_deref(),
            self.poses.source().as_ref(),
        )?)
    }

    fn pace(&self) -> Result<Pace> {
        if let Some(rate) = self.rate_hz {
            if !(rate.is_finite() && rate > 0.0) {
                bail!("Unable to replay since --rate-hz {rate} is not a positive rate");
            }
            return Ok(Pace::Rate(rate));
        }
        if self.max {
            if !(self.answer_timeout.is_finite() && self.answer_timeout > 0.0) {
                bail!(
                    "Unable to replay since --answer-timeout {} is not a positive duration",
                    self.answer_timeout
                );
            }
            return Ok(Pace::Max {
                timeout: Duration::from_secs_f64(self.answer_timeout),
            });
        }
        Ok(Pace::Recorded)
    }

    fn check_span(&self) -> Result<()> {
        if !(self.start.is_finite() && self.start >= 0.0) {
            bail!(
                "Unable to replay since --start {} is not a time in seconds ≥ 0",
                self.start
            );
        }
        if let Some(end) = self.end
            && !(end.is_finite() && end > self.start)
        {
            bail!(
                "Unable to replay since --end {end} does not come after --start {}",
                self.start
            );
        }
        Ok(())
    }
}

/// `deeptrack replay`: until the recording ends (or, with `--loop`,
/// SIGINT/SIGTERM).
pub fn run(args: ReplayArgs) -> Result<()> {
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    let summary = replay(&args, &|| shutdown.requested())?;
    runtime::log_line!(
        "replay: done scans={} passes={} seconds={:.3} end={}",
        summary.scans,
        summary.passes,
        summary.seconds,
        summary.end
    );
    Ok(())
}

/// Replays `args.file` until it ends or `stop()` returns true.
pub fn replay(args: &ReplayArgs, stop: &dyn Fn() -> bool) -> Result<ReplaySummary> {
    let pace = args.pace()?;
    args.check_span()?;
    // Open once up front, so a bad file fails before any port exists.
    let first = args.open()?;
    let ipc = IpcConfig::from(&args.ipc);
    let node = ipc.node("replay")?;
    let ports = Ports {
        scan: ipc.publisher::<ScanMsg>(&node)?,
        scan_event: ipc.notifier(&node, Topic::Scan)?,
        answers: match pace {
            Pace::Max { .. } => Some((
                ipc.subscriber::<OccupancyMsg>(&node)?,
                ipc.listener(&node, Topic::Occupancy)?,
            )),
            _ => None,
        },
    };
    runtime::log_line!(
        "replay: publishing {} from {} ({}, topic {})",
        ipc.service_path(Topic::Scan),
        args.file.display(),
        first.format().name(),
        first.topic()
    );
    let started = Instant::now();
    let mut reader = first;
    let (mut seq, mut passes) = (0u64, 0u64);
    loop {
        passes += 1;
        let end = play_pass(args, &pace, &ports, &mut reader, passes - 1, &mut seq, stop)?;
        if let ReadEnd::Truncated { .. } = end {
            runtime::log_line!("replay: {}: {end}", args.file.display());
        }
        if reader.unposed() > 0 {
            runtime::log_line!(
                "replay: {} scans had no pose (before or after the odometry, or in a gap of it over {} s): published as not moving",
                reader.unposed(),
                recording::poses::MAX_GAP_NS as f64 / 1e9
            );
        }
        if !args.repeat || stop() {
            return Ok(ReplaySummary {
                scans: seq,
                passes,
                seconds: started.elapsed().as_secs_f64(),
                end,
            });
        }
        reader = args.open()?;
    }
}

/// Plays one pass of the recording as episode `episode`; returns how its
/// read ended.
fn play_pass(
    args: &ReplayArgs,
    pace: &Pace,
    ports: &Ports,
    reader: &mut recording::ScanReader,
    episode: u64,
    seq: &mut u64,
    stop: &dyn Fn() -> bool,
) -> Result<ReadEnd> {
    let mut first_stamp = None;
    let mut pass_start: Option<(Instant, u64)> = None;
    let mut published = 0u64;
    for (index, scan) in reader.by_ref().enumerate() {
        if stop() {
            return Ok(ReadEnd::Complete);
        }
        let scan = scan?;
        let t0 = *first_stamp.get_or_insert(scan.stamp_ns);
        let offset_s = scan.stamp_ns.saturating_sub(t0) as f64 / 1e9;
        if offset_s < args.start {
            continue;
        }
        if args.end.is_some_and(|end| offset_s > end) {
            break;
        }
        let (wall0, stamp0) = *pass_start.get_or_insert((Instant::now(), scan.stamp_ns));
        let due = match pace {
            Pace::Recorded => {
                Some(wall0 + Duration::from_nanos(scan.stamp_ns.saturating_sub(stamp0)))
            }
            Pace::Rate(rate) => Some(wall0 + Duration::from_secs_f64(published as f64 / rate)),
            Pace::Max { .. } => None,
        };
        if let Some(due) = due
            && !wait_until(due, stop)
        {
            return Ok(ReadEnd::Complete);
        }
        let reset = published == 0;
        let receivers = publish(ports, &scan, index as u64, *seq, episode, reset)?;
        if let Pace::Max { timeout } = pace {
            if receivers == 0
                && !await_subscriber(
                    ports,
                    &scan,
                    (index as u64, *seq, episode, reset),
                    *timeout,
                    stop,
                )?
            {
                return Ok(ReadEnd::Complete);
            }
            if !await_answer(ports, *seq, *timeout, stop)? {
                return Ok(ReadEnd::Complete);
            }
        }
        *seq += 1;
        published += 1;
    }
    Ok(reader.end().unwrap_or(ReadEnd::Complete))
}

/// Sleeps until `due` in slices short enough to notice `stop()`; false if
/// it was asked to stop.
fn wait_until(due: Instant, stop: &dyn Fn() -> bool) -> bool {
    const SLICE: Duration = Duration::from_millis(50);
    loop {
        if stop() {
            return false;
        }
        let now = Instant::now();
        if now >= due {
            return true;
        }
        std::thread::sleep((due - now).min(SLICE));
    }
}

/// Sends `scan` (the `index`-th of its file) as `seq` in a loaned sample;
/// returns how many subscribers it reached.
fn publish(
    ports: &Ports,
    scan: &RecordedScan,
    index: u64,
    seq: u64,
    episode: u64,
    reset: bool,
) -> Result<usize> {
    let mut sample =
        common::ipc::loan_zeroed_scan(&ports.scan).context("Unable to loan a scan sample")?;
    let msg = sample.payload_mut();
    scan.to_scan_msg(index, seq, msg)?;
    msg.episode = episode;
    msg.flags = if reset { SCAN_FLAG_RESET } else { 0 };
    msg.stamp_ns = now_ns();
    let receivers = sample.send().context("Unable to send a scan")?;
    ports
        .scan_event
        .notify()
        .context("Unable to notify the scan listeners")?;
    Ok(receivers)
}

/// Under `--max`, a scan nobody received is sent again until a subscriber
/// (the filter) takes it, so the first scans are not lost to a filter still
/// starting; false if asked to stop. There is no event for a subscriber
/// appearing, so this polls, every 20 ms, within `timeout`.
fn await_subscriber(
    ports: &Ports,
    scan: &RecordedScan,
    (index, seq, episode, reset): (u64, u64, u64, bool),
    timeout: Duration,
    stop: &dyn Fn() -> bool,
) -> Result<bool> {
    let deadline = Instant::now() + timeout;
    loop {
        if !wait_until(Instant::now() + Duration::from_millis(20), stop) {
            return Ok(false);
        }
        if publish(ports, scan, index, seq, episode, reset)? > 0 {
            return Ok(true);
        }
        if Instant::now() >= deadline {
            bail!(
                "Unable to replay at --max since no filter subscribed to the scan topic within {:.1} s",
                timeout.as_secs_f64()
            );
        }
    }
}

/// Waits for the filter's answer to scan `seq` (`--max`); false if asked to stop.
fn await_answer(
    ports: &Ports,
    seq: u64,
    timeout: Duration,
    stop: &dyn Fn() -> bool,
) -> Result<bool> {
    let Some((answers, listener)) = &ports.answers else {
        return Ok(true);
    };
    let deadline = Instant::now() + timeout;
    loop {
        while let Some(answer) = answers.receive().context("Unable to receive an answer")? {
            if answer.seq >= seq {
                return Ok(true);
            }
        }
        if stop() {
            return Ok(false);
        }
        let now = Instant::now();
        if now >= deadline {
            bail!(
                "Unable to replay at --max since the filter did not answer scan {seq} within {:.1} s (is filter_process running on this instance?)",
                timeout.as_secs_f64()
            );
        }
        wait_for_notification(listener, (deadline - now).min(Duration::from_millis(100)))
            .context("Unable to wait for the filter's answer")?;
    }
}
