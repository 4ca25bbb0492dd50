//! Training on the live `scan` stream (and `truth`, for supervised
//! training): the paper's point is that a long enough record of raw sensor
//! data is all the method needs.
//!
//! The source trains on the streams of one or more pipeline instances: the
//! trainer's own `--instance`, or each `--live-instance` (a fleet of
//! robots, each on an instance of its own, on the trainer's iceoryx2
//! prefix). Per instance, a receiver thread subscribes to the topics,
//! decodes each scan with a [`ScanDecoder`] of its own (adopting whatever
//! geometry that robot's scanner publishes; the trainer's grid is one) and
//! stores the steps in a bounded ring of that instance's most recent ones
//! (oldest dropped), cut into segments at episode changes, resets and `seq`
//! gaps (`source::fleet`: a window never mixes two robots' steps). Each
//! receiver sleeps on the scan topic's event between scans (with a short
//! timeout, to notice the stop request and late truths), so it never spins,
//! and it keeps draining the subscribers while the trainer computes, so
//! long iterations do not lose scans.
//!
//! The trainer draws random windows of `seq_len` consecutive steps from the
//! rings — an instance uniformly among those holding a window, then one of
//! its windows (`source::fleet`'s rule, so a fast robot does not drown a
//! slow one) — never from a ring's newest `--gate-window` steps: those are
//! held back for the snapshot gate ([`LiveSource::copy_held_back`],
//! `crate::gate`). It trains only while the stream runs: an iteration
//! needs at least one step received (from any instance) since the previous
//! one, so a stalled sensor (all of a fleet's) pauses training instead of
//! over-fitting the last minutes of data. A robot that stalls while others
//! stream keeps its 1/N share of the windows, drawn from its last steps:
//! they are not wrong, only not new. While it waits the trainer blocks on a
//! condition variable with a timeout — no busy-spinning.
//!
//! Live training is not reproducible (what the ring holds depends on
//! timing); resuming continues from the checkpoint's weights and optimiser
//! state on whatever data comes next.

use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use common::geometry::GridSpec;
use common::grid::Observation;
use common::ipc::{IpcConfig, Topic};
use common::msg::{ScanMsg, TruthMsg};
use common::scan::{ScanDecoder, ScanGeometry};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use network::loss::TargetOccupied;
use network::warp::OdometryPose;
use rand::Rng;
use runtime::shutdown::Shutdown;

use super::fleet::Fleet;
use super::pairing::Pairing;
use super::ring::{Ring, StepId, binary_bytes};
use crate::gate::HeldBack;
use crate::progress::Log;
use crate::train::Sequence;

/// How long the receiver sleeps at most before looking at the stop request
/// (and at truths that arrived after the last scan's notification).
const RECEIVE_TIMEOUT: Duration = Duration::from_millis(50);
/// How long the trainer waits at most between checks of the stop request
/// while it waits for data.
const WAIT_SLICE: Duration = Duration::from_millis(100);

/// What the live source is to do.
#[derive(Debug, Clone)]
pub struct LiveConfig {
    /// The instances whose streams are trained on (at least one), each
    /// with its iceoryx2 prefix.
    pub instances: Vec<IpcConfig>,
    pub grid: GridSpec,
    /// Steps kept in each instance's ring.
    pub capacity: usize,
    /// The newest steps of each instance never trained on, for the
    /// snapshot gate (0 = none).
    pub held_back: usize,
    /// Pair every scan with its `truth`.
    pub supervised: bool,
    /// The occupied rule of the loss's targets: under
    /// [`TargetOccupied::Behind`] every scan is also decoded by it (not with
    /// `supervised`).
    pub target_occupied: TargetOccupied,
}

/// Counters of the stream, for the operator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LiveStats {
    pub scans: u64,
    pub truths: u64,
    /// Scans lost between received ones (`seq` gaps within an episode).
    pub lost_scans: u64,
    /// Scans that could not be decoded.
    pub bad_scans: u64,
    /// Truths for another grid than the trainer's.
    pub bad_truths: u64,
    /// Steps dropped because their scan or truth never came (supervised).
    pub unpaired: u64,
    /// Steps stored and segments they form.
    pub stored: usize,
    pub segments: usize,
}

