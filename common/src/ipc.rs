//! Nodes, services and their naming: the one place that decides how a
//! deeptrack process talks to iceoryx2.
//!
//! * Service names are `deeptrack/<instance>/<topic>`; `<instance>` defaults
//!   to `default` and lets several pipelines (or parallel tests) share one
//!   machine without seeing each other.
//! * The iceoryx2 *prefix* (the name prefix of every shared-memory file)
//!   isolates even further; tests set a unique one and remove
//!   `/dev/shm/<prefix>*` afterwards ([`remove_shm_files`]).
//! * Each topic has one QoS ([`TopicPayload`]), used by whoever opens it
//!   first or later: iceoryx2 rejects an opener asking for more than the
//!   creator fixed, so nobody may choose their own.
//! * Each pub/sub topic has an event service of the same name: publishers
//!   notify after `send()` so subscribers can block on a WaitSet instead of
//!   spinning.
//! * `scan`, `truth`, `occupancy` and `weights` have one writer per
//!   instance ([`TopicPayload::SINGLE_WRITER`]): two scanners or two filters
//!   on one instance interleave their streams silently (each seq twice,
//!   belief resets on every other scan), so a second live publisher is
//!   refused, naming the process that holds the topic. `status` has one
//!   writer per role process.
//! * Nodes are created with iceoryx2's signal handling **disabled**; every
//!   process stops on [`runtime::shutdown::Shutdown`] instead (don't poll
//!   `node.wait()` for termination: it never reports it).

use core::fmt::Debug;

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::NodeView as _;
use iceoryx2::port::LoanError;
use iceoryx2::port::listener::{Listener, ListenerCreateError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use thiserror::Error;

use crate::msg::{OccupancyMsg, ScanMsg, StatusMsg, TruthMsg, WeightsMsg};

crate::named_values! {
    /// Every topic of the pipeline (docs/ARCHITECTURE.md#topics); its name
    /// is the last component of the service name.
    pub enum Topic {
        Scan => "scan",
        Truth => "truth",
        Occupancy => "occupancy",
        Weights => "weights",
        Status => "status",
    }
}

/// Quality of service of one topic, fixed per payload type.
#[derive(Debug, Clone, Copy)]
pub struct Qos {
    /// Samples a subscriber can hold before the oldest is dropped: large
    /// enough to ride out a descheduled subscriber for tens of ms at 1 kHz.
    pub buffer: usize,
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    pub max_subscribers: usize,
    pub max_publishers: usize,
}

/// A payload type and the topic it travels on: the type decides the topic,
/// so a publisher cannot put a scan on the weights service.
pub trait TopicPayload: Debug + ZeroCopySend + 'static {
    const TOPIC: Topic;
    const QOS: Qos;
    /// Whether the topic takes one live publisher per instance (see the
    /// module docs); [`IpcConfig::publisher`] refuses a second one.
    const SINGLE_WRITER: bool = true;
}

/// Scans and their ground truth travel in step (truth pairs with scan by
/// `seq`), so they share one QoS.
const STREAM_QOS: Qos = Qos {
    buffer: 64,
    history: 0,
    max_subscribers: 8,
    max_publishers: 2,
};

impl TopicPayload for ScanMsg {
    const TOPIC: Topic = Topic::Scan;
    const QOS: Qos = STREAM_QOS;
}

impl TopicPayload for TruthMsg {
    const TOPIC: Topic = Topic::Truth;
    const QOS: Qos = STREAM_QOS;
}

/// Occupancy samples are 128 KiB (two full-size grids): the publisher's
/// segment holds about `max_subscribers × buffer` of them and is part of the
/// filter's (memory-locked) RSS, so the buffer is 16 — 16 ms of a
/// descheduled reader at 1 kHz — not the scan topic's 64.
impl TopicPayload for OccupancyMsg {
    const TOPIC: Topic = Topic::Occupancy;
    const QOS: Qos = Qos {
        buffer: 16,
        history: 0,
        max_subscribers: 8,
        max_publishers: 2,
    };
}

