//! `deeptrack record --out FILE.mcap`: records an instance's topics to an
//! MCAP file in the standard ROS 2 encodings, so that Foxglove, the ROS 2
//! tools and Python's `mcap-ros2-support` open it, and `deeptrack replay`
//! plays its scans back. The mirror image of [`crate::replay`].
//!
//! # Channels
//!
//! Every channel is CDR with a `ros2msg` schema (profile `ros2`,
//! [`recording::mcap`]); `--topics` chooses which pipeline topics are
//! recorded (default: all):
//!
//! | topic | channel | type |
//! |---|---|---|
//! | `scan` | `/scan` | `sensor_msgs/msg/LaserScan`, ranges bit for bit |
//! | `scan` | `/odom` | `nav_msgs/msg/Odometry`: a posed scan's pose (frame `odom`, child `--frame-id`, at the scan's stamp; `replay --odom-topic /odom` gives it back) |
//! | `occupancy` | `/occupancy` | `nav_msgs/msg/OccupancyGrid` (percent, the frame [`recording::ros2`] documents) |
//! | `occupancy` | `/deeptrack/occupancy` | `deeptrack_msgs/msg/Occupancy` (the same answer as `f32`, with seq, ids, timing, forecast) |
//! | `truth` | `/deeptrack/truth` | `deeptrack_msgs/msg/Truth` |
//! | `weights` | `/deeptrack/weights` | `deeptrack_msgs/msg/WeightsVersion` (run id, version, loss, checksum; not the tensors) |
//! | `status` | `/deeptrack/status` | `deeptrack_msgs/msg/Status` |
//!
//! `header.frame_id` is `--frame-id` (default `laser`) on scans, grids and
//! truth. Times are the pipeline's clock, `CLOCK_MONOTONIC` nanoseconds: a
//! message is logged (and published) at its own stamp — a scan's and its
//! truth's `stamp_ns`, an answer's `publish_stamp_ns`, a status's
//! `stamp_ns` — so that replaying at the recorded timing reproduces the
//! live timing; a weights snapshot carries no stamp and is logged when
//! received.
//!
//! # Not disturbing the pipeline
//!
//! The recorder is one more plain subscriber per topic (each topic's QoS
//! allows several, [`common::ipc`]; when a topic already has all the
//! subscribers it allows, recording refuses to start, naming it). A slow
//! recorder loses its own oldest samples, never blocks a publisher. It
//! wakes on a WaitSet of event listeners: the first recorded topic of
//! scan, truth and occupancy (they travel in step, one message each per
//! scan) and weights; everything else is drained at each wake-up and at
//! least every [`WAKE_BOUND`]. So when scans are recorded the filter's step
//! thread notifies no extra listener: its answers are drained on the next
//! scan.
//!
//! # Ending
//!
//! After `--seconds`, SIGINT or SIGTERM the subscribers are drained once
//! more and the file finished (last chunk, summary, footer); one line says
//! the messages per channel, the bytes and the path. Chunks are written
//! whole when full and at least every `--flush-every` seconds, so a
//! recorder killed with `kill -9` leaves a file that reads (through
//! [`recording::open`], which reports the truncation) up to its last
//! flushed chunk.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use common::ipc::{IpcArgs, IpcConfig, IpcError, PublisherWatch, Topic, TopicPayload};
use common::msg::{OccupancyMsg, ScanMsg, StatusMsg, TruthMsg, WeightsMsg};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::*;
use recording::RecordedScan;
use recording::mcap::{McapWriter, WriterOptions};
use recording::ros2::{
    CdrMessage, Header, Occupancy, OccupancyGrid, Odometry, Status, Time, Truth, WeightsVersion,
};
use runtime::clock::now_ns;
use runtime::shutdown::Shutdown;

/// Printed once every subscriber exists: what a scanner started after it
/// waits for, so that no message is published before the recorder listens.
pub const READY_LINE: &str = "record: recording";