impl std::ops::AddAssign<&LiveStats> for LiveStats {
    fn add_assign(&mut self, o: &LiveStats) {
        self.scans += o.scans;
        self.truths += o.truths;
        self.lost_scans += o.lost_scans;
        self.bad_scans += o.bad_scans;
        self.bad_truths += o.bad_truths;
        self.unpaired += o.unpaired;
        self.stored += o.stored;
        self.segments += o.segments;
    }
}

/// One instance's share of a live run, for the operator: a robot whose
/// windows stay at 0 while others' grow sends nothing usable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InstanceCounts {
    pub instance: String,
    /// Scans received from it.
    pub scans: u64,
    /// Training windows drawn from its steps.
    pub windows: u64,
}

impl InstanceCounts {
    /// `[{"instance": …, "scans": …, "windows": …}, …]`, the summary's
    /// `live_instances` (compact JSON: no spaces, so it stays one
    /// `key=value` field).
    pub fn json(counts: &[InstanceCounts]) -> String {
        serde_json::Value::Array(
            counts
                .iter()
                .map(|c| {
                    serde_json::json!({
                        "instance": c.instance,
                        "scans": c.scans,
                        "windows": c.windows,
                    })
                })
                .collect(),
        )
        .to_string()
    }
}

impl std::fmt::Display for LiveStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "scans {} truths {} stored {} segments {} lost {} bad_scans {} bad_truths {} unpaired {}",
            self.scans,
            self.truths,
            self.stored,
            self.segments,
            self.lost_scans,
            self.bad_scans,
            self.bad_truths,
            self.unpaired
        )
    }
}

/// What the receivers and the trainer share.
#[derive(Debug)]
struct State {
    fleet: Fleet,
    /// Each instance's counters, in the instances' order.
    stats: Vec<LiveStats>,
    /// Why the receiver stopped, if it failed.
    failure: Option<String>,
}

impl State {
    /// Instance `index`'s ring and counters, borrowed together.
    fn instance_mut(&mut self, index: usize) -> (&mut Ring, &mut LiveStats) {
        (self.fleet.ring_mut(index), &mut self.stats[index])
    }
}

#[derive(Debug)]
struct Shared {
    state: Mutex<State>,
    /// Signalled after every stored step and when the receiver fails.
    changed: Condvar,
}

impl State {
    /// The counters of every instance, added up.
    fn total(&self) -> LiveStats {
        let mut total = LiveStats::default();
        for s in &self.stats {
            total += s;
        }
        total
    }
}

impl Shared {
    /// The state, even after a panic of the other thread: the receiver's
    /// exit guard records a failure then, and the trainer stops on it.
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn fail(&self, why: String) {
        self.lock().failure.get_or_insert(why);
        self.changed.notify_all();
    }
}

/// Records a failure if a receiver thread ends without being asked to
/// (an error or a panic), so the trainer does not wait for data forever.
struct ExitGuard<'a> {
    shared: &'a Shared,
    stop: &'a Shutdown,
    instance: &'a str,
}

impl Drop for ExitGuard<'_> {
    fn drop(&mut self) {
        if !self.stop.requested() {
            self.shared.fail(format!(
                "the live receiver thread of instance {} stopped unexpectedly",
                self.instance
            ));
        }
    }
}

/// The live source: a receiver thread per instance and the rings.
#[derive(Debug)]
pub struct LiveSource {
    shared: Arc<Shared>,
    stop: Shutdown,
    receivers: Vec<JoinHandle<()>>,
    /// The instances' names, in the rings' order.
    instances: Vec<String>,
    steps: usize,
}

/// How a wait for data ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Filled {
    /// The batch holds fresh windows.
    Batch,
    /// A stop was requested first.
    Stopped,
}

