//! The bridge's two directions, each on its own thread with its own
//! iceoryx2 node (ports are not shared between threads):
//!
//! * **in** (the main thread): DDS LaserScan → [`ScanMsg`] on the
//!   instance's `scan` topic. Each sample is decoded by
//!   [`recording::ros2`]'s bounds-checked CDR reader and checked as the
//!   filter would check it ([`ScanGeometry::validate`]); a sample that fails
//!   is counted by reason and logged (the first of each reason and then at
//!   every power of two), never published. A scan's `stamp_ns` is the
//!   monotonic clock at arrival (what the filter judges age by); its ROS
//!   stamp and frame are kept in a small map by `seq`, so the answer carries
//!   the scan's own. Odometry samples fill a short track whose pose at the
//!   scan's stamp ([`PoseTrack::pose_at`], the rule `deeptrack replay`
//!   uses: interpolated, held for [`recording::poses::HOLD_NS`] past the
//!   newest sample) becomes [`ScanMsg::pose`]; none (no odometry yet, or
//!   too old) is an invalid pose, so the filter treats the scanner as still.
//!   The first scan, and a scan stamped before the previous one (a bag
//!   played again from its start), carry the reset flag.
//!   DDS participants appearing and disappearing are logged and counted.
//! * **out**: the filter's [`OccupancyMsg`] → `nav_msgs/OccupancyGrid`
//!   (and the probabilities, [`crate::probabilities`]) with the answered
//!   scan's ROS stamp and frame. An answer to a scan the bridge did not
//!   send (another scanner on the instance, or one evicted from the map) is
//!   counted and not published: its stamp and frame are unknown.
//!
//! Both directions wait with a bound (100 ms) and check the stop flag
//! (SIGINT/SIGTERM, `--seconds`) at every wake-up. At the end one JSON
//! summary ([`Summary`]) goes to stdout and the log.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use common::ipc::{IpcArgs, IpcConfig, Topic, wait_for_notification};
use common::msg::{OccupancyMsg, SCAN_FLAG_RESET, ScanMsg};
use common::scan::ScanGeometry;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use recording::poses::PoseTrack;
use recording::ros2::{CdrMessage, LaserScan, OccupancyGrid, Odometry, Time};
use recording::{LaserScanError, Pose2, RecordedScan};
use runtime::clock::now_ns;
use runtime::latency::{LatencyHistogram, Percentiles};
use runtime::shutdown::Shutdown;
use rustdds::mio1::{Events, Interest, Poll, Token};
use rustdds::no_key::{DataReader, DataWriter};
use rustdds::{DomainParticipant, DomainParticipantStatusEvent, StatusEvented, TopicKind};
use serde::Serialize;

use crate::dds::{self, InputQos, RawAdapter, RawCdr};
use crate::probabilities::Float32MultiArray;

/// The `deeptrack-ros2` command line.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "deeptrack-ros2",
    version,
    about = "ROS 2 bridge: sensor_msgs/LaserScan in, nav_msgs/OccupancyGrid out, over DDS (no ROS installation needed)"
)]
pub struct Ros2Args {
    #[command(flatten)]
    pub ipc: IpcArgs,

    /// ROS 2 LaserScan topic to subscribe (the DDS topic is rt/scan for /scan).
    #[arg(long, default_value = "/scan")]
    pub scan_topic: String,

    /// ROS 2 nav_msgs/Odometry topic whose pose goes with each scan (the
    /// base's pose, taken as the scanner's). Without it scans carry no pose.
    #[arg(long)]
    pub odom_topic: Option<String>,

    /// ROS 2 topic of the nav_msgs/OccupancyGrid answers.
    #[arg(long, default_value = "/deeptrack/occupancy")]
    pub grid_topic: String,

    /// ROS 2 topic of the exact probabilities (std_msgs/Float32MultiArray, the grid's cell
    /// order); none by default.
    #[arg(long)]
    pub probabilities_topic: Option<String>,

    /// Subscribe scans and odometry reliably (default: best effort, ROS 2's sensor-data QoS).
    #[arg(long)]
    pub reliable: bool,

    /// DDS domain (ROS_DOMAIN_ID), 0..=232.
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    pub domain_id: u16,