/// `sensor_msgs/msg/LaserScan`, the `scan` topic.
pub const SCAN_CHANNEL: &str = "/scan";
/// `nav_msgs/msg/Odometry`, the poses of the `scan` topic's posed scans.
pub const ODOM_CHANNEL: &str = "/odom";
/// `nav_msgs/msg/OccupancyGrid`, the `occupancy` topic in percent.
pub const OCCUPANCY_GRID_CHANNEL: &str = "/occupancy";
/// `deeptrack_msgs/msg/Occupancy`, the `occupancy` topic at full precision.
pub const OCCUPANCY_CHANNEL: &str = "/deeptrack/occupancy";
/// `deeptrack_msgs/msg/Truth`, the `truth` topic.
pub const TRUTH_CHANNEL: &str = "/deeptrack/truth";
/// `deeptrack_msgs/msg/WeightsVersion`, the `weights` topic.
pub const WEIGHTS_CHANNEL: &str = "/deeptrack/weights";
/// `deeptrack_msgs/msg/Status`, the `status` topic.
pub const STATUS_CHANNEL: &str = "/deeptrack/status";

/// The longest the recorder sleeps between two drains of its subscribers:
/// short against the smallest subscriber buffer it drains without a
/// listener (status: 16 samples, one a second per role).
pub const WAKE_BOUND: Duration = Duration::from_millis(100);

/// The channels a topic is recorded on, in the order they are written.
pub fn channels(topic: Topic) -> &'static [&'static str] {
    match topic {
        Topic::Scan => &[SCAN_CHANNEL, ODOM_CHANNEL],
        Topic::Occupancy => &[OCCUPANCY_GRID_CHANNEL, OCCUPANCY_CHANNEL],
        Topic::Truth => &[TRUTH_CHANNEL],
        Topic::Weights => &[WEIGHTS_CHANNEL],
        Topic::Status => &[STATUS_CHANNEL],
    }
}

/// The `record` command line.
///
/// A recorder killed with `kill -9` leaves a file readable up to its last
/// flushed chunk (`deeptrack replay` reads it and says where it stops).
#[derive(Debug, Clone, clap::Args)]
#[command(
    after_help = "A recording cut short (kill -9, power loss) is readable up to its last flushed chunk: at most --flush-every seconds are lost."
)]
pub struct RecordArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,

    /// The MCAP file to write (replaced if it exists).
    #[arg(long)]
    pub out: PathBuf,

    /// The topics to record, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "scan,truth,occupancy,weights,status"
    )]
    pub topics: Vec<Topic>,

    /// Stop after this many seconds (default: at SIGINT/SIGTERM).
    #[arg(long, allow_negative_numbers = true)]
    pub seconds: Option<f64>,

    /// Write the open chunk at least every this many seconds, so that a
    /// killed recorder loses at most that much (0: only full chunks).
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub flush_every: f64,

    /// `header.frame_id` of scans, grids and truth.
    #[arg(long, default_value = "laser")]
    pub frame_id: String,
}

/// What a recording holds.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSummary {
    /// Messages written, per channel, in [`channels`] order of the recorded topics.
    pub messages: Vec<(&'static str, u64)>,
    /// Messages that could not be converted (a geometry no consumer can use).
    pub skipped: u64,
    /// The finished file's size.
    pub bytes: u64,
    pub seconds: f64,
}

impl std::fmt::Display for RecordSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (channel, n) in &self.messages {
            write!(f, "{channel}={n} ")?;
        }
        write!(
            f,
            "skipped={} bytes={} seconds={:.3}",
            self.skipped, self.bytes, self.seconds
        )
    }
}

impl RecordArgs {
    /// The recorded topics, each once, in [`Topic::ALL`] order.
    fn topic_set(&self) -> Vec<Topic> {
        Topic::ALL
            .into_iter()
            .filter(|t| self.topics.contains(t))
            .collect()
    }

