//! `deeptrack topic list|info|echo|hz|bw`: the pipeline's topics as
//! robotics users know them from `ros2 topic`. Plain subscribers: they never
//! disturb the filter (a slow reader only loses its own oldest samples).
//! A reader that has received nothing a second after it started says
//! whether anything publishes ([`PublisherWatch`]).

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use common::ipc::{IpcArgs, IpcConfig, PortOwner, PublisherWatch, Topic, TopicPayload};
use common::msg::{OccupancyMsg, ScanMsg, ScanRejection, StatusMsg, TruthMsg, WeightsMsg};
use iceoryx2::prelude::*;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;
use runtime::clock::now_ns;
use runtime::shutdown::Shutdown;
use serde_json::{Value, json};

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
    /// Measure once over this many seconds and print one line (default:
    /// a line every second until Ctrl-C). Keeps every arrival of the run.
    #[arg(long, allow_negative_numbers = true)]
    pub seconds: Option<f64>,
    /// Messages the every-second line is computed over.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1000)]
    pub window: usize,
}

/// One header field: its name and how to read it from a message. One
/// table per message type, so `--field` is checked before anything is
/// received and the output follows the table's order.
type Field<T> = (&'static str, fn(&T) -> Value);

/// What the topic tools know how to say about a message.
trait Header: TopicPayload + Sized {
    const FIELDS: &'static [Field<Self>];
    /// Sequence number (the version, for weights), counted per writer.
    fn seq(&self) -> u64;
    /// Which writer the message comes from, on topics with several
    /// (status); sequence gaps are counted per writer.
    fn writer(&self) -> u64 {
        0
    }
    /// When the data was taken, if the message says.
    fn stamp_ns(&self) -> Option<u64>;
}

fn hex(id: u64) -> Value {
    json!(format!("{id:016x}"))
}

/// An `f32` as the decimal it was written as (50.01, not the
/// 50.00943374633789 of its widening to `f64`).
fn short(x: f32) -> Value {
    x.to_string()
        .parse::<f64>()
        .ok()
        .and_then(serde_json::Number::from_f64)
        .map_or(Value::Null, Value::Number)
}

impl Header for ScanMsg {
    const FIELDS: &'static [Field<Self>] = &[
        ("seq", |m| json!(m.seq)),
        ("stamp_ns", |m| json!(m.stamp_ns)),
        ("episode", |m| json!(m.episode)),
        ("reset", |m| json!(m.is_reset())),
        ("beam_count", |m| json!(m.beam_count)),
        ("angle_min", |m| short(m.angle_min)),
        ("angle_increment", |m| short(m.angle_increment)),
        ("range_min", |m| short(m.range_min)),
        ("range_max", |m| short(m.range_max)),
        ("scan_time", |m| short(m.scan_time)),
    ];
    fn seq(&self) -> u64 {
        self.seq
    }
    fn stamp_ns(&self) -> Option<u64> {
        Some(self.stamp_ns)
    }
}

impl Header for TruthMsg {
    const FIELDS: &'static [Field<Self>] = &[
        ("seq", |m| json!(m.seq)),
        ("stamp_ns", |m| json!(m.stamp_ns)),
        ("episode", |m| json!(m.episode)),
        ("width", |m| json!(m.geometry.width)),
        ("height", |m| json!(m.geometry.height)),
        ("resolution", |m| short(m.geometry.resolution)),
        ("objects", |m| json!(m.object_count)),
    ];
    fn seq(&self) -> u64 {
        self.seq
    }
    fn stamp_ns(&self) -> Option<u64> {
        Some(self.stamp_ns)
    }
}