    /// The node's name in its log lines (`ros2 node list` does not list the bridge: it
    /// publishes no ROS graph information, only the topics).
    #[arg(long, default_value = "deeptrack")]
    pub node_name: String,

    /// Use the loopback interface only: no multicast, peers on 127.0.0.1 (ROS_LOCALHOST_ONLY=1
    /// sets it too).
    #[arg(long, env = "ROS_LOCALHOST_ONLY")]
    pub localhost_only: bool,

    /// Stop after this many seconds (default: at SIGINT/SIGTERM).
    #[arg(long)]
    pub seconds: Option<f64>,

    /// Seconds between status lines on stderr (0: none).
    #[arg(long, default_value_t = 5.0)]
    pub status_interval: f64,
}

/// Printed once every DDS and iceoryx2 port exists.
pub const READY_LINE: &str = "ros2: ready";

/// Scans whose answer is awaited, at most: 1.6 s at 40 Hz, far beyond any
/// answer the filter still sends.
const PENDING_SCANS: usize = 64;
/// Odometry samples kept: 2.5 s at 100 Hz, beyond [`recording::poses::HOLD_NS`].
const ODOMETRY_SAMPLES: usize = 256;
/// Every wait's bound: how late a stop is noticed.
const WAKE_BOUND: Duration = Duration::from_millis(100);

const SCAN_TOKEN: Token = Token(0);
const ODOM_TOKEN: Token = Token(1);
const PEERS_TOKEN: Token = Token(2);

/// What the bridge did, as its summary JSON reports it. Counters are
/// totals; latencies are microseconds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    /// LaserScan samples taken from DDS (malformed ones included).
    pub scans_received: u64,
    /// Scans published on the instance.
    pub scans_published: u64,
    /// Samples not published, by reason: `cdr` (not a LaserScan's bytes:
    /// wrong lengths, truncated, wrong byte order), `intensity_count`,
    /// `angle_span`, `stamp`, and the filter's own reasons
    /// (`beam_count`, `angle_min`, `angle_increment`, `arc_too_wide`, `range_limits`).
    pub malformed: BTreeMap<&'static str, u64>,
    /// Samples RustDDS could not hand over (an unsupported encoding).
    pub dds_read_errors: u64,
    pub odometry_received: u64,
    /// Odometry samples that failed to decode or had a bad stamp.
    pub odometry_malformed: u64,
    /// Scans published without a pose although `--odom-topic` was given.
    pub scans_unposed: u64,
    /// Answers taken from the instance's occupancy topic.
    pub answers_received: u64,
    /// Answers to no scan the bridge is waiting on (see the module docs).
    pub answers_unmatched: u64,
    /// Answers whose geometry no grid can show.
    pub answers_unusable: u64,
    pub grids_sent: u64,
    pub probabilities_sent: u64,
    /// Failed sends (iceoryx2 or DDS); each is logged.
    pub send_errors: u64,
    /// DDS participants discovered and lost.
    pub peers_appeared: u64,
    pub peers_lost: u64,
    /// LaserScan arrival → OccupancyGrid written (filter included).
    pub scan_to_grid_us: LatencySummary,
    /// The bridge's own share: arrival → scan written, just before it is
    /// sent (decode, checks, conversion) …
    pub scan_in_us: LatencySummary,
    /// … and answer received → grid written.
    pub grid_out_us: LatencySummary,
}

/// Percentiles of one latency, microseconds.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct LatencySummary {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub count: u64,
}

impl From<Percentiles> for LatencySummary {
    fn from(p: Percentiles) -> Self {
        Self {
            p50: p.p50,
            p99: p.p99,
            p999: p.p999,
            max: p.max,
            count: p.count,
        }
    }
}

/// A scan sent and not yet answered.
#[derive(Debug, Clone)]
struct Pending {
    seq: u64,
    /// The `stamp_ns` it was published with.
    stamp_ns: u64,
    ros_stamp: Time,
    frame_id: String,
    arrival_ns: u64,
}

/// What both directions share.
#[derive(Default)]
struct State {
    summary: Summary,
    pending: VecDeque<Pending>,
    scan_to_grid: LatencyHistogram,
    scan_in: LatencyHistogram,
    grid_out: LatencyHistogram,
}

type Shared = Arc<Mutex<State>>;