/// Weights: a late-starting filter must still get the latest snapshot, hence
/// a history of one; snapshots are ~1 MB, so buffers stay small.
impl TopicPayload for WeightsMsg {
    const TOPIC: Topic = Topic::Weights;
    const QOS: Qos = Qos {
        buffer: 2,
        history: 1,
        max_subscribers: 4,
        max_publishers: 2,
    };
}

/// Status: one small sample a second from each role process; a late
/// reader gets each writer's latest.
impl TopicPayload for StatusMsg {
    const TOPIC: Topic = Topic::Status;
    const QOS: Qos = Qos {
        buffer: 16,
        history: 1,
        max_subscribers: 8,
        max_publishers: 8,
    };
    const SINGLE_WRITER: bool = false;
}

/// Everything that decides which pipeline a process joins.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcConfig {
    /// The `<instance>` of `deeptrack/<instance>/<topic>`.
    pub instance: String,
    /// iceoryx2 file prefix; `None` keeps iceoryx2's default (`iox2_`).
    pub prefix: Option<String>,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            instance: "default".into(),
            prefix: None,
        }
    }
}

// Not a doc comment: a flattened struct's doc comment becomes the `--help`
// description of a command that has none of its own, and this one would
// read as the whole program's. These are the flags every process shares:
// which pipeline (an [`IpcConfig`]) it joins.
#[derive(Debug, Clone, clap::Args)]
pub struct IpcArgs {
    /// Pipeline instance: services are named deeptrack/<INSTANCE>/<topic>.
    // The comment above is `--help` text, where `<INSTANCE>` is a placeholder
    // as clap prints them, not HTML (backticks would show in the help).
    #[allow(rustdoc::invalid_html_tags)]
    #[arg(long, default_value = "default", env = "DEEPTRACK_INSTANCE")]
    pub instance: String,
    /// iceoryx2 shared-memory file prefix (isolates whole test runs; default: that of the
    /// launcher running the instance, else iceoryx2's own).
    #[arg(long, env = "DEEPTRACK_IOX2_PREFIX")]
    pub iox2_prefix: Option<String>,
}

impl From<&IpcArgs> for IpcConfig {
    fn from(a: &IpcArgs) -> Self {
        Self {
            instance: a.instance.clone(),
            // Without a prefix, the one of a launcher running the instance.
            prefix: a
                .iox2_prefix
                .clone()
                .or_else(|| crate::instances::lookup(&a.instance).map(|r| r.prefix)),
        }
    }
}

/// Why talking to iceoryx2 failed.
#[derive(Debug, Error)]
pub enum IpcError {
    /// The instance, topic or node name does not form a valid iceoryx2 name.
    #[error("Unable to use the name {name:?} since it is not a valid iceoryx2 {what} name")]
    InvalidName { what: &'static str, name: String },
    /// The prefix is not a valid file name.
    #[error("Unable to use the iceoryx2 prefix {0:?} since it is not a valid file name")]
    InvalidPrefix(String),
    /// iceoryx2 refused to create the node.
    #[error("Unable to create the iceoryx2 node {name:?} since {source}")]
    Node {
        name: String,
        #[source]
        source: iceoryx2::node::NodeCreationFailure,
    },
    /// The publish-subscribe service exists with an incompatible type or QoS,
    /// or could not be created.
    #[error("Unable to open the service {service} since {source}")]
    PubSub {
        service: String,
        #[source]
        source: iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
    },
    /// The event service could not be opened or created.
    #[error("Unable to open the event service {service} since {source}")]
    Event {
        service: String,
        #[source]
        source: iceoryx2::service::builder::event::EventOpenOrCreateError,
    },
    /// The service has as many subscribers as its QoS allows, or the
    /// subscriber's resources could not be allocated.
    #[error("Unable to subscribe to {service} since {source}")]
    Subscriber {
        service: String,
        #[source]
        source: SubscriberCreateError,
    },
    /// The service has as many publishers as its QoS allows, or the
    /// publisher's data segment could not be created.
    #[error("Unable to publish on {service} since {source}")]
    Publisher {
        service: String,
        #[source]
        source: PublisherCreateError,
    },
    /// The event service has as many listeners as it allows, or the
    /// listener could not be created.
    #[error("Unable to listen on the event service {service} since {source}")]
    Listener {
        service: String,
        #[source]
        source: ListenerCreateError,
    },
    /// Another live process already publishes on a single-writer topic.
    #[error(
        "Unable to publish on {service} since {holder} already publishes on it: one writer per instance (stop it, or use another --instance)"
    )]
    SecondWriter { service: String, holder: String },
    /// iceoryx2's node registry could not be read (permissions, a signal).
    #[error("Unable to read the iceoryx2 node list since {source}")]
    NodeList {
        #[source]
        source: iceoryx2::node::NodeListFailure,
    },
    /// The event service has as many notifiers as it allows.
    #[error("Unable to notify on the event service {service} since {source}")]
    Notifier {
        service: String,
        #[source]
        source: NotifierCreateError,
    },
}