    fn validate(&self) -> Result<()> {
        if let Some(s) = self.seconds
            && !(s.is_finite() && s > 0.0)
        {
            bail!("Unable to record for --seconds {s} since it is not a positive duration");
        }
        if !(self.flush_every.is_finite() && self.flush_every >= 0.0) {
            bail!(
                "Unable to flush every --flush-every {} seconds since it is not a duration ≥ 0",
                self.flush_every
            );
        }
        Ok(())
    }
}

/// The subscribers of the recorded topics.
struct Ports {
    scan: Option<Subscriber<ipc::Service, ScanMsg, ()>>,
    truth: Option<Subscriber<ipc::Service, TruthMsg, ()>>,
    occupancy: Option<Subscriber<ipc::Service, OccupancyMsg, ()>>,
    weights: Option<Subscriber<ipc::Service, WeightsMsg, ()>>,
    status: Option<Subscriber<ipc::Service, StatusMsg, ()>>,
    /// The event listeners the recorder wakes on (module docs).
    listeners: Vec<Listener<ipc::Service>>,
}

/// A subscriber to `T`'s topic if it is recorded; a topic that has all
/// the subscribers its QoS allows is refused in one line naming it (the
/// count is checked before asking iceoryx2, which would also log).
fn subscribe<T: TopicPayload>(
    ipc: &IpcConfig,
    node: &Node<ipc::Service>,
    topics: &[Topic],
) -> Result<Option<Subscriber<ipc::Service, T, ()>>> {
    if !topics.contains(&T::TOPIC) {
        return Ok(None);
    }
    let full = || {
        anyhow::anyhow!(
            "Unable to record --topics {} since {} already has the {} subscribers its QoS allows: stop a reader, or leave {} out of --topics",
            T::TOPIC,
            ipc.service_path(T::TOPIC),
            T::QOS.max_subscribers,
            T::TOPIC
        )
    };
    node.try_cleanup_dead_nodes();
    let service = ipc.open::<T>(node)?;
    if service.dynamic_config().number_of_subscribers() >= service.static_config().max_subscribers()
    {
        return Err(full());
    }
    match ipc.subscriber::<T>(node) {
        Ok(s) => Ok(Some(s)),
        Err(IpcError::Subscriber {
            source: SubscriberCreateError::ExceedsMaxSupportedSubscribers,
            ..
        }) => Err(full()),
        Err(e) => Err(e.into()),
    }
}

impl Ports {
    fn open(ipc: &IpcConfig, node: &Node<ipc::Service>, topics: &[Topic]) -> Result<Self> {
        let lead = [Topic::Scan, Topic::Truth, Topic::Occupancy]
            .into_iter()
            .find(|t| topics.contains(t));
        let wake: Vec<Topic> = lead
            .into_iter()
            .chain(topics.contains(&Topic::Weights).then_some(Topic::Weights))
            .collect();
        Ok(Self {
            scan: subscribe(ipc, node, topics)?,
            truth: subscribe(ipc, node, topics)?,
            occupancy: subscribe(ipc, node, topics)?,
            weights: subscribe(ipc, node, topics)?,
            status: subscribe(ipc, node, topics)?,
            listeners: wake
                .into_iter()
                .map(|t| ipc.listener(node, t))
                .collect::<Result<_, _>>()?,
        })
    }
}

/// The file being written and what went into it.
struct Recorder {
    writer: McapWriter,
    frame_id: String,
    counts: Vec<(&'static str, u64)>,
    skipped: u64,
    /// Something was written since the last flush.
    dirty: bool,
}

impl Recorder {
    fn write<M: CdrMessage>(&mut self, channel: &'static str, time_ns: u64, msg: &M) -> Result<()> {
        self.writer.write(channel, time_ns, time_ns, msg)?;
        self.counted(channel);
        Ok(())
    }