fn lock(shared: &Shared) -> std::sync::MutexGuard<'_, State> {
    // A panic elsewhere leaves counters that are still counters.
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Counts a malformed sample under `reason`, logging the first of each
/// reason and then every power of two.
fn count_malformed(shared: &Shared, reason: &'static str, why: &dyn std::fmt::Display) {
    let n = {
        let mut state = lock(shared);
        let n = state.summary.malformed.entry(reason).or_default();
        *n += 1;
        *n
    };
    if n.is_power_of_two() {
        runtime::log_line!("ros2: malformed LaserScan ({reason}, {n} so far): {why}");
    }
}

/// Why a LaserScan sample is not a scan: its counter's name and the error.
fn check_scan(bytes: &[u8]) -> Result<RecordedScan, (&'static str, String)> {
    let scan = LaserScan::decode(bytes).map_err(|e| ("cdr", e.to_string()))?;
    let recorded = RecordedScan::from_laser_scan(&scan).map_err(|e| {
        let reason = match e {
            LaserScanError::IntensityCount { .. } => "intensity_count",
            LaserScanError::AngleSpan { .. } => "angle_span",
            LaserScanError::Stamp { .. } => "stamp",
        };
        (reason, e.to_string())
    })?;
    let g = &recorded.geometry;
    ScanGeometry {
        beam_count: g.beam_count,
        angle_min: g.angle_min,
        angle_increment: g.angle_increment,
        range_min: g.range_min,
        range_max: g.range_max,
    }
    .validate()
    .map_err(|e| (e.rejection().name(), e.to_string()))?;
    Ok(recorded)
}

/// The DDS side of the in direction.
struct Inputs {
    scans: DataReader<RawCdr, RawAdapter>,
    odometry: Option<DataReader<RawCdr, RawAdapter>>,
    peers: rustdds::DomainParticipantStatusListener,
}

/// The iceoryx2 side of the in direction.
struct ScanPorts {
    scan: Publisher<ipc::Service, ScanMsg, ()>,
    event: Notifier<ipc::Service>,
}

/// Odometry kept for the scans' poses: `(stamp ns, pose)`, oldest first.
#[derive(Default)]
struct OdometryTrack {
    samples: VecDeque<(u64, Pose2)>,
}

impl OdometryTrack {
    /// Adds a sample; one stamped before the newest (a bag replayed from
    /// its start) starts the track over.
    fn push(&mut self, stamp_ns: u64, pose: Pose2) {
        if self.samples.back().is_some_and(|(t, _)| stamp_ns < *t) {
            self.samples.clear();
        }
        if self.samples.len() == ODOMETRY_SAMPLES {
            self.samples.pop_front();
        }
        self.samples.push_back((stamp_ns, pose));
    }

    fn pose_at(&self, stamp_ns: u64) -> Option<Pose2> {
        PoseTrack::new(self.samples.iter().copied().collect()).pose_at(stamp_ns)
    }
}

fn ros_topic(flag: &str, name: &str) -> Result<String> {
    dds::dds_topic_name(name).with_context(|| format!("Unable to use {flag} {name}"))
}

/// Checks the flags that need more than clap's parsing.
fn validate(args: &Ros2Args) -> Result<()> {
    if args.domain_id > 232 {
        bail!(
            "Unable to use --domain-id {} since ROS 2 domains are 0..=232",
            args.domain_id
        );
    }
    if let Some(s) = args.seconds
        && !(s.is_finite() && s > 0.0)
    {
        bail!("Unable to run for --seconds {s} since it is not a positive duration");
    }
    if !(args.status_interval.is_finite() && args.status_interval >= 0.0) {
        bail!(
            "Unable to use --status-interval {} since it is not a duration ≥ 0",
            args.status_interval
        );
    }
    let name_ok = args
        .node_name
        .chars()
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && args
            .node_name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_');
    if !name_ok {
        bail!(
            "Unable to use --node-name {:?} since ROS 2 node names are letters, digits and _ (not starting with a digit)",
            args.node_name
        );
    }
    Ok(())
}

/// Runs the bridge until SIGINT/SIGTERM or `--seconds`; prints the summary.
pub fn run(args: Ros2Args) -> Result<()> {
    validate(&args)?;
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    let summary = bridge(&args, &shutdown)?;
    let json = serde_json::to_string(&summary).context("Unable to write the summary as JSON")?;
    runtime::log::result_line(format_args!("{json}"));
    runtime::log_line!("ros2: stopped: {json}");
    Ok(())
}