impl IpcConfig {
    /// `deeptrack/<instance>/<topic>`.
    pub fn service_path(&self, topic: Topic) -> String {
        format!("deeptrack/{}/{}", self.instance, topic.name())
    }

    fn service_name(&self, topic: Topic) -> Result<ServiceName, IpcError> {
        let path = self.service_path(topic);
        ServiceName::new(&path).map_err(|_| IpcError::InvalidName {
            what: "service",
            name: path,
        })
    }

    /// The iceoryx2 configuration: the defaults plus the prefix. Built from
    /// `Config::default()` rather than the global config so that no config
    /// file is searched for (and no warning printed).
    pub fn iceoryx_config(&self) -> Result<Config, IpcError> {
        let mut cfg = Config::default();
        if let Some(prefix) = &self.prefix {
            cfg.global.prefix = FileName::new(prefix.as_bytes())
                .map_err(|_| IpcError::InvalidPrefix(prefix.clone()))?;
        }
        Ok(cfg)
    }

    /// A node named `name` in this configuration.
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>, IpcError> {
        set_log_level_from_env_or(LogLevel::Warn);
        let node_name: NodeName = name.try_into().map_err(|_| IpcError::InvalidName {
            what: "node",
            name: name.into(),
        })?;
        NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .config(&self.iceoryx_config()?)
            .create::<ipc::Service>()
            .map_err(|source| IpcError::Node {
                name: name.into(),
                source,
            })
    }