impl LiveSource {
    /// Subscribes to every instance's topics and starts their receivers;
    /// fails if a topic cannot be opened. Windows will be `steps` long.
    pub fn start(config: LiveConfig, steps: usize, log: Log) -> Result<Self> {
        if config.instances.is_empty() {
            bail!("Unable to start the live source since it has no instance to receive from");
        }
        let cells = config.grid.cells();
        let ring = match config.target_occupied.separate_targets() {
            true => Ring::with_behind_targets(config.capacity, cells),
            false => Ring::new(config.capacity, cells, config.supervised),
        }
        .holding_back(config.held_back);
        let count = config.instances.len();
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                fleet: Fleet::new(vec![ring; count]),
                stats: vec![LiveStats::default(); count],
                failure: None,
            }),
            changed: Condvar::new(),
        });
        let mut source = Self {
            shared,
            stop: Shutdown::default(),
            receivers: Vec::with_capacity(count),
            instances: config
                .instances
                .iter()
                .map(|ipc| ipc.instance.clone())
                .collect(),
            steps,
        };
        // On an error, dropping `source` stops and joins the receivers
        // started so far.
        for index in 0..count {
            let (ready_tx, ready_rx) = mpsc::channel();
            let receiver = {
                let (config, log) = (config.clone(), log.clone());
                let shared = Arc::clone(&source.shared);
                let stop = source.stop.clone();
                std::thread::Builder::new()
                    .name("live-receiver".into())
                    .spawn(move || receive(&config, index, &shared, &stop, ready_tx, &log))
                    .context("Unable to start a live receiver thread")?
            };
            source.receivers.push(receiver);
            match ready_rx.recv() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => return Err(e),
                Err(_) => {
                    return Err(anyhow!(
                        "Unable to start the live source since the receiver thread of instance {} died",
                        source.instances[index]
                    ));
                }
            }
        }
        Ok(source)
    }

    /// The counters of every instance, added up.
    pub fn stats(&self) -> LiveStats {
        self.shared.lock().total()
    }

    /// Each instance's scans and windows drawn, in the instances' order.
    pub fn instance_counts(&self) -> Vec<InstanceCounts> {
        let state = self.shared.lock();
        self.instances
            .iter()
            .zip(&state.stats)
            .zip(state.fleet.drawn())
            .map(|((instance, stats), &windows)| InstanceCounts {
                instance: instance.clone(),
                scans: stats.scans,
                windows,
            })
            .collect()
    }

    /// How many instances the source trains on.
    pub fn instance_count(&self) -> usize {
        self.instances.len()
    }

    /// Copies the held-back steps (the newest `held_back` of each ring
    /// holding that many, `Fleet::copy_held_back`) into `held`, whose
    /// frames must have room for every instance's; false (nothing
    /// changed) until some ring holds that many.
    pub fn copy_held_back(&self, held: &mut HeldBack) -> bool {
        let held_back = self
            .shared
            .lock()
            .fleet
            .copy_held_back(&mut held.frames, &mut held.poses);
        match held_back {
            Some(pieces) => {
                held.pieces = pieces;
                held.generation += 1;
                true
            }
            None => false,
        }
    }

    /// Fills every sequence of `batch` with a random window, once some
    /// ring holds at least one window and a step arrived (at any instance)
    /// since the previous batch. While waiting, calls `idle` with the
    /// stream's counters (every instance's added up) about
    /// every 100 ms; returns [`Filled::Stopped`] as soon as `shutdown` is
    /// requested.
    pub fn fill_batch<R: Rng>(
        &self,
        rng: &mut R,
        batch: &mut [Sequence],
        shutdown: &Shutdown,
        mut idle: impl FnMut(&LiveStats),
    ) -> Result<Filled> {
        let mut state = self.shared.lock();
        loop {
            if let Some(why) = &state.failure {
                return Err(anyhow!("Unable to keep receiving live data since {why}"));
            }
            if shutdown.requested() {
                return Ok(Filled::Stopped);
            }
            if state.fleet.fresh() > 0 && state.fleet.has_window(self.steps) {
                break;
            }
            let stats = state.total();
            drop(state);
            idle(&stats);
            state = self.shared.lock();
            state = self
                .shared
                .changed
                .wait_timeout(state, WAIT_SLICE)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        state.fleet.take_fresh();
        for sequence in batch.iter_mut() {
            let drawn = state.fleet.draw_window(
                rng,
                &mut sequence.observations[..self.steps],
                sequence
                    .targets
                    .as_deref_mut()
                    .map(|t| &mut t[..self.steps]),
                sequence.truth.as_deref_mut().map(|t| &mut t[..self.steps]),
                sequence.poses.get_mut(..self.steps),
            );
            debug_assert!(drawn.is_some(), "a window exists (checked above)");
        }
        Ok(Filled::Batch)
    }
}

