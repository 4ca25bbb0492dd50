//! Training on the live `scan` stream (and `truth`, for supervised
//! training): the paper's point is that a long enough record of raw sensor
//! data is all the method needs.
//!
//! A receiver thread subscribes to the topics, decodes each scan with
//! [`ScanDecoder`] (adopting whatever geometry the scanner publishes) and
//! stores the steps in a bounded ring of the most recent ones (oldest
//! dropped), cut into segments at episode changes, resets and `seq` gaps. It
//! sleeps on the scan topic's event between scans (with a short timeout, to
//! notice the stop request and late truths), so it never spins, and it keeps
//! draining the subscribers while the trainer computes, so long iterations
//! do not lose scans.
//!
//! The trainer draws random windows of `seq_len` consecutive steps from the
//! ring, never from its newest `--gate-window` steps: those are held back
//! for the snapshot gate ([`LiveSource::copy_held_back`], `crate::gate`).
//! It trains only while the stream runs: an iteration needs at least one
//! step received since the previous one, so a stalled sensor pauses
//! training instead of over-fitting the last minutes of data. While it waits
//! it blocks on a condition variable with a timeout — no busy-spinning.
//!
//! Live training is not reproducible (what the ring holds depends on
//! timing); resuming continues from the checkpoint's weights and optimiser
//! state on whatever data comes next.

use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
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
    pub ipc: IpcConfig,
    pub grid: GridSpec,
    /// Steps kept in the ring.
    pub capacity: usize,
    /// The newest steps never trained on, for the snapshot gate (0 = none).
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

/// What the receiver and the trainer share.
#[derive(Debug)]
struct State {
    ring: Ring,
    stats: LiveStats,
    /// Why the receiver stopped, if it failed.
    failure: Option<String>,
}

#[derive(Debug)]
struct Shared {
    state: Mutex<State>,
    /// Signalled after every stored step and when the receiver fails.
    changed: Condvar,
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

/// Records a failure if the receiver thread ends without being asked to
/// (an error or a panic), so the trainer does not wait for data forever.
struct ExitGuard<'a> {
    shared: &'a Shared,
    stop: &'a Shutdown,
}

impl Drop for ExitGuard<'_> {
    fn drop(&mut self) {
        if !self.stop.requested() {
            self.shared
                .fail("the live receiver thread stopped unexpectedly".into());
        }
    }
}

/// The live source: the receiver thread and its ring.
#[derive(Debug)]
pub struct LiveSource {
    shared: Arc<Shared>,
    stop: Shutdown,
    receiver: Option<JoinHandle<()>>,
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
    /// Subscribes and starts the receiver; fails if the topics cannot be
    /// opened. Windows will be `steps` long.
    pub fn start(config: LiveConfig, steps: usize, log: Log) -> Result<Self> {
        let cells = config.grid.cells();
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                ring: match config.target_occupied.separate_targets() {
                    true => Ring::with_behind_targets(config.capacity, cells),
                    false => Ring::new(config.capacity, cells, config.supervised),
                }
                .holding_back(config.held_back),
                stats: LiveStats::default(),
                failure: None,
            }),
            changed: Condvar::new(),
        });
        let stop = Shutdown::default();
        let (ready_tx, ready_rx) = mpsc::channel();
        let receiver = {
            let shared = Arc::clone(&shared);
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("live-receiver".into())
                .spawn(move || receive(config, &shared, &stop, ready_tx, &log))
                .context("Unable to start the live receiver thread")?
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self {
                shared,
                stop,
                receiver: Some(receiver),
                steps,
            }),
            Ok(Err(e)) => {
                let _ = receiver.join();
                Err(e)
            }
            Err(_) => {
                let _ = receiver.join();
                Err(anyhow!(
                    "Unable to start the live source since its receiver thread died"
                ))
            }
        }
    }

    pub fn stats(&self) -> LiveStats {
        self.shared.lock().stats
    }

    /// Copies the held-back steps (the newest `held_back` of the ring) into
    /// `held`; false (nothing changed) until the ring holds that many.
    pub fn copy_held_back(&self, held: &mut HeldBack) -> bool {
        let held_back = self
            .shared
            .lock()
            .ring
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

    /// Fills every sequence of `batch` with a random window, once the ring
    /// holds at least one window and a step arrived since the previous
    /// batch. While waiting, calls `idle` with the stream's counters about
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
            if state.ring.fresh() > 0 && state.ring.window_count(self.steps) > 0 {
                break;
            }
            let stats = state.stats;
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
        state.ring.take_fresh();
        for sequence in batch.iter_mut() {
            let drawn = state.ring.draw_window(
                rng,
                &mut sequence.observations[..self.steps],
                sequence
                    .targets
                    .as_deref_mut()
                    .map(|t| &mut t[..self.steps]),
                sequence.truth.as_deref_mut().map(|t| &mut t[..self.steps]),
                sequence.poses.get_mut(..self.steps),
            );
            debug_assert!(drawn, "a window exists (checked above)");
        }
        Ok(Filled::Batch)
    }
}