/// The bridge itself, until `shutdown` is requested (or `--seconds` pass).
pub fn bridge(args: &Ros2Args, shutdown: &Shutdown) -> Result<Summary> {
    let scan_topic = ros_topic("--scan-topic", &args.scan_topic)?;
    let odom_topic = args
        .odom_topic
        .as_deref()
        .map(|t| ros_topic("--odom-topic", t))
        .transpose()?;
    let grid_topic = ros_topic("--grid-topic", &args.grid_topic)?;
    let probabilities_topic = args
        .probabilities_topic
        .as_deref()
        .map(|t| ros_topic("--probabilities-topic", t))
        .transpose()?;
    let ipc = IpcConfig::from(&args.ipc);
    let participant = dds::participant(args.domain_id, args.localhost_only).with_context(|| {
        format!(
            "Unable to join DDS domain {} since the participant could not be created",
            args.domain_id
        )
    })?;
    let qos = if args.reliable {
        InputQos::Reliable
    } else {
        InputQos::SensorData
    };
    let mut inputs = open_inputs(&participant, &scan_topic, odom_topic.as_deref(), qos)?;
    let node = ipc.node("ros2_scan")?;
    let ports = ScanPorts {
        scan: ipc.publisher::<ScanMsg>(&node)?,
        event: ipc.notifier(&node, Topic::Scan)?,
    };
    let shared = Shared::default();
    let started = Instant::now();
    let deadline = args.seconds.map(|s| started + Duration::from_secs_f64(s));
    let stop = {
        let shutdown = shutdown.clone();
        move || shutdown.requested() || deadline.is_some_and(|d| Instant::now() >= d)
    };
    let out = {
        let (ipc, shared, stop, participant) = (
            ipc.clone(),
            shared.clone(),
            stop.clone(),
            participant.clone(),
        );
        let (grid_topic, probabilities_topic) = (grid_topic.clone(), probabilities_topic.clone());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("ros2_grid".into())
            .spawn(move || {
                out_direction(
                    &ipc,
                    &participant,
                    (&grid_topic, probabilities_topic.as_deref()),
                    &shared,
                    &stop,
                    ready_tx,
                )
            })
            .context("Unable to start the grid thread")?;
        // The grid side's set-up errors are the run's, reported before "ready".
        match ready_rx.recv() {
            Ok(Ok(())) => thread,
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e);
            }
            Err(_) => bail!("Unable to start the grid thread since it ended during set-up"),
        }
    };
    runtime::log_line!(
        "{READY_LINE}: node {} on DDS domain {}{}: {} ({}) -> {}; {} -> {}{}{}",
        args.node_name,
        args.domain_id,
        if args.localhost_only {
            " (loopback only)"
        } else {
            ""
        },
        scan_topic,
        if args.reliable {
            "reliable"
        } else {
            "best effort"
        },
        ipc.service_path(Topic::Scan),
        ipc.service_path(Topic::Occupancy),
        grid_topic,
        probabilities_topic
            .as_deref()
            .map(|t| format!(" and {t}"))
            .unwrap_or_default(),
        odom_topic
            .as_deref()
            .map(|t| format!("; poses from {t}"))
            .unwrap_or_default(),
    );
    let result = in_direction(args, &mut inputs, &ports, &shared, &stop);
    // The out thread stops on the same flag; make sure it sees it.
    shutdown.request();
    let out_result = out
        .join()
        .map_err(|_| anyhow::anyhow!("Unable to finish since the grid thread panicked"))?;
    result?;
    out_result?;
    let mut state = lock(&shared);
    let state = &mut *state;
    state.summary.scan_to_grid_us = state.scan_to_grid.percentiles().into();
    state.summary.scan_in_us = state.scan_in.percentiles().into();
    state.summary.grid_out_us = state.grid_out.percentiles().into();
    Ok(state.summary.clone())
}