    /// The pub/sub service of `T`'s topic, with the topic's QoS.
    pub fn open<T: TopicPayload>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<publish_subscribe::PortFactory<ipc::Service, T, ()>, IpcError> {
        let q = T::QOS;
        node.service_builder(&self.service_name(T::TOPIC)?)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(q.buffer)
            .history_size(q.history)
            .max_subscribers(q.max_subscribers)
            .max_publishers(q.max_publishers)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|source| IpcError::PubSub {
                service: self.service_path(T::TOPIC),
                source,
            })
    }

    /// A subscriber to `T`'s topic. The port keeps the service open, so the
    /// factory [`Self::open`] returns need not be kept.
    pub fn subscriber<T: TopicPayload>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
        self.open::<T>(node)?
            .subscriber_builder()
            .create()
            .map_err(|source| IpcError::Subscriber {
                service: self.service_path(T::TOPIC),
                source,
            })
    }

    /// A publisher on `T`'s topic. On a single-writer topic, the
    /// publishers of dead processes are cleaned up first (a restarted role
    /// takes its predecessor's place) and a publisher of another live
    /// process makes this one fail with [`IpcError::SecondWriter`].
    pub fn publisher<T: TopicPayload>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<Publisher<ipc::Service, T, ()>, IpcError> {
        if T::SINGLE_WRITER {
            node.try_cleanup_dead_nodes();
        }
        let service = self.open::<T>(node)?;
        let publisher =
            service
                .publisher_builder()
                .create()
                .map_err(|source| IpcError::Publisher {
                    service: self.service_path(T::TOPIC),
                    source,
                })?;
        if T::SINGLE_WRITER {
            let mut others = Vec::new();
            service.dynamic_config().list_publishers(|p| {
                if p.node_id != *node.id() {
                    others.push(p.node_id);
                }
                CallbackProgression::Continue
            });
            if let Some(holder) = self.live_holder(&others) {
                return Err(IpcError::SecondWriter {
                    service: self.service_path(T::TOPIC),
                    holder,
                });
            }
        }
        Ok(publisher)
    }

    /// Describes the first of `nodes` that belongs to a live process
    /// ("pid 4242 (filter_process)"), `None` if all of them are dead (their
    /// ports are stale until cleaned up; a dead writer holds nothing).
    fn live_holder(&self, nodes: &[UniqueNodeId]) -> Option<String> {
        match self.owners(nodes) {
            Ok(owners) => owners.into_iter().find(|o| o.alive).map(|o| o.to_string()),
            // Unable to tell who is alive: better refuse a writer that may
            // be a second one than interleave two streams silently.
            Err(e) => Some(format!("another node ({e})")),
        }
    }

    /// The processes behind `nodes`, in their order, from iceoryx2's node
    /// registry (not read for no nodes). A node missing from the registry
    /// counts as dead.
    pub fn owners(&self, nodes: &[UniqueNodeId]) -> Result<Vec<PortOwner>, IpcError> {
        if nodes.is_empty() {
            return Ok(Vec::new());
        }
        let mut owners: Vec<PortOwner> = nodes
            .iter()
            .map(|id| PortOwner {
                node_id: id.to_string(),
                alive: false,
                process: None,
            })
            .collect();
        let config = self.iceoryx_config()?;
        Node::<ipc::Service>::list(&config, |state| {
            let (view_id, alive, details) = match &state {
                NodeState::Alive(view) => (*view.id(), true, view.details().as_ref()),
                NodeState::Dead(view) => (*view.id(), false, view.details().as_ref()),
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                    return CallbackProgression::Continue;
                }
            };
            for (id, owner) in nodes.iter().zip(owners.iter_mut()) {
                if *id == view_id {
                    owner.alive = alive;
                    owner.process = details.map(|d| OwnerProcess {
                        pid: d.process_id().value(),
                        executable: d.executable().to_string(),
                        node_name: d.name().to_string(),
                    });
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|source| IpcError::NodeList { source })?;
        Ok(owners)
    }

    /// The payload type name of `T`'s topic and the nodes of its
    /// publishers and of its subscribers (opening the service, creating no
    /// port).
    fn port_nodes<T: TopicPayload>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<(String, Vec<UniqueNodeId>, Vec<UniqueNodeId>), IpcError> {
        let service = self.open::<T>(node)?;
        let (mut publishers, mut subscribers) = (Vec::new(), Vec::new());
        let dynamic = service.dynamic_config();
        dynamic.list_publishers(|p| {
            publishers.push(p.node_id);
            CallbackProgression::Continue
        });
        dynamic.list_subscribers(|s| {
            subscribers.push(s.node_id);
            CallbackProgression::Continue
        });
        let payload = &service.static_config().message_type_details().payload;
        Ok((payload.type_name().to_string(), publishers, subscribers))
    }

    /// Who publishes and who subscribes on `T`'s topic.
    pub fn topic_ports<T: TopicPayload>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<TopicPorts, IpcError> {
        let (payload_type, publishers, subscribers) = self.port_nodes::<T>(node)?;
        Ok(TopicPorts {
            payload_type,
            publishers: self.owners(&publishers)?,
            subscribers: self.owners(&subscribers)?,
        })
    }

    /// How many live processes publish on `T`'s topic: what a reader that
    /// has received nothing yet tells its user ([`PublisherWatch`]).
    pub fn live_publishers<T: TopicPayload>(
        &self,
        node: &Node<ipc::Service>,
    ) -> Result<usize, IpcError> {
        let (_, publishers, _) = self.port_nodes::<T>(node)?;
        Ok(self.owners(&publishers)?.iter().filter(|o| o.alive).count())
    }

    /// A listener on the wake-up event service of `topic`.
    pub fn listener(
        &self,
        node: &Node<ipc::Service>,
        topic: Topic,
    ) -> Result<Listener<ipc::Service>, IpcError> {
        self.open_event(node, topic)?
            .listener_builder()
            .create()
            .map_err(|source| IpcError::Listener {
                service: self.service_path(topic),
                source,
            })
    }

    /// A notifier on the wake-up event service of `topic`.
    pub fn notifier(
        &self,
        node: &Node<ipc::Service>,
        topic: Topic,
    ) -> Result<Notifier<ipc::Service>, IpcError> {
        self.open_event(node, topic)?
            .notifier_builder()
            .create()
            .map_err(|source| IpcError::Notifier {
                service: self.service_path(topic),
                source,
            })
    }

    /// The wake-up event service that goes with `topic`.
    pub fn open_event(
        &self,
        node: &Node<ipc::Service>,
        topic: Topic,
    ) -> Result<event::PortFactory<ipc::Service>, IpcError> {
        node.service_builder(&self.service_name(topic)?)
            .event()
            .open_or_create()
            .map_err(|source| IpcError::Event {
                service: self.service_path(topic),
                source,
            })
    }
}

/// The process behind a port, as iceoryx2's node registry describes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PortOwner {
    /// The iceoryx2 node that created the port.
    pub node_id: String,
    /// Whether its process still runs: a dead process's ports stay listed
    /// until the next opener cleans them up.
    pub alive: bool,
    /// `None` when the registry holds no readable details of the node.
    pub process: Option<OwnerProcess>,
}