    fn counted(&mut self, channel: &'static str) {
        if let Some((_, n)) = self.counts.iter_mut().find(|(c, _)| *c == channel) {
            *n += 1;
        }
        self.dirty = true;
    }

    /// Counts a message whose geometry no consumer can use; says so once.
    fn skip(&mut self, topic: Topic, why: impl std::fmt::Display) {
        if self.skipped == 0 {
            runtime::log_line!(
                "record: skipping a message on {topic} since {why} (counted as skipped)"
            );
        }
        self.skipped += 1;
    }

    fn scan(&mut self, msg: &ScanMsg) -> Result<()> {
        let scan = RecordedScan::from_scan_msg(msg, &self.frame_id);
        self.writer.write_scan(SCAN_CHANNEL, &scan)?;
        self.counted(SCAN_CHANNEL);
        if let Some((x, y, yaw)) = msg.pose.get() {
            let header = Header {
                stamp: Time::from_ns(msg.stamp_ns),
                frame_id: "odom".to_owned(),
            };
            let odometry = Odometry::planar(header, &self.frame_id, x, y, yaw);
            self.write(ODOM_CHANNEL, msg.stamp_ns, &odometry)?;
        }
        Ok(())
    }

    fn occupancy(&mut self, msg: &OccupancyMsg) -> Result<()> {
        let converted = OccupancyGrid::from_occupancy(msg, &self.frame_id)
            .and_then(|grid| Ok((grid, Occupancy::from_msg(msg, &self.frame_id)?)));
        match converted {
            Ok((grid, full)) => {
                self.write(OCCUPANCY_GRID_CHANNEL, msg.publish_stamp_ns, &grid)?;
                self.write(OCCUPANCY_CHANNEL, msg.publish_stamp_ns, &full)
            }
            Err(e) => {
                self.skip(Topic::Occupancy, e);
                Ok(())
            }
        }
    }

    fn truth(&mut self, msg: &TruthMsg) -> Result<()> {
        match Truth::from_msg(msg, &self.frame_id) {
            Ok(truth) => self.write(TRUTH_CHANNEL, msg.stamp_ns, &truth),
            Err(e) => {
                self.skip(Topic::Truth, e);
                Ok(())
            }
        }
    }

    fn weights(&mut self, msg: &WeightsMsg) -> Result<()> {
        let received = now_ns();
        self.write(
            WEIGHTS_CHANNEL,
            received,
            &WeightsVersion::from_msg(msg, received),
        )
    }

    fn status(&mut self, msg: &StatusMsg) -> Result<()> {
        self.write(STATUS_CHANNEL, msg.stamp_ns, &Status::from_msg(msg))
    }