fn open_inputs(
    participant: &DomainParticipant,
    scan_topic: &str,
    odom_topic: Option<&str>,
    qos: InputQos,
) -> Result<Inputs> {
    let policies = qos.policies();
    let subscriber = participant
        .create_subscriber(&policies)
        .context("Unable to create the DDS subscriber")?;
    let reader = |topic: &str, type_name: &str| -> Result<DataReader<RawCdr, RawAdapter>> {
        let t = participant
            .create_topic(
                topic.to_owned(),
                type_name.to_owned(),
                &policies,
                TopicKind::NoKey,
            )
            .with_context(|| format!("Unable to create the DDS topic {topic}"))?;
        subscriber
            .create_datareader_no_key::<RawCdr, RawAdapter>(&t, None)
            .with_context(|| format!("Unable to subscribe to the DDS topic {topic}"))
    };
    Ok(Inputs {
        scans: reader(scan_topic, dds::LASER_SCAN_TYPE)?,
        odometry: odom_topic
            .map(|t| reader(t, dds::ODOMETRY_TYPE))
            .transpose()?,
        peers: participant.status_listener(),
    })
}

/// DDS → instance, until `stop()`.
fn in_direction(
    args: &Ros2Args,
    inputs: &mut Inputs,
    ports: &ScanPorts,
    shared: &Shared,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let mut poll = Poll::new().context("Unable to create the DDS poll")?;
    let registry = poll.registry();
    registry
        .register(&mut inputs.scans, SCAN_TOKEN, Interest::READABLE)
        .context("Unable to poll the scan reader")?;
    if let Some(odometry) = inputs.odometry.as_mut() {
        registry
            .register(odometry, ODOM_TOKEN, Interest::READABLE)
            .context("Unable to poll the odometry reader")?;
    }
    registry
        .register(
            inputs.peers.as_status_source_mio1(),
            PEERS_TOKEN,
            Interest::READABLE,
        )
        .context("Unable to poll the participant's discovery events")?;
    let mut events = Events::with_capacity(16);
    let mut track = OdometryTrack::default();
    let mut seq = 0u64;
    // The ROS stamp of the last scan published.
    let mut last_stamp = None;
    let status_every =
        (args.status_interval > 0.0).then(|| Duration::from_secs_f64(args.status_interval));
    let mut next_status = status_every.map(|d| Instant::now() + d);
    while !stop() {
        if let Err(e) = poll.poll(&mut events, Some(WAKE_BOUND))
            && e.kind() != std::io::ErrorKind::Interrupted
        {
            return Err(e).context("Unable to wait for DDS samples");
        }
        // Every source is drained at every wake-up, whichever woke it:
        // odometry first, so a scan and its pose arriving together pair up.
        if let Some(odometry) = inputs.odometry.as_mut() {
            drain(odometry, shared, |bytes| {
                take_odometry(bytes, &mut track, shared)
            });
        }
        drain(&mut inputs.scans, shared, |bytes| {
            let arrival_ns = now_ns();
            lock(shared).summary.scans_received += 1;
            match check_scan(bytes) {
                Ok(scan) => {
                    let pose = args
                        .odom_topic
                        .as_ref()
                        .map(|_| track.pose_at(scan.stamp_ns));
                    // The first scan, and one stamped before the last (a
                    // bag replayed again), start the filter's belief over.
                    let reset = last_stamp.is_none_or(|t| scan.stamp_ns < t);
                    last_stamp = Some(scan.stamp_ns);
                    publish_scan(ports, shared, &scan, (pose, reset), seq, arrival_ns);
                    seq += 1;
                }
                Err((reason, why)) => count_malformed(shared, reason, &why),
            }
        });
        while let Some(event) = inputs.peers.try_recv_status() {
            peer_event(&event, shared);
        }
        if let (Some(every), Some(due)) = (status_every, next_status.as_mut())
            && Instant::now() >= *due
        {
            *due += every;
            let s = &lock(shared).summary;
            runtime::log_line!(
                "ros2: status scans={} published={} malformed={} grids={} unmatched={} peers={}/{} lost",
                s.scans_received,
                s.scans_published,
                s.malformed.values().sum::<u64>(),
                s.grids_sent,
                s.answers_unmatched,
                s.peers_appeared,
                s.peers_lost
            );
        }
    }
    Ok(())
}