/// What the node registry records about a node's process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OwnerProcess {
    /// As the kernel counts it (`pid_t`).
    pub pid: i32,
    /// The executable's file name.
    pub executable: String,
    /// The node's name (the role's part, e.g. `filter_step`).
    pub node_name: String,
}

impl core::fmt::Display for PortOwner {
    /// "pid 4242 (filter_process)", "node `<id>`" without details, and
    /// " (dead)" after a process that is gone.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match &self.process {
            Some(p) => write!(f, "pid {} ({})", p.pid, p.executable)?,
            None => write!(f, "node {}", self.node_id)?,
        }
        if !self.alive {
            write!(f, " (dead)")?;
        }
        Ok(())
    }
}

/// The ports of one pub/sub topic and the processes behind them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicPorts {
    /// The payload's iceoryx2 type name (`deeptrack::OccupancyMsg`).
    pub payload_type: String,
    pub publishers: Vec<PortOwner>,
    pub subscribers: Vec<PortOwner>,
}

/// Tells a reader's user once, on stderr, that nothing publishes on the
/// topic of `T` it waits on ("no publisher on deeptrack/x/occupancy yet"),
/// a second after it started without a sample, instead of waiting silently.
/// Looks at most once a second until a sample arrives or it has spoken.
#[derive(Debug)]
pub struct PublisherWatch<T: TopicPayload> {
    cfg: IpcConfig,
    next_check: std::time::Instant,
    settled: bool,
    topic: core::marker::PhantomData<T>,
}

impl<T: TopicPayload> PublisherWatch<T> {
    /// How long a reader waits for a first sample before looking.
    pub const GRACE: core::time::Duration = core::time::Duration::from_secs(1);

    /// Starts the grace period for `T`'s topic of `cfg` now.
    pub fn new(cfg: &IpcConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            next_check: std::time::Instant::now() + Self::GRACE,
            settled: false,
            topic: core::marker::PhantomData,
        }
    }

    /// Call at every wake-up, with whether a sample has arrived yet;
    /// prints the notice when it is due and nothing publishes.
    pub fn check(&mut self, node: &Node<ipc::Service>, received: bool) -> Result<(), IpcError> {
        self.settled |= received;
        let now = std::time::Instant::now();
        if self.settled || now < self.next_check {
            return Ok(());
        }
        self.next_check = now + Self::GRACE;
        if self.cfg.live_publishers::<T>(node)? == 0 {
            runtime::log_line!("no publisher on {} yet", self.cfg.service_path(T::TOPIC));
            self.settled = true;
        }
        Ok(())
    }
}