impl Header for OccupancyMsg {
    const FIELDS: &'static [Field<Self>] = &[
        ("run_id", |m| hex(m.run_id)),
        ("seq", |m| json!(m.seq)),
        ("scan_stamp_ns", |m| json!(m.scan_stamp_ns)),
        ("publish_stamp_ns", |m| json!(m.publish_stamp_ns)),
        ("episode", |m| json!(m.episode)),
        ("weights_version", |m| json!(m.weights_version)),
        ("weights_run_id", |m| hex(m.weights_run_id)),
        ("compute_us", |m| json!(m.compute_ns as f64 / 1e3)),
        ("width", |m| json!(m.geometry.width)),
        ("height", |m| json!(m.geometry.height)),
        ("predict_ahead", |m| json!(m.predict_ahead)),
    ];
    fn seq(&self) -> u64 {
        self.seq
    }
    fn stamp_ns(&self) -> Option<u64> {
        Some(self.scan_stamp_ns)
    }
}

impl Header for WeightsMsg {
    const FIELDS: &'static [Field<Self>] = &[
        ("run_id", |m| hex(m.run_id)),
        ("version", |m| json!(m.version)),
        ("iteration", |m| json!(m.iteration)),
        ("loss", |m| short(m.loss)),
        ("checksum", |m| json!(m.checksum)),
        ("parameter_count", |m| json!(m.parameter_count)),
        ("width", |m| json!(m.geometry.width)),
        ("height", |m| json!(m.geometry.height)),
    ];
    fn seq(&self) -> u64 {
        self.version
    }
    fn stamp_ns(&self) -> Option<u64> {
        None
    }
}

impl Header for StatusMsg {
    const FIELDS: &'static [Field<Self>] = &[
        ("role", |m| json!(m.role().map_or("unknown", |r| r.name()))),
        ("state", |m| {
            json!(m.state().map_or("unknown", |s| s.name()))
        }),
        ("pid", |m| json!(m.pid)),
        ("run_id", |m| hex(m.run_id)),
        ("seq", |m| json!(m.seq)),
        ("stamp_ns", |m| json!(m.stamp_ns)),
        ("realtime", |m| json!(m.realtime == 1)),
        ("window_s", |m| json!(m.window_ns as f64 / 1e9)),
        ("rate_hz", |m| short(m.rate_hz)),
        ("total", |m| json!(m.total)),
        ("step_p50_us", |m| json!(m.step_p50_ns as f64 / 1e3)),
        ("step_p99_us", |m| json!(m.step_p99_ns as f64 / 1e3)),
        ("step_max_us", |m| json!(m.step_max_ns as f64 / 1e3)),
        ("misses", |m| json!(m.misses)),
        ("gaps", |m| json!(m.gaps)),
        ("resets", |m| json!(m.resets)),
        ("rejected", |m| json!(m.rejected())),
        ("rejections", |m| {
            let by_reason: serde_json::Map<String, Value> = ScanRejection::ALL
                .into_iter()
                .map(|r| (r.name().to_string(), json!(m.rejections[r.index()])))
                .collect();
            Value::Object(by_reason)
        }),
        ("stamps_flagged", |m| json!(m.stamps_flagged)),
        ("rejected_snapshots", |m| json!(m.rejected_snapshots)),
        ("weights_version", |m| json!(m.weights_version)),
        ("weights_run_id", |m| hex(m.weights_run_id)),
        ("log_lines_dropped", |m| json!(m.log_lines_dropped)),
    ];
    fn seq(&self) -> u64 {
        self.seq
    }
    fn writer(&self) -> u64 {
        self.run_id
    }
    fn stamp_ns(&self) -> Option<u64> {
        Some(self.stamp_ns)
    }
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
        TopicCommand::Echo(a) => for_topic!(a.topic, echo(&a)),
        TopicCommand::Hz(a) => for_topic!(a.topic, measure(&a, Report::Rate)),
        TopicCommand::Bw(a) => for_topic!(a.topic, measure(&a, Report::Bandwidth)),
    }
}