/// Takes every sample `reader` holds, handing each one's bytes to `take`;
/// a sample RustDDS could not hand over is counted (it has moved past it).
fn drain(
    reader: &mut DataReader<RawCdr, RawAdapter>,
    shared: &Shared,
    mut take: impl FnMut(&[u8]),
) {
    loop {
        match reader.take_next_sample() {
            Ok(Some(sample)) => take(&sample.value().0),
            Ok(None) => return,
            Err(e) => {
                let n = {
                    let mut state = lock(shared);
                    state.summary.dds_read_errors += 1;
                    state.summary.dds_read_errors
                };
                if n.is_power_of_two() {
                    runtime::log_line!("ros2: unreadable DDS sample ({n} so far): {e}");
                }
            }
        }
    }
}

fn take_odometry(bytes: &[u8], track: &mut OdometryTrack, shared: &Shared) {
    let decoded = Odometry::decode(bytes)
        .map_err(|e| e.to_string())
        .and_then(|odom| match odom.header.stamp.to_ns() {
            Some(stamp) => Ok((stamp, odom)),
            None => Err(format!("its stamp {:?} is not a time", odom.header.stamp)),
        });
    let mut state = lock(shared);
    state.summary.odometry_received += 1;
    match decoded {
        Ok((stamp, odom)) => track.push(
            stamp,
            Pose2 {
                x: odom.pose.position[0],
                y: odom.pose.position[1],
                yaw: odom.pose.yaw(),
            },
        ),
        Err(why) => {
            state.summary.odometry_malformed += 1;
            let n = state.summary.odometry_malformed;
            drop(state);
            if n.is_power_of_two() {
                runtime::log_line!("ros2: malformed Odometry ({n} so far): {why}");
            }
        }
    }
}

fn peer_event(event: &DomainParticipantStatusEvent, shared: &Shared) {
    match event {
        DomainParticipantStatusEvent::ParticipantDiscovered { dpd } => {
            lock(shared).summary.peers_appeared += 1;
            runtime::log_line!(
                "ros2: peer appeared: participant {:?}{}",
                dpd.guid.prefix,
                dpd.entity_name
                    .as_deref()
                    .map(|n| format!(" ({n})"))
                    .unwrap_or_default()
            );
        }
        DomainParticipantStatusEvent::ParticipantLost { id, reason } => {
            lock(shared).summary.peers_lost += 1;
            runtime::log_line!("ros2: peer lost: participant {id:?} ({reason:?})");
        }
        _ => {}
    }
}

/// Publishes `scan` as `seq` (`pose`: `None` without `--odom-topic`,
/// `Some(None)` when the odometry has no pose for it; `reset`: with the
/// reset flag) and records it as pending.
fn publish_scan(
    ports: &ScanPorts,
    shared: &Shared,
    scan: &RecordedScan,
    (pose, reset): (Option<Option<Pose2>>, bool),
    seq: u64,
    arrival_ns: u64,
) {
    let sent = (|| -> Result<u64> {
        let mut sample =
            common::ipc::loan_zeroed_scan(&ports.scan).context("Unable to loan a scan sample")?;
        let msg = sample.payload_mut();
        let scan = RecordedScan {
            pose: pose.flatten(),
            ..scan.clone()
        };
        scan.to_scan_msg(seq, seq, msg)?;
        msg.flags = if reset { SCAN_FLAG_RESET } else { 0 };
        let stamp_ns = now_ns();
        msg.stamp_ns = stamp_ns;
        // Recorded before the send, so that the answer cannot come first.
        {
            let mut state = lock(shared);
            if state.pending.len() == PENDING_SCANS {
                state.pending.pop_front();
            }
            state.pending.push_back(Pending {
                seq,
                stamp_ns,
                ros_stamp: Time::from_ns(scan.stamp_ns),
                frame_id: scan.frame_id.clone(),
                arrival_ns,
            });
        }
        sample.send().context("Unable to send a scan")?;
        ports
            .event
            .notify()
            .context("Unable to notify the scan listeners")?;
        // Not a stamp taken after the notify: the filter it wakes may run
        // first (a pinned real-time step on a shared core), and its step
        // would count as the bridge's.
        Ok(stamp_ns)
    })();
    let mut state = lock(shared);
    match sent {
        Ok(written_ns) => {
            state.summary.scans_published += 1;
            if pose.is_some_and(|p| p.is_none()) {
                state.summary.scans_unposed += 1;
            }
            state
                .scan_in
                .record_ns(written_ns.saturating_sub(arrival_ns));
        }
        Err(e) => {
            state.summary.send_errors += 1;
            drop(state);
            runtime::log_line!("ros2: scan {seq} not published: {e:#}");
        }
    }
}