/// Waits at most `timeout` for a notification on `listener`. A signal that
/// interrupts the wait (SIGINT/SIGTERM for [`runtime::shutdown::Shutdown`])
/// counts as a wake-up: the caller checks its stop flag next.
pub fn wait_for_notification(
    listener: &iceoryx2::port::listener::Listener<ipc::Service>,
    timeout: core::time::Duration,
) -> Result<(), iceoryx2::port::listener::ListenerWaitError> {
    use iceoryx2::port::listener::ListenerWaitError;
    match listener.timed_wait(|_| {}, timeout) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(e),
    }
}

/// A scan sample loaned from `publisher` with every byte zeroed — a valid
/// [`ScanMsg`] (integers and floats only; a zero pose is "no pose") — for
/// the caller to fill field by field and send. Every scan publisher (the
/// simulator, replay, the ROS 2 bridge) starts from this, so no field is
/// ever left holding an older scan's bytes.
pub fn loan_zeroed_scan(
    publisher: &Publisher<ipc::Service, ScanMsg, ()>,
) -> Result<SampleMut<ipc::Service, ScanMsg, ()>, LoanError> {
    let mut sample = publisher.loan_uninit()?;
    // SAFETY: the slot is exclusively ours, aligned and sized for a
    // ScanMsg, and all-zero bytes are a valid ScanMsg, so once zeroed it is
    // initialised.
    unsafe {
        sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
        Ok(sample.assume_init())
    }
}