impl Drop for LiveSource {
    fn drop(&mut self) {
        self.stop.request();
        if let Some(receiver) = self.receiver.take() {
            let _ = receiver.join();
        }
    }
}

/// The receiver thread: sets up (reporting the outcome on `ready`), then
/// receives until `stop`. A failure later is stored for the trainer.
fn receive(
    config: LiveConfig,
    shared: &Shared,
    stop: &Shutdown,
    ready: mpsc::Sender<Result<()>>,
    log: &Log,
) {
    // The ports are created here: iceoryx2's ipc ports must stay on one thread.
    let ports = match Ports::open(&config) {
        Ok(p) => {
            let _ = ready.send(Ok(()));
            p
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _guard = ExitGuard { shared, stop };
    let mut receiver = Receiver::new(&config, log.clone());
    if let Err(e) = receiver.run(&ports, shared, stop) {
        shared.fail(runtime::report::one_line(&*e));
    }
}

/// The iceoryx2 ports of the receiver.
struct Ports {
    _node: Node<ipc::Service>,
    scans: Subscriber<ipc::Service, ScanMsg, ()>,
    truths: Option<Subscriber<ipc::Service, TruthMsg, ()>>,
    wake: Listener<ipc::Service>,
}

impl Ports {
    fn open(config: &LiveConfig) -> Result<Self> {
        let ipc = &config.ipc;
        let node = ipc.node("trainer_live")?;
        let scans = ipc.subscriber::<ScanMsg>(&node)?;
        let truths = if config.supervised {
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
        })
    }
}

/// Decoding and pairing state of the receiver thread (everything but the ring).
struct Receiver {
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
    fn new(config: &LiveConfig, log: Log) -> Self {
        let cells = config.grid.cells();
        Self {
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
                .context("Unable to wait for the scan event")?;
            while let Some(sample) = ports.scans.receive().context("Unable to receive a scan")? {
                self.scan(&sample, shared);
            }
            if let Some(truths) = &ports.truths {
                while let Some(sample) = truths.receive().context("Unable to receive a truth")? {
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
        let mut state = shared.lock();
        state.stats.scans += 1;
        state.stats.lost_scans += lost;
        match decoded {
            Ok(()) => {
                let cells = self.grid.cells();
                let (planes, behind_plane) = self.bytes.split_at_mut(2 * cells);
                binary_bytes(self.observation.as_slice(), planes);
                if let Some(behind) = &self.behind {
                    binary_bytes(&behind.as_slice()[cells..], behind_plane);
                }
                let State { ring, stats, .. } = &mut *state;
                match &mut self.pairing {
                    Some(p) => stats.unpaired += p.scan(id, &self.bytes, ring),
                    None => ring.push(id, &self.bytes, None),
                }
            }
            Err(e) => {
                state.stats.bad_scans += 1;
                state.ring.break_segment();
                if !std::mem::replace(&mut self.said_bad_scan, true) {
                    self.log.line(format_args!(
                        "live: skipping scan seq {} (further bad scans are only counted): {e}",
                        msg.seq
                    ));
                }
            }
        }
        Self::refresh(&mut state);
        drop(state);
        shared.changed.notify_all();
    }

    /// Checks the truth's grid and stores it.
    fn truth(&mut self, msg: &TruthMsg, shared: &Shared) {
        let mut state = shared.lock();
        state.stats.truths += 1;
        match msg.geometry.spec() {
            Ok(g) if g == self.grid => {
                // Any non-zero cell is occupied (the contract says 1).
                for (b, &c) in self.truth_bytes.iter_mut().zip(&msg.cells) {
                    *b = u8::from(c != 0);
                }
                let State { ring, stats, .. } = &mut *state;
                let pairing = self.pairing.as_mut().expect("truths only when supervised");
                stats.unpaired += pairing.truth(msg.seq, &self.truth_bytes, ring);
            }
            found => {
                state.stats.bad_truths += 1;
                if !std::mem::replace(&mut self.said_bad_truth, true) {
                    let what = match found {
                        Ok(g) => format!("it is for grid {g:?}, not {:?}", self.grid),
                        Err(e) => e.to_string(),
                    };
                    self.log.line(format_args!(
                        "live: ignoring truth seq {} (further bad truths are only counted) since {what}",
                        msg.seq
                    ));
                }
            }
        }
        Self::refresh(&mut state);
        drop(state);
        shared.changed.notify_all();
    }

    fn refresh(state: &mut State) {
        state.stats.stored = state.ring.len();
        state.stats.segments = state.ring.segment_count();
    }
}
