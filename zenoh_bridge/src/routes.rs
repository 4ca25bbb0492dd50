//! One route per robot and topic, each way, generic over the payload type.
//!
//! * An [`Outlet`] drains a local iceoryx2 subscriber and puts each sample
//!   on the robot's Zenoh key. Scans, truths and status go out one by one
//!   and are dropped by Zenoh, not queued, when the link is congested (the
//!   bridge never blocks on the network); occupancy and weights go out
//!   keep-latest: of several samples waiting, only the newest is sent (the
//!   others are counted as superseded), and a weight snapshot waits for
//!   the link rather than vanish. The newest sample of a topic with a
//!   history (weights, status) is kept to answer a reader that joins late
//!   (the Zenoh twin of iceoryx2's history of one).
//! * An [`Inlet`] takes Zenoh samples of one key (queued by
//!   [`crate::inbox`]) and publishes them on the local topic with the same
//!   bytes. A sample from another build is refused and counted; a gap in
//!   its sender's counter is counted as lost.
//!
//! Samples that this bridge itself published locally are never sent back
//! out (`--in weights@fleet --out weights` forwards the local trainer's
//! snapshots, not the fleet's).

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex, PoisonError};

use anyhow::{Context, Result};
use common::ipc::{IpcConfig, Topic};
use common::msg::{OccupancyMsg, ScanMsg, StatusMsg, TruthMsg, WeightsMsg};
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use serde::Serialize;
use zenoh::Wait as _;
use zenoh::qos::CongestionControl;

use crate::wire::{self, DecodeError, Origin, WirePayload};

/// Which way a route carries samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    Out,
    In,
}

/// What one route did; totals since the bridge started.
#[derive(Debug, Default)]
pub struct RouteCounters {
    /// Samples sent to Zenoh (out) or published locally (in).
    pub forwarded: AtomicU64,
    /// Out: samples superseded by a newer one before they were sent
    /// (keep-latest topics). In: samples dropped because the local side
    /// fell behind (the route's queue was full).
    pub dropped: AtomicU64,
    /// In: samples its sender sent that never arrived (gaps in the
    /// sender's counter).
    pub lost: AtomicU64,
    /// In: samples refused (not this build's wire format or layout).
    pub refused: AtomicU64,
    /// In: times the key's writer went away (its link dropped or it stopped).
    pub links_lost: AtomicU64,
    /// In: times a new writer (another run) took over the key after one was seen.
    pub peer_restarts: AtomicU64,
    /// Out: other bridges seen writing this key (two robots given one name).
    pub duplicate_writers: AtomicU64,
}

/// A route's counters as the summary reports them.
#[derive(Debug, Clone, Serialize)]
pub struct RouteReport {
    pub robot: String,
    pub topic: &'static str,
    pub direction: Direction,
    pub key: String,
    pub forwarded: u64,
    pub dropped: u64,
    pub lost: u64,
    pub refused: u64,
    pub links_lost: u64,
    pub peer_restarts: u64,
    pub duplicate_writers: u64,
}

/// A route as the bridge knows it: which robot's topic, which way, its
/// key, its counters.
#[derive(Debug)]
pub struct Route {
    /// Index of the served robot (the plan's order).
    pub robot: usize,
    pub robot_name: String,
    pub topic: Topic,
    pub direction: Direction,
    pub key: String,
    /// The robot whose key it is (another one's for `--in TOPIC@NAME`).
    pub key_robot: String,
    pub counters: RouteCounters,
}

impl Route {
    pub fn report(&self) -> RouteReport {
        let c = &self.counters;
        RouteReport {
            robot: self.robot_name.clone(),
            topic: self.topic.name(),
            direction: self.direction,
            key: self.key.clone(),
            forwarded: c.forwarded.load(Relaxed),
            dropped: c.dropped.load(Relaxed),
            lost: c.lost.load(Relaxed),
            refused: c.refused.load(Relaxed),
            links_lost: c.links_lost.load(Relaxed),
            peer_restarts: c.peer_restarts.load(Relaxed),
            duplicate_writers: c.duplicate_writers.load(Relaxed),
        }
    }
}