/// The deeptrack services of `cfg.instance` (every instance with `all`):
/// service name → payload type. A topic's pub/sub and event services
/// share the name, so each topic is one entry; the type comes from the
/// pub/sub one.
fn services(cfg: &IpcConfig, all: bool) -> Result<BTreeMap<String, Option<String>>> {
    let icfg = cfg.iceoryx_config()?;
    let wanted = if all {
        "deeptrack/".to_string()
    } else {
        format!("deeptrack/{}/", cfg.instance)
    };
    let mut found = BTreeMap::<String, Option<String>>::new();
    ipc::Service::list(&icfg, |s| {
        let name = s.static_details.name().to_string();
        if name.starts_with(&wanted) {
            let payload = match s.static_details.messaging_pattern() {
                MessagingPattern::PublishSubscribe(c) => {
                    Some(c.message_type_details().payload.type_name().to_string())
                }
                _ => None,
            };
            let entry = found.entry(name).or_default();
            if payload.is_some() {
                *entry = payload;
            }
        }
        CallbackProgression::Continue
    })
    .context("Unable to list the iceoryx2 services")?;
    Ok(found)
}

fn list(cfg: &IpcConfig, all: bool, types: bool) -> Result<()> {
    for (name, payload) in services(cfg, all)? {
        match (types, payload) {
            (true, Some(t)) => runtime::out_line!("{name} [{t}]")?,
            (true, None) => runtime::out_line!("{name} [event only]")?,
            (false, _) => runtime::out_line!("{name}")?,
        }
    }
    Ok(())
}

fn info<T: Header>(cfg: &IpcConfig) -> Result<()> {
    let node = cfg.node("deeptrack_topic")?;
    let ports = cfg.topic_ports::<T>(&node)?;
    let q = T::QOS;
    runtime::out_line!("topic: {}", cfg.service_path(T::TOPIC))?;
    runtime::out_line!("type: {}", ports.payload_type)?;
    runtime::out_line!(
        "payload: {} B per message (fixed-size samples)",
        size_of::<T>()
    )?;
    runtime::out_line!(
        "qos: buffer {}, history {}, max publishers {}, max subscribers {}, a full buffer drops its oldest sample",
        q.buffer,
        q.history,
        q.max_publishers,
        q.max_subscribers
    )?;
    for (what, owners) in [
        ("publishers", &ports.publishers),
        ("subscribers", &ports.subscribers),
    ] {
        runtime::out_line!("{what}: {}", owners.len())?;
        for owner in owners {
            runtime::out_line!("  {}", describe(owner))?;
        }
    }
    Ok(())
}