impl Drop for LiveSource {
    fn drop(&mut self) {
        self.stop.request();
        for receiver in self.receivers.drain(..) {
            let _ = receiver.join();
        }
    }
}

/// The receiver thread of instance `index` of `config`: sets up (reporting
/// the outcome on `ready`), then receives until `stop`. A failure later is
/// stored for the trainer.
fn receive(
    config: &LiveConfig,
    index: usize,
    shared: &Shared,
    stop: &Shutdown,
    ready: mpsc::Sender<Result<()>>,
    log: &Log,
) {
    let ipc = &config.instances[index];
    // The ports are created here: iceoryx2's ipc ports must stay on one thread.
    let ports = match Ports::open(ipc, config.supervised) {
        Ok(p) => {
            let _ = ready.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _guard = ExitGuard {
        shared,
        stop,
        instance: &ipc.instance,
    };
    let mut receiver = Receiver::new(config, index, log.clone());
    if let Err(e) = receiver.run(&ports, shared, stop) {
        shared.fail(runtime::report::one_line(&*e));
    }
}

/// The iceoryx2 ports of one instance's receiver.
struct Ports {
    _node: Node<ipc::Service>,
    scans: Subscriber<ipc::Service, ScanMsg, ()>,
    truths: Option<Subscriber<ipc::Service, TruthMsg, ()>>,
    wake: Listener<ipc::Service>,
    /// The scan topic's service, for errors.
    service: String,
}

impl Ports {
    fn open(ipc: &IpcConfig, supervised: bool) -> Result<Self> {
        let node = ipc.node("trainer_live")?;
        let scans = ipc.subscriber::<ScanMsg>(&node)?;
        let truths = if supervised {
            Some(ipc.subscriber::<TruthMsg>(&node)?)
        } else {
            None
        };
        let wake = ipc.listener(&node, Topic::Scan)?;
        Ok(Self {
            _node: node,
            scans,
            truths,
            wake,
            service: ipc.service_path(Topic::Scan),
        })
    }
}

/// Decoding and pairing state of one instance's receiver thread
/// (everything but its ring).
struct Receiver {
    /// The instance's place in the fleet, and its name for log lines.
    index: usize,
    instance: String,
    grid: GridSpec,
    decoder: Option<ScanDecoder>,
    observation: Observation,
    /// The loss's target rule.
    target_occupied: TargetOccupied,
    /// The scan decoded by the target rule, when the targets are not the
    /// input ([`TargetOccupied::separate_targets`]).
    behind: Option<Observation>,
    bytes: Vec<u8>,
    truth_bytes: Vec<u8>,
    pairing: Option<Pairing>,
    last_scan: Option<StepId>,
    log: Log,
    /// Each kind of problem is explained once, then only counted.
    said_bad_scan: bool,
    said_bad_truth: bool,
}

impl Receiver {
    fn new(config: &LiveConfig, index: usize, log: Log) -> Self {
        let cells = config.grid.cells();
        Self {
            index,
            instance: config.instances[index].instance.clone(),
            grid: config.grid,
            decoder: None,
            observation: Observation::empty(&config.grid),
            target_occupied: config.target_occupied,
            behind: config
                .target_occupied
                .separate_targets()
                .then(|| Observation::empty(&config.grid)),
            bytes: vec![0; (2 + usize::from(config.target_occupied.separate_targets())) * cells],
            truth_bytes: vec![0; cells],
            pairing: config.supervised.then(|| Pairing::new(cells)),
            last_scan: None,
            log,
            said_bad_scan: false,
            said_bad_truth: false,
        }
    }

    fn run(&mut self, ports: &Ports, shared: &Shared, stop: &Shutdown) -> Result<()> {
        while !stop.requested() {
            common::ipc::wait_for_notification(&ports.wake, RECEIVE_TIMEOUT)
                .with_context(|| format!("Unable to wait for the event of {}", ports.service))?;
            while let Some(sample) = ports
                .scans
                .receive()
                .with_context(|| format!("Unable to receive a scan from {}", ports.service))?
            {
                self.scan(&sample, shared);
            }
            if let Some(truths) = &ports.truths {
                while let Some(sample) = truths.receive().with_context(|| {
                    format!("Unable to receive a truth of {}'s scans", ports.service)
                })? {
                    self.truth(&sample, shared);
                }
            }
        }
        Ok(())
    }

    /// Decodes the scan (outside the lock) and stores it.
    fn scan(&mut self, msg: &ScanMsg, shared: &Shared) {
        let decoded = match &mut self.decoder {
            Some(d) => d.decode_msg(msg, &mut self.observation),
            None => ScanDecoder::new(&self.grid, &ScanGeometry::from(msg)).and_then(|mut d| {
                let r = d.decode_msg(msg, &mut self.observation);
                self.decoder = Some(d);
                r
            }),
        };
        // The same ranges and geometry, so it fails only where the above did.
        let decoded = match (decoded, &mut self.behind, &self.decoder) {
            (Ok(()), Some(behind), Some(d)) => self.target_occupied.decode(d, msg.ranges(), behind),
            (result, ..) => result,
        };
        let id = StepId {
            seq: msg.seq,
            episode: msg.episode,
            reset: msg.is_reset(),
            pose: OdometryPose::from_scan_pose(&msg.pose),
        };
        let lost = match self.last_scan {
            Some(last) if last.episode == id.episode && id.seq > last.seq + 1 && !id.reset => {
                id.seq - last.seq - 1
            }
            _ => 0,
        };
        self.last_scan = Some(id);
        let mut guard = shared.lock();
        let (ring, stats) = guard.instance_mut(self.index);
        stats.scans += 1;
        stats.lost_scans += lost;
        match decoded {
            Ok(()) => {
                let cells = self.grid.cells();
                let (planes, behind_plane) = self.bytes.split_at_mut(2 * cells);
                binary_bytes(self.observation.as_slice(), planes);
                if let Some(behind) = &self.behind {
                    binary_bytes(&behind.as_slice()[cells..], behind_plane);
                }
                match &mut self.pairing {
                    Some(p) => stats.unpaired += p.scan(id, &self.bytes, ring),
                    None => ring.push(id, &self.bytes, None),
                }
            }
            Err(e) => {
                stats.bad_scans += 1;
                ring.break_segment();
                if !std::mem::replace(&mut self.said_bad_scan, true) {
                    self.log.line(format_args!(
                        "live {}: skipping scan seq {} (further bad scans are only counted): {e}",
                        self.instance, msg.seq
                    ));
                }
            }
        }
        refresh(ring, stats);
        drop(guard);
        shared.changed.notify_all();
    }

    /// Checks the truth's grid and stores it.
    fn truth(&mut self, msg: &TruthMsg, shared: &Shared) {
        let mut guard = shared.lock();
        let (ring, stats) = guard.instance_mut(self.index);
        stats.truths += 1;
        match msg.geometry.spec() {
            Ok(g) if g == self.grid => {
                // Any non-zero cell is occupied (the contract says 1).
                for (b, &c) in self.truth_bytes.iter_mut().zip(&msg.cells) {
                    *b = u8::from(c != 0);
                }
                let pairing = self.pairing.as_mut().expect("truths only when supervised");
                stats.unpaired += pairing.truth(msg.seq, &self.truth_bytes, ring);
            }
            found => {
                stats.bad_truths += 1;
                if !std::mem::replace(&mut self.said_bad_truth, true) {
                    let what = match found {
                        Ok(g) => format!("it is for grid {g:?}, not {:?}", self.grid),
                        Err(e) => e.to_string(),
                    };
                    self.log.line(format_args!(
                        "live {}: ignoring truth seq {} (further bad truths are only counted) since {what}",
                        self.instance, msg.seq
                    ));
                }
            }
        }
        refresh(ring, stats);
        drop(guard);
        shared.changed.notify_all();
    }
}

/// Updates an instance's stored-step counters from its ring.
fn refresh(ring: &Ring, stats: &mut LiveStats) {
    stats.stored = ring.len();
    stats.segments = ring.segment_count();
}