/// The DDS writers of the out direction.
struct Outputs {
    grid: DataWriter<RawCdr, RawAdapter>,
    probabilities: Option<DataWriter<RawCdr, RawAdapter>>,
}

fn open_outputs(
    participant: &DomainParticipant,
    grid_topic: &str,
    probabilities_topic: Option<&str>,
) -> Result<Outputs> {
    let qos = dds::output_qos();
    let publisher = participant
        .create_publisher(&qos)
        .context("Unable to create the DDS publisher")?;
    let writer = |topic: &str, type_name: &str| -> Result<DataWriter<RawCdr, RawAdapter>> {
        let t = participant
            .create_topic(
                topic.to_owned(),
                type_name.to_owned(),
                &qos,
                TopicKind::NoKey,
            )
            .with_context(|| format!("Unable to create the DDS topic {topic}"))?;
        publisher
            .create_datawriter_no_key::<RawCdr, RawAdapter>(&t, None)
            .with_context(|| format!("Unable to publish on the DDS topic {topic}"))
    };
    Ok(Outputs {
        grid: writer(grid_topic, dds::OCCUPANCY_GRID_TYPE)?,
        probabilities: probabilities_topic
            .map(|t| writer(t, dds::FLOAT32_MULTI_ARRAY_TYPE))
            .transpose()?,
    })
}

/// Instance → DDS, until `stop()`; tells `ready` once its ports exist (or
/// why they do not).
fn out_direction(
    ipc: &IpcConfig,
    participant: &DomainParticipant,
    (grid_topic, probabilities_topic): (&str, Option<&str>),
    shared: &Shared,
    stop: &dyn Fn() -> bool,
    ready: std::sync::mpsc::Sender<Result<()>>,
) -> Result<()> {
    let ports = (|| -> Result<_> {
        let outputs = open_outputs(participant, grid_topic, probabilities_topic)?;
        let node = ipc.node("ros2_grid")?;
        let answers = ipc.subscriber::<OccupancyMsg>(&node)?;
        let listener = ipc.listener(&node, Topic::Occupancy)?;
        Ok((outputs, node, answers, listener))
    })();
    let (outputs, _node, answers, listener) = match ports {
        Ok(ports) => {
            let _ = ready.send(Ok(()));
            ports
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(());
        }
    };
    while !stop() {
        wait_for_notification(&listener, WAKE_BOUND)
            .context("Unable to wait for the filter's answers")?;
        while let Some(answer) = answers.receive().context("Unable to receive an answer")? {
            answer_one(&outputs, shared, &answer);
        }
    }
    Ok(())
}

