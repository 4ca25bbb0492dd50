//! `deeptrack topic list|info|echo|hz|bw`: the pipeline's topics as
//! robotics users know them from `ros2 topic`. Plain subscribers: they never
//! disturb the filter (a slow reader only loses its own oldest samples).
//! A reader that has received nothing a second after it started says
//! whether anything publishes ([`PublisherWatch`]).
//!
//! One module per tool: `ports` (`list`, `info`), `echo`, `meter` (`hz`,
//! `bw`); `header` holds what they know of each message type. `echo`, `hz`
//! and `bw` read a robot on another host with `--zenoh ENDPOINT --robot
//! NAME` ([`crate::remote`]).

mod echo;
mod header;
mod meter;
mod ports;

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use common::ipc::{IpcArgs, IpcConfig, PublisherWatch, Topic};
use common::msg::{OccupancyMsg, ScanMsg, StatusMsg, TruthMsg, WeightsMsg};
use runtime::shutdown::Shutdown;

use crate::remote::{Mirror, RemoteArgs};

use echo::echo;
use header::Header;
use meter::{Report, measure};
use ports::{info, list};

#[derive(Debug, Subcommand)]
pub enum TopicCommand {
    /// List the topics of --instance, one service name per line.
    List {
        #[command(flatten)]
        ipc: IpcArgs,
        /// Show every instance, not only --instance.
        #[arg(long)]
        all: bool,
        /// Add each topic's payload type.
        #[arg(short = 't', long = "show-types")]
        types: bool,
    },
    /// Who publishes and subscribes on a topic (pid, executable, node), its
    /// QoS and its payload size.
    Info(InfoArgs),
    /// Print each message's header fields (not the arrays), one line per
    /// message: `name=value` pairs, or JSON with --json.
    Echo(EchoArgs),
    /// Measure a topic's rate, sequence gaps and end-to-end age: every
    /// second over the last --window messages until Ctrl-C, or once over
    /// --seconds.
    Hz(MeterArgs),
    /// Measure a topic's bandwidth: payload size × rate. Samples are
    /// fixed-size, so every message transfers the whole payload, whatever
    /// part of it is used.
    Bw(MeterArgs),
}

#[derive(Debug, Args)]
pub struct InfoArgs {
    pub topic: Topic,
    #[command(flatten)]
    pub ipc: IpcArgs,
}

#[derive(Debug, Args)]
pub struct EchoArgs {
    pub topic: Topic,
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub remote: RemoteArgs,
    /// Stop after this many messages (0 = until Ctrl-C).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub count: u64,
    /// Print only this header field (repeatable, in the order given).
    #[arg(long = "field", value_name = "NAME")]
    pub fields: Vec<String>,
    /// One JSON object per line instead of `name=value` pairs.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct MeterArgs {
    pub topic: Topic,
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub remote: RemoteArgs,
    /// Measure once over this many seconds and print one line (default:
    /// a line every second until Ctrl-C). Keeps every arrival of the run.
    #[arg(long, allow_negative_numbers = true)]
    pub seconds: Option<f64>,
    /// Messages the every-second line is computed over.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1000)]
    pub window: usize,
}

/// Runs `$f::<message type of $topic>($args)`.
macro_rules! for_topic {
    ($topic:expr, $f:ident ( $($arg:expr),* )) => {
        match $topic {
            Topic::Scan => $f::<ScanMsg>($($arg),*),
            Topic::Truth => $f::<TruthMsg>($($arg),*),
            Topic::Occupancy => $f::<OccupancyMsg>($($arg),*),
            Topic::Weights => $f::<WeightsMsg>($($arg),*),
            Topic::Status => $f::<StatusMsg>($($arg),*),
        }
    };
}

pub fn run(cmd: TopicCommand) -> Result<()> {
    match cmd {
        TopicCommand::List { ipc, all, types } => list(&IpcConfig::from(&ipc), all, types),
        TopicCommand::Info(a) => for_topic!(a.topic, info(&IpcConfig::from(&a.ipc))),
        TopicCommand::Echo(mut a) => {
            let _mirror = Mirror::start(&a.remote, &[a.topic], &mut a.ipc)?;
            for_topic!(a.topic, echo(&a))
        }
        TopicCommand::Hz(mut a) => {
            let _mirror = Mirror::start(&a.remote, &[a.topic], &mut a.ipc)?;
            for_topic!(a.topic, measure(&a, Report::Rate))
        }
        TopicCommand::Bw(mut a) => {
            let _mirror = Mirror::start(&a.remote, &[a.topic], &mut a.ipc)?;
            for_topic!(a.topic, measure(&a, Report::Bandwidth))
        }
    }
}

/// Subscribes to `T`'s topic and calls `on_message` for every sample until
/// it returns false or an error, the deadline passes or the process is told
/// to stop; `on_wake` at every wake-up (at least every 50 ms).
fn subscribe<T: Header>(
    ipc: &IpcArgs,
    deadline: Option<Instant>,
    mut on_message: impl FnMut(&T) -> Result<bool>,
    mut on_wake: impl FnMut(Instant) -> Result<()>,
) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let cfg = IpcConfig::from(ipc);
    let node = cfg.node("deeptrack_topic")?;
    let subscriber = cfg.subscriber::<T>(&node)?;
    let listener = cfg.listener(&node, T::TOPIC)?;
    let mut watch = PublisherWatch::<T>::new(&cfg);
    let mut received = false;
    loop {
        while let Some(sample) = subscriber.receive().context("Unable to receive a sample")? {
            received = true;
            if !on_message(&sample)? {
                return Ok(());
            }
        }
        let now = Instant::now();
        if deadline.is_some_and(|d| now >= d) || shutdown.requested() {
            return Ok(());
        }
        on_wake(now)?;
        watch.check(&node, received)?;
        // Wakes on the publisher's notification; the timeout also covers
        // publishers that don't notify.
        common::ipc::wait_for_notification(&listener, Duration::from_millis(50))
            .context("Unable to wait for a notification")?;
    }
}