    /// Writes every sample waiting on the subscribers; whether there was any scan.
    fn drain(&mut self, ports: &Ports) -> Result<bool> {
        let mut any_scan = false;
        if let Some(s) = &ports.scan {
            while let Some(m) = s.receive().context("Unable to receive a scan")? {
                self.scan(&m)?;
                any_scan = true;
            }
        }
        if let Some(s) = &ports.truth {
            while let Some(m) = s.receive().context("Unable to receive truth")? {
                self.truth(&m)?;
            }
        }
        if let Some(s) = &ports.occupancy {
            while let Some(m) = s.receive().context("Unable to receive occupancy")? {
                self.occupancy(&m)?;
            }
        }
        if let Some(s) = &ports.weights {
            while let Some(m) = s.receive().context("Unable to receive weights")? {
                self.weights(&m)?;
            }
        }
        if let Some(s) = &ports.status {
            while let Some(m) = s.receive().context("Unable to receive a status")? {
                self.status(&m)?;
            }
        }
        Ok(any_scan)
    }
}

/// `deeptrack record`: until `--seconds` or SIGINT/SIGTERM.
pub fn run(args: RecordArgs) -> Result<()> {
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    let summary = record(&args, &|| shutdown.requested())?;
    runtime::log_line!("record: done {summary} path={}", args.out.display());
    Ok(())
}

/// Records until `--seconds` have passed or `stop()` returns true, then
/// finishes the file.
pub fn record(args: &RecordArgs, stop: &dyn Fn() -> bool) -> Result<RecordSummary> {
    args.validate()?;
    let topics = args.topic_set();
    let ipc = IpcConfig::from(&args.ipc);
    let node = ipc.node("record")?;
    // Ports before the file: a topic that refuses a subscriber leaves no file.
    let ports = Ports::open(&ipc, &node, &topics)?;
    let writer = McapWriter::create(&args.out, &WriterOptions::default())?;
    let mut recorder = Recorder {
        writer,
        frame_id: args.frame_id.clone(),
        counts: topics
            .iter()
            .flat_map(|t| channels(*t).iter().map(|c| (*c, 0)))
            .collect(),
        skipped: 0,
        dirty: false,
    };
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .context("Unable to create the recorder's WaitSet")?;
    let _guards = ports
        .listeners
        .iter()
        .map(|l| waitset.attach_notification(l))
        .collect::<Result<Vec<_>, _>>()
        .context("Unable to attach the topics' listeners to the WaitSet")?;
    let mut scan_watch = topics
        .contains(&Topic::Scan)
        .then(|| PublisherWatch::<ScanMsg>::new(&ipc));
    let mut any_scan = false;
    runtime::log_line!(
        "{READY_LINE} {} of deeptrack/{} to {}",
        topics
            .iter()
            .map(|t| t.name())
            .collect::<Vec<_>>()
            .join(","),
        ipc.instance,
        args.out.display()
    );
    let started = Instant::now();
    let end = args.seconds.map(|s| started + Duration::from_secs_f64(s));
    let flush_every = (args.flush_every > 0.0).then(|| Duration::from_secs_f64(args.flush_every));
    let mut next_flush = flush_every.map(|f| started + f);
    loop {
        any_scan |= recorder.drain(&ports)?;
        let now = Instant::now();
        if stop() || end.is_some_and(|e| now >= e) {
            break;
        }
        if let (Some(every), Some(due)) = (flush_every, next_flush)
            && now >= due
        {
            if recorder.dirty {
                recorder.writer.flush()?;
                recorder.dirty = false;
            }
            next_flush = Some(now + every);
        }
        if let Some(watch) = &mut scan_watch {
            watch.check(&node, any_scan)?;
        }
        let timeout = [end, next_flush]
            .into_iter()
            .flatten()
            .map(|t| t.saturating_duration_since(now))
            .fold(WAKE_BOUND, Duration::min);
        wait(&waitset, &ports, timeout)?;
    }
    // Whatever was sent before the stop is in the subscribers' queues.
    recorder.drain(&ports)?;
    let Recorder {
        writer,
        counts,
        skipped,
        ..
    } = recorder;
    writer.finish()?;
    Ok(RecordSummary {
        messages: counts,
        skipped,
        bytes: file_len(&args.out)?,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Sleeps until a listener fires or `timeout` passes (a signal interrupts
/// it too), then consumes the listeners' events so the next wait blocks.
fn wait(waitset: &WaitSet<ipc::Service>, ports: &Ports, timeout: Duration) -> Result<()> {
    if ports.listeners.is_empty() {
        std::thread::sleep(timeout);
        return Ok(());
    }
    waitset
        .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
        .context("Unable to wait for the topics' events")?;
    for listener in &ports.listeners {
        listener
            .try_wait(|_| {})
            .context("Unable to consume the topics' events")?;
    }
    Ok(())
}

fn file_len(path: &Path) -> Result<u64> {
    Ok(std::fs::metadata(path)
        .with_context(|| {
            format!(
                "Unable to read the size of the recording {}",
                path.display()
            )
        })?
        .len())
}