/// Whether the newest sample of `topic` is kept for late readers.
pub fn has_history(topic: Topic) -> bool {
    matches!(topic, Topic::Weights | Topic::Status)
}

/// Whether only the newest of several waiting samples of `topic` goes out.
fn keep_latest(topic: Topic) -> bool {
    matches!(topic, Topic::Occupancy | Topic::Weights)
}

/// Samples an inbound route queues before it drops the oldest: the local
/// topic's subscriber buffer for streams, one for keep-latest topics.
pub fn inbound_queue(topic: Topic) -> usize {
    match topic {
        Topic::Scan | Topic::Truth => 64,
        Topic::Status => 16,
        Topic::Occupancy | Topic::Weights => 1,
    }
}

/// The newest sample an outlet sent, for late readers' queries.
pub type Latest = Arc<Mutex<Option<Vec<u8>>>>;

/// The local → Zenoh half of a route.
pub trait Outlet {
    /// Sends whatever the local subscriber holds; returns how many went out.
    fn drain(&mut self) -> Result<u64>;
}

struct OutletOf<T: WirePayload> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    publisher: zenoh::pubsub::Publisher<'static>,
    route: Arc<Route>,
    origin: Origin,
    /// This bridge's own local publishers: their samples came from Zenoh.
    own: Vec<UniquePublisherId>,
    latest: Option<Latest>,
}

impl<T: WirePayload> Outlet for OutletOf<T> {
    fn drain(&mut self) -> Result<u64> {
        let mut sent = 0;
        let mut newest = None;
        while let Some(sample) = self.subscriber.receive().with_context(|| {
            format!("Unable to receive the local samples for {}", self.route.key)
        })? {
            if self.own.contains(&sample.header().publisher_id()) {
                continue;
            }
            if keep_latest(self.route.topic) {
                if newest.replace(sample).is_some() {
                    self.route.counters.dropped.fetch_add(1, Relaxed);
                }
            } else {
                self.send(&sample)?;
                sent += 1;
            }
        }
        if let Some(sample) = newest {
            self.send(&sample)?;
            sent += 1;
        }
        Ok(sent)
    }
}

impl<T: WirePayload> OutletOf<T> {
    fn send(&mut self, msg: &T) -> Result<()> {
        self.origin.counter += 1;
        let bytes = wire::encode(msg, self.origin);
        if let Some(latest) = &self.latest {
            *latest.lock().unwrap_or_else(PoisonError::into_inner) = Some(bytes.clone());
        }
        self.publisher
            .put(bytes)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("Unable to put a sample on {}", self.route.key))?;
        self.route.counters.forwarded.fetch_add(1, Relaxed);
        Ok(())
    }
}

/// Everything an outlet is made from.
pub struct OutletSetup<'a> {
    pub ipc: &'a IpcConfig,
    pub node: &'a Node<ipc::Service>,
    pub session: &'a zenoh::Session,
    pub route: Arc<Route>,
    pub own: Vec<UniquePublisherId>,
    pub latest: Option<Latest>,
}

/// The outlet of `setup.route`, for its topic's payload type.
pub fn outlet(setup: OutletSetup<'_>) -> Result<Box<dyn Outlet>> {
    match setup.route.topic {
        Topic::Scan => outlet_of::<ScanMsg>(setup),
        Topic::Truth => outlet_of::<TruthMsg>(setup),
        Topic::Occupancy => outlet_of::<OccupancyMsg>(setup),
        Topic::Weights => outlet_of::<WeightsMsg>(setup),
        Topic::Status => outlet_of::<StatusMsg>(setup),
    }
}