/// Removes every `/dev/shm` file that starts with `prefix`; returns how many.
/// For tests and the launcher after all processes of a prefix have exited.
pub fn remove_shm_files(prefix: &str) -> std::io::Result<usize> {
    let mut removed = 0;
    for entry in std::fs::read_dir("/dev/shm")? {
        let entry = entry?;
        if entry.file_name().to_string_lossy().starts_with(prefix) {
            std::fs::remove_file(entry.path())?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// Lists the `/dev/shm` files that start with `prefix`.
pub fn shm_files(prefix: &str) -> std::io::Result<Vec<String>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/dev/shm")? {
        let name = entry?.file_name().to_string_lossy().into_owned();
        if name.starts_with(prefix) {
            out.push(name);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::ScanMsg;

    fn unique_config(tag: &str) -> IpcConfig {
        IpcConfig {
            instance: format!("{tag}_{}", std::process::id()),
            prefix: Some(format!("dtu_{tag}_{}_", std::process::id())),
        }
    }

    #[test]
    fn service_names_follow_the_scheme() {
        let c = IpcConfig {
            instance: "robot7".into(),
            prefix: None,
        };
        assert_eq!(
            c.service_path(Topic::Occupancy),
            "deeptrack/robot7/occupancy"
        );
    }

    #[test]
    fn pubsub_round_trip_in_place() {
        let cfg = unique_config("ipc_rt");
        {
            let node = cfg.node("ipc_test").unwrap();
            let publisher = cfg.publisher::<ScanMsg>(&node).unwrap();
            let subscriber = cfg.subscriber::<ScanMsg>(&node).unwrap();
            let mut sample = publisher.loan_uninit().unwrap();
            let p = sample.payload_mut().as_mut_ptr();
            // SAFETY: every field the subscriber reads is written before send.
            unsafe {
                (*p).seq = 42;
                (*p).beam_count = 3;
                (&mut (*p).ranges)[..3].copy_from_slice(&[1.0, 2.0, f32::INFINITY]);
                sample.assume_init().send().unwrap();
            }
            let got = subscriber.receive().unwrap().expect("one sample");
            assert_eq!(got.seq, 42);
            assert_eq!(got.ranges(), &[1.0, 2.0, f32::INFINITY]);
        }
        let prefix = cfg.prefix.unwrap();
        remove_shm_files(&prefix).unwrap();
        assert!(shm_files(&prefix).unwrap().is_empty());
    }

    #[test]
    fn a_port_beyond_the_topics_qos_is_refused_naming_the_service() {
        let cfg = unique_config("ipc_max");
        {
            let node = cfg.node("ipc_test").unwrap();
            let max = WeightsMsg::QOS.max_subscribers;
            let _allowed: Vec<_> = (0..max)
                .map(|_| cfg.subscriber::<WeightsMsg>(&node).unwrap())
                .collect();
            let err = cfg.subscriber::<WeightsMsg>(&node).unwrap_err();
            assert!(matches!(err, IpcError::Subscriber { .. }), "{err:?}");
            let service = cfg.service_path(Topic::Weights);
            assert!(
                err.to_string()
                    .starts_with(&format!("Unable to subscribe to {service} since ")),
                "{err}"
            );

            let max = WeightsMsg::QOS.max_publishers;
            let _allowed: Vec<_> = (0..max)
                .map(|_| cfg.publisher::<WeightsMsg>(&node).unwrap())
                .collect();
            let err = cfg.publisher::<WeightsMsg>(&node).unwrap_err();
            assert!(matches!(err, IpcError::Publisher { .. }), "{err:?}");

            // One listener and one notifier per event service is well within
            // iceoryx2's defaults.
            let listener = cfg.listener(&node, Topic::Weights).unwrap();
            let notifier = cfg.notifier(&node, Topic::Weights).unwrap();
            notifier.notify().unwrap();
            let mut woken = 0;
            listener.try_wait(|_| woken += 1).unwrap();
            assert_eq!(woken, 1);
        }
        remove_shm_files(&cfg.prefix.unwrap()).unwrap();
    }

    #[test]
    fn a_second_writer_on_a_single_writer_topic_is_refused_naming_the_first() {
        let cfg = unique_config("ipc_one");
        {
            let first = cfg.node("writer_one").unwrap();
            let second = cfg.node("writer_two").unwrap();
            let held = cfg.publisher::<ScanMsg>(&first).unwrap();
            let err = cfg.publisher::<ScanMsg>(&second).unwrap_err();
            assert!(matches!(err, IpcError::SecondWriter { .. }), "{err:?}");
            let text = err.to_string();
            let service = cfg.service_path(Topic::Scan);
            assert!(
                text.starts_with(&format!(
                    "Unable to publish on {service} since pid {} (",
                    std::process::id()
                )),
                "{text}"
            );
            // Status takes a writer per role.
            let _a = cfg.publisher::<StatusMsg>(&first).unwrap();
            let _b = cfg.publisher::<StatusMsg>(&second).unwrap();
            // Once the first writer is gone, the topic is free again.
            drop(held);
            let _taken_over = cfg.publisher::<ScanMsg>(&second).unwrap();
        }
        remove_shm_files(&cfg.prefix.unwrap()).unwrap();
    }

    #[test]
    fn topic_ports_name_the_processes_behind_them() {
        let cfg = unique_config("ipc_ports");
        {
            let node = cfg.node("ports_test").unwrap();
            assert_eq!(cfg.live_publishers::<ScanMsg>(&node).unwrap(), 0);
            let _subscriber = cfg.subscriber::<ScanMsg>(&node).unwrap();
            let _publisher = cfg.publisher::<ScanMsg>(&node).unwrap();
            assert_eq!(cfg.live_publishers::<ScanMsg>(&node).unwrap(), 1);
            let ports = cfg.topic_ports::<ScanMsg>(&node).unwrap();
            assert_eq!(ports.payload_type, "deeptrack::ScanMsg");
            for owners in [&ports.publishers, &ports.subscribers] {
                assert_eq!(owners.len(), 1, "{ports:?}");
                let owner = &owners[0];
                assert!(owner.alive, "{owner:?}");
                let process = owner.process.as_ref().expect("the node's details");
                assert_eq!(i64::from(process.pid), i64::from(std::process::id()));
                assert_eq!(process.node_name, "ports_test");
                assert!(
                    owner
                        .to_string()
                        .starts_with(&format!("pid {} (", process.pid))
                );
            }
        }
        remove_shm_files(&cfg.prefix.unwrap()).unwrap();
    }

    #[test]
    fn bad_names_are_reported() {
        let cfg = IpcConfig {
            instance: "x".into(),
            prefix: Some("a/b".into()),
        };
        assert!(matches!(
            cfg.iceoryx_config(),
            Err(IpcError::InvalidPrefix(_))
        ));
    }
}