/// Publishes the grid (and probabilities) of one answer.
fn answer_one(outputs: &Outputs, shared: &Shared, answer: &OccupancyMsg) {
    let received_ns = now_ns();
    let pending = {
        let mut state = lock(shared);
        state.summary.answers_received += 1;
        // Scans before the answered one will not be answered any more.
        while state.pending.front().is_some_and(|p| p.seq < answer.seq) {
            state.pending.pop_front();
        }
        match state.pending.front() {
            Some(p) if p.seq == answer.seq && p.stamp_ns == answer.scan_stamp_ns => {
                state.pending.pop_front()
            }
            _ => {
                state.summary.answers_unmatched += 1;
                None
            }
        }
    };
    let Some(pending) = pending else { return };
    let mut grid = match OccupancyGrid::from_occupancy(answer, &pending.frame_id) {
        Ok(grid) => grid,
        Err(e) => {
            lock(shared).summary.answers_unusable += 1;
            runtime::log_line!("ros2: answer to scan {} not shown: {e}", pending.seq);
            return;
        }
    };
    grid.header.stamp = pending.ros_stamp;
    grid.info.map_load_time = pending.ros_stamp;
    let grid_sent = outputs.grid.write(RawCdr(grid.encode()), None);
    let probabilities_sent = outputs.probabilities.as_ref().map(|writer| {
        // The grid above has validated the geometry, so this cannot fail;
        // were it to, it is one more failed send, not a panic.
        Float32MultiArray::from_occupancy(answer)
            .map_err(|e| e.to_string())
            .and_then(|array| {
                writer
                    .write(RawCdr(array.encode()), None)
                    .map_err(|e| e.to_string())
            })
    });
    let sent_ns = now_ns();
    let mut state = lock(shared);
    let mut failed = Vec::new();
    match grid_sent {
        Ok(()) => {
            state.summary.grids_sent += 1;
            state
                .scan_to_grid
                .record_ns(sent_ns.saturating_sub(pending.arrival_ns));
            state
                .grid_out
                .record_ns(sent_ns.saturating_sub(received_ns));
        }
        Err(e) => failed.push(format!("grid: {e}")),
    }
    match probabilities_sent {
        Some(Ok(())) => state.summary.probabilities_sent += 1,
        Some(Err(e)) => failed.push(format!("probabilities: {e}")),
        None => {}
    }
    state.summary.send_errors += failed.len() as u64;
    drop(state);
    for f in failed {
        runtime::log_line!("ros2: answer to scan {} not sent ({f})", pending.seq);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use recording::cdr::CdrWriter;
    use recording::ros2::Header;

    fn laser_scan(beams: usize) -> LaserScan {
        LaserScan {
            header: Header {
                stamp: Time {
                    sec: 12,
                    nanosec: 345,
                },
                frame_id: "laser".into(),
            },
            angle_min: -1.0,
            angle_max: -1.0 + 0.01 * (beams as f32 - 1.0),
            angle_increment: 0.01,
            range_min: 0.1,
            range_max: 10.0,
            ranges: vec![2.0; beams],
            ..LaserScan::default()
        }
    }

    #[test]
    fn each_kind_of_bad_sample_has_its_reason() {
        assert!(check_scan(&laser_scan(100).encode()).is_ok());
        let reason = |scan: LaserScan| check_scan(&scan.encode()).unwrap_err().0;
        let mut nan = laser_scan(100);
        nan.angle_increment = f32::NAN;
        // The span check sees the NaN first.
        assert_eq!(reason(nan), "angle_span");
        let mut nan_limits = laser_scan(100);
        nan_limits.range_max = f32::NAN;
        assert_eq!(reason(nan_limits), "range_limits");
        assert_eq!(reason(laser_scan(3000)), "beam_count");
        let mut intensities = laser_scan(100);
        intensities.intensities = vec![1.0; 99];
        assert_eq!(reason(intensities), "intensity_count");
        let bytes = laser_scan(100).encode();
        assert_eq!(check_scan(&bytes[..bytes.len() / 2]).unwrap_err().0, "cdr");
        let mut w = CdrWriter::new();
        w.u32(7);
        assert_eq!(check_scan(&w.into_bytes()).unwrap_err().0, "cdr");
    }

    #[test]
    fn odometry_gives_the_pose_at_the_scans_stamp_or_none() {
        let mut track = OdometryTrack::default();
        assert_eq!(track.pose_at(1_000), None);
        for i in 0..300u64 {
            let x = i as f64;
            track.push(
                i * 10_000_000,
                Pose2 {
                    x,
                    y: 0.0,
                    yaw: 0.0,
                },
            );
        }
        assert_eq!(track.samples.len(), ODOMETRY_SAMPLES);
        let p = track.pose_at(2_985_000_000).unwrap();
        assert!((p.x - 298.5).abs() < 1e-9, "{p:?}");
        // Samples pushed out of the track give no pose any more.
        assert_eq!(track.pose_at(0), None);
        // Held briefly past the newest sample, then unknown.
        assert!(
            track
                .pose_at(2_990_000_000 + recording::poses::HOLD_NS)
                .is_some()
        );
        assert_eq!(
            track.pose_at(2_990_000_001 + recording::poses::HOLD_NS),
            None
        );
        // A sample from before the newest starts the track over.
        track.push(
            5_000_000,
            Pose2 {
                x: -1.0,
                y: 0.0,
                yaw: 0.0,
            },
        );
        assert_eq!(track.samples.len(), 1);
        assert_eq!(track.pose_at(2_985_000_000), None);
    }
}