fn outlet_of<T: WirePayload>(s: OutletSetup<'_>) -> Result<Box<dyn Outlet>> {
    let subscriber = s.ipc.subscriber::<T>(s.node)?;
    let (congestion, express) = match T::TOPIC {
        // A snapshot is rare and must arrive: wait for the link.
        Topic::Weights => (CongestionControl::Block, false),
        // Everything else: never hold the bridge up; no batching delay.
        _ => (CongestionControl::Drop, true),
    };
    let publisher = s
        .session
        .declare_publisher(s.route.key.clone())
        .congestion_control(congestion)
        .express(express)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("Unable to declare the Zenoh publisher {}", s.route.key))?;
    Ok(Box::new(OutletOf::<T> {
        subscriber,
        publisher,
        route: s.route,
        origin: Origin {
            run_id: runtime::run::run_id(),
            counter: 0,
        },
        own: s.own,
        latest: s.latest,
    }))
}

/// The Zenoh → local half of a route.
pub trait Inlet {
    /// Publishes one Zenoh sample's message locally (or counts why not).
    fn deliver(&mut self, sample: &[u8]) -> Result<()>;
    /// The local publisher's id (its samples are not sent back out).
    fn publisher_id(&self) -> UniquePublisherId;
}

struct InletOf<T: WirePayload> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    route: Arc<Route>,
    /// The newest sample delivered: its sender and counter.
    last: Option<Origin>,
    /// Refusals logged so far (the first, then at powers of two).
    refusals_logged: u64,
}

impl<T: WirePayload> Inlet for InletOf<T> {
    fn deliver(&mut self, sample: &[u8]) -> Result<()> {
        let decoded = match wire::decode::<T>(sample) {
            Ok(d) => d,
            Err(e) => {
                self.refuse(&e);
                return Ok(());
            }
        };
        let origin = decoded.origin;
        if let Some(last) = self.last
            && last.run_id == origin.run_id
        {
            if origin.counter <= last.counter {
                // Already delivered: a late reader's history answer that
                // crossed the live sample.
                return Ok(());
            }
            let missed = origin.counter - last.counter - 1;
            self.route.counters.lost.fetch_add(missed, Relaxed);
        }
        self.last = Some(origin);
        let mut slot = self
            .publisher
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("{e:?}"))
            .with_context(|| format!("Unable to loan a local sample for {}", self.route.key))?;
        wire::fill(slot.payload_mut(), decoded.payload);
        // SAFETY: `fill` wrote every byte of the payload.
        let sample = unsafe { slot.assume_init() };
        sample
            .send()
            .map_err(|e| anyhow::anyhow!("{e:?}"))
            .with_context(|| {
                format!("Unable to publish the sample of {} locally", self.route.key)
            })?;
        let _ = self.notifier.notify();
        self.route.counters.forwarded.fetch_add(1, Relaxed);
        Ok(())
    }

    fn publisher_id(&self) -> UniquePublisherId {
        self.publisher.id()
    }
}

impl<T: WirePayload> InletOf<T> {
    fn refuse(&mut self, e: &DecodeError) {
        let n = self.route.counters.refused.fetch_add(1, Relaxed) + 1;
        if n.is_power_of_two() && n > self.refusals_logged {
            self.refusals_logged = n;
            runtime::log_line!("bridge: {} (refused {n} so far): {e}", self.route.key);
        }
    }
}

/// The inlet of `route` on `ipc`, for its topic's payload type.
pub fn inlet(
    ipc: &IpcConfig,
    node: &Node<ipc::Service>,
    route: Arc<Route>,
) -> Result<Box<dyn Inlet>> {
    match route.topic {
        Topic::Scan => inlet_of::<ScanMsg>(ipc, node, route),
        Topic::Truth => inlet_of::<TruthMsg>(ipc, node, route),
        Topic::Occupancy => inlet_of::<OccupancyMsg>(ipc, node, route),
        Topic::Weights => inlet_of::<WeightsMsg>(ipc, node, route),
        Topic::Status => inlet_of::<StatusMsg>(ipc, node, route),
    }
}

fn inlet_of<T: WirePayload>(
    ipc: &IpcConfig,
    node: &Node<ipc::Service>,
    route: Arc<Route>,
) -> Result<Box<dyn Inlet>> {
    Ok(Box::new(InletOf::<T> {
        publisher: ipc.publisher::<T>(node)?,
        notifier: ipc.notifier(node, T::TOPIC)?,
        route,
        last: None,
        refusals_logged: 0,
    }))
}