/// "pid 4242 (filter_process) node filter_step".
fn describe(owner: &PortOwner) -> String {
    match &owner.process {
        Some(p) => format!("{owner} node {}", p.node_name),
        None => owner.to_string(),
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

/// The fields `names` asks for, all of them if none.
fn select<T: Header>(names: &[String]) -> Result<Vec<&'static Field<T>>> {
    if names.is_empty() {
        return Ok(T::FIELDS.iter().collect());
    }
    names
        .iter()
        .map(|name| {
            T::FIELDS.iter().find(|(n, _)| n == name).with_context(|| {
                let known: Vec<&str> = T::FIELDS.iter().map(|(n, _)| *n).collect();
                format!(
                    "Unable to select --field {name} since {} messages have no such field (they have: {})",
                    T::TOPIC.name(),
                    known.join(", ")
                )
            })
        })
        .collect()
}

/// One message's fields as one line: `name=value` pairs (strings bare,
/// objects as JSON), or a JSON object.
fn format_fields<T: Header>(m: &T, fields: &[&Field<T>], as_json: bool) -> String {
    if as_json {
        let object: serde_json::Map<String, Value> = fields
            .iter()
            .map(|(name, read)| (name.to_string(), read(m)))
            .collect();
        return Value::Object(object).to_string();
    }
    let pairs: Vec<String> = fields
        .iter()
        .map(|(name, read)| match read(m) {
            Value::String(s) => format!("{name}={s}"),
            v => format!("{name}={v}"),
        })
        .collect();
    pairs.join(" ")
}

fn echo<T: Header>(a: &EchoArgs) -> Result<()> {
    let fields = select::<T>(&a.fields)?;
    let mut n = 0;
    subscribe::<T>(
        &a.ipc,
        None,
        |m| {
            runtime::out_line!("{}", format_fields(m, &fields, a.json))?;
            n += 1;
            Ok(a.count == 0 || n < a.count)
        },
        |_| Ok(()),
    )
}

/// What `measure` prints.
#[derive(Debug, Clone, Copy)]
enum Report {
    /// `topic hz`: rate, sequence gaps, age.
    Rate,
    /// `topic bw`: payload size × rate.
    Bandwidth,
}

/// The arrivals of one topic: all of them over `--seconds`, the last
/// `--window` in the every-second mode.
struct Meter {
    capacity: usize,
    /// Arrival time and age (µs, when the message carries a stamp).
    arrivals: VecDeque<(Instant, Option<u64>)>,
    /// Messages since the start, and since the last line.
    total: u64,
    fresh: u64,
    /// Sequence gaps since the start, per writer.
    gaps: u64,
    last_seq: HashMap<u64, u64>,
}

impl Meter {
    fn new(capacity: usize) -> Self {
        Self {
            capacity,
            arrivals: VecDeque::new(),
            total: 0,
            fresh: 0,
            gaps: 0,
            last_seq: HashMap::new(),
        }
    }

    fn record<T: Header>(&mut self, m: &T) {
        let age_us = m.stamp_ns().map(|s| now_ns().saturating_sub(s) / 1000);
        if let Some(prev) = self.last_seq.insert(m.writer(), m.seq())
            && m.seq() > prev.saturating_add(1)
        {
            self.gaps += m.seq() - prev - 1;
        }
        if self.arrivals.len() == self.capacity {
            self.arrivals.pop_front();
        }
        self.arrivals.push_back((Instant::now(), age_us));
        self.total += 1;
        self.fresh += 1;
    }

    /// Messages per second between the first and the last arrival kept;
    /// `None` with fewer than two (a rate needs an interval).
    fn rate_hz(&self) -> Option<f64> {
        let (first, last) = (self.arrivals.front()?.0, self.arrivals.back()?.0);
        let span = last.duration_since(first).as_secs_f64();
        (self.arrivals.len() >= 2 && span > 0.0).then(|| (self.arrivals.len() - 1) as f64 / span)
    }

    /// "age p50 120 us p99 300 us max 900 us" over the arrivals kept, "age
    /// n/a" for messages without a stamp (weights) or none yet.
    fn ages(&self) -> String {
        let mut ages: Vec<u64> = self.arrivals.iter().filter_map(|a| a.1).collect();
        if ages.is_empty() {
            return "age n/a".into();
        }
        ages.sort_unstable();
        let at = |q: f64| ages[((ages.len() - 1) as f64 * q).round() as usize];
        format!(
            "age p50 {} us p99 {} us max {} us",
            at(0.5),
            at(0.99),
            ages[ages.len() - 1]
        )
    }

    /// The figures of `report` for a payload of `size` bytes.
    fn figures(&self, report: Report, size: usize) -> String {
        let rate = self.rate_hz();
        match report {
            Report::Rate => format!(
                "rate {} Hz, seq gaps {}, {}",
                rate.map_or("n/a".into(), significant),
                self.gaps,
                self.ages()
            ),
            Report::Bandwidth => format!(
                "{}, {size} B per message, rate {} Hz",
                rate.map_or("n/a B/s".into(), |r| bytes_per_second(size as f64 * r)),
                rate.map_or("n/a".into(), significant)
            ),
        }
    }
}

/// Three significant digits below 10, one decimal above: 0.512, 9.87,
/// 99.8, 1000.0.
fn significant(x: f64) -> String {
    let decimals = if x >= 10.0 {
        1
    } else if x >= 1.0 {
        2
    } else {
        3
    };
    format!("{x:.decimals$}")
}

/// "13.12 MB/s" (decimal units, as network rates are given).
fn bytes_per_second(bps: f64) -> String {
    let (value, unit) = match bps {
        b if b >= 1e9 => (b / 1e9, "GB/s"),
        b if b >= 1e6 => (b / 1e6, "MB/s"),
        b if b >= 1e3 => (b / 1e3, "KB/s"),
        b => (b, "B/s"),
    };
    format!("{value:.2} {unit}")
}

/// `topic hz` and `topic bw`: one line after `--seconds`, or a line a
/// second over the last `--window` messages until Ctrl-C ("no new
/// messages" when none came in that second, as `ros2 topic hz` says).
fn measure<T: Header>(a: &MeterArgs, report: Report) -> Result<()> {
    let topic = T::TOPIC.name();
    let size = size_of::<T>();
    if let Some(seconds) = a.seconds {
        anyhow::ensure!(
            seconds.is_finite() && seconds > 0.0,
            "Unable to measure for --seconds {seconds} since it must be a positive number"
        );
        let start = Instant::now();
        let deadline = start + Duration::from_secs_f64(seconds);
        let mut meter = Meter::new(usize::MAX);
        subscribe::<T>(
            &a.ipc,
            Some(deadline),
            |m| {
                meter.record(m);
                Ok(true)
            },
            |_| Ok(()),
        )?;
        runtime::out_line!(
            "{topic}: {} messages in {:.1} s, {}",
            meter.total,
            start.elapsed().as_secs_f64(),
            meter.figures(report, size)
        )?;
        return Ok(());
    }
    anyhow::ensure!(
        a.window >= 2,
        "Unable to measure over --window {} since a rate needs at least 2 messages",
        a.window
    );
    let meter = std::cell::RefCell::new(Meter::new(a.window));
    let mut next_line = Instant::now() + Duration::from_secs(1);
    subscribe::<T>(
        &a.ipc,
        None,
        |m| {
            meter.borrow_mut().record(m);
            Ok(true)
        },
        |now| {
            if now < next_line {
                return Ok(());
            }
            next_line += Duration::from_secs(1);
            let mut meter = meter.borrow_mut();
            if meter.fresh == 0 {
                runtime::out_line!("{topic}: no new messages")?;
            } else {
                runtime::out_line!(
                    "{topic}: {} over {} messages",
                    meter.figures(report, size),
                    meter.arrivals.len()
                )?;
            }
            meter.fresh = 0;
            Ok(())
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_need_an_interval_and_ages_need_stamps() {
        let mut meter = Meter::new(10);
        assert_eq!(meter.rate_hz(), None);
        assert!(meter.figures(Report::Rate, 8).starts_with("rate n/a Hz"));
        let start = Instant::now();
        meter.arrivals.push_back((start, None));
        assert_eq!(meter.rate_hz(), None, "one message has no rate");
        meter
            .arrivals
            .push_back((start + Duration::from_millis(1000), None));
        let rate = meter.rate_hz().unwrap();
        assert!((rate - 1.0).abs() < 1e-9, "{rate}");
        assert_eq!(meter.ages(), "age n/a");
        assert_eq!(
            meter.figures(Report::Bandwidth, 2000),
            "2.00 KB/s, 2000 B per message, rate 1.00 Hz"
        );
    }

    #[test]
    fn floats_print_as_written_and_non_finite_ones_as_null() {
        assert_eq!(short(50.01).to_string(), "50.01");
        assert_eq!(short(f32::INFINITY), Value::Null);
    }

    #[test]
    fn an_unknown_field_is_refused_naming_the_known_ones() {
        let err = select::<OccupancyMsg>(&["seq".into(), "bogus".into()]).unwrap_err();
        let text = err.to_string();
        assert!(
            text.starts_with(
                "Unable to select --field bogus since occupancy messages have no such field"
            ),
            "{text}"
        );
        assert!(text.contains("weights_version"), "{text}");
        let picked = select::<OccupancyMsg>(&["weights_version".into(), "seq".into()]).unwrap();
        let names: Vec<&str> = picked.iter().map(|f| f.0).collect();
        assert_eq!(names, ["weights_version", "seq"]);
    }
}
