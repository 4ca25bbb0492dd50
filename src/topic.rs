//! `deeptrack topic list|echo|hz`: the pipeline's topics as robotics users
//! know them from `ros2 topic`. Plain subscribers: they never disturb the
//! filter (a slow reader only loses its own oldest samples).

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use common::clock::now_ns;
use common::ipc::{IpcArgs, IpcConfig, Topic, TopicPayload};
use common::msg::{OccupancyMsg, ScanMsg, ScanRejection, StatusMsg, TruthMsg, WeightsMsg};
use common::shutdown::Shutdown;
use iceoryx2::prelude::*;
use serde_json::{Value, json};

#[derive(Debug, Subcommand)]
pub enum TopicCommand {
    /// List the deeptrack services that exist, with their instance and users.
    List {
        #[command(flatten)]
        ipc: IpcArgs,
        /// Show every instance, not only --instance.
        #[arg(long)]
        all: bool,
    },
    /// Print one JSON line per message: its header fields, not the arrays.
    Echo(EchoArgs),
    /// Measure a topic's rate, sequence gaps and end-to-end age.
    Hz(HzArgs),
}

#[derive(Debug, Args)]
pub struct EchoArgs {
    pub topic: Topic,
    #[command(flatten)]
    pub ipc: IpcArgs,
    /// Stop after this many messages (0 = until Ctrl-C).
    #[arg(long, default_value_t = 0)]
    pub count: u64,
}

#[derive(Debug, Args)]
pub struct HzArgs {
    pub topic: Topic,
    #[command(flatten)]
    pub ipc: IpcArgs,
    /// How long to measure, seconds.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
}

/// What the topic tools know how to say about a message.
trait Header {
    /// Sequence number (the version, for weights), counted per writer.
    fn seq(&self) -> u64;
    /// Which writer the message comes from, on topics with several
    /// (status); sequence gaps are counted per writer.
    fn writer(&self) -> u64 {
        0
    }
    /// When the data was taken, if the message says.
    fn stamp_ns(&self) -> Option<u64>;
    fn header(&self) -> Value;
}

impl Header for ScanMsg {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn stamp_ns(&self) -> Option<u64> {
        Some(self.stamp_ns)
    }
    fn header(&self) -> Value {
        json!({
            "seq": self.seq, "stamp_ns": self.stamp_ns, "episode": self.episode,
            "reset": self.is_reset(), "beam_count": self.beam_count,
            "angle_min": self.angle_min, "angle_increment": self.angle_increment,
            "range_min": self.range_min, "range_max": self.range_max,
            "scan_time": self.scan_time,
        })
    }
}

impl Header for TruthMsg {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn stamp_ns(&self) -> Option<u64> {
        Some(self.stamp_ns)
    }
    fn header(&self) -> Value {
        let g = self.geometry;
        json!({
            "seq": self.seq, "stamp_ns": self.stamp_ns, "episode": self.episode,
            "width": g.width, "height": g.height, "resolution": g.resolution,
            "objects": self.object_count,
        })
    }
}

impl Header for OccupancyMsg {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn stamp_ns(&self) -> Option<u64> {
        Some(self.scan_stamp_ns)
    }
    fn header(&self) -> Value {
        let g = self.geometry;
        json!({
            "run_id": format!("{:016x}", self.run_id),
            "seq": self.seq, "scan_stamp_ns": self.scan_stamp_ns,
            "publish_stamp_ns": self.publish_stamp_ns, "episode": self.episode,
            "weights_version": self.weights_version,
            "weights_run_id": format!("{:016x}", self.weights_run_id),
            "compute_us": self.compute_ns as f64 / 1e3,
            "width": g.width, "height": g.height, "predict_ahead": self.predict_ahead,
        })
    }
}

impl Header for WeightsMsg {
    fn seq(&self) -> u64 {
        self.version
    }
    fn stamp_ns(&self) -> Option<u64> {
        None
    }
    fn header(&self) -> Value {
        let g = self.geometry;
        json!({
            "run_id": format!("{:016x}", self.run_id),
            "version": self.version, "iteration": self.iteration, "loss": self.loss,
            "checksum": self.checksum, "parameter_count": self.parameter_count,
            "width": g.width, "height": g.height,
        })
    }
}

impl Header for StatusMsg {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn writer(&self) -> u64 {
        self.run_id
    }
    fn stamp_ns(&self) -> Option<u64> {
        Some(self.stamp_ns)
    }
    fn header(&self) -> Value {
        let rejections: serde_json::Map<String, Value> = ScanRejection::ALL
            .into_iter()
            .map(|r| (r.name().to_string(), json!(self.rejections[r.index()])))
            .collect();
        json!({
            "role": self.role().map_or("unknown", |r| r.name()),
            "state": self.state().map_or("unknown", |s| s.name()),
            "pid": self.pid, "run_id": format!("{:016x}", self.run_id),
            "seq": self.seq, "stamp_ns": self.stamp_ns, "realtime": self.realtime == 1,
            "window_s": self.window_ns as f64 / 1e9, "rate_hz": self.rate_hz, "total": self.total,
            "step_p50_us": self.step_p50_ns as f64 / 1e3,
            "step_p99_us": self.step_p99_ns as f64 / 1e3,
            "step_max_us": self.step_max_ns as f64 / 1e3,
            "misses": self.misses, "gaps": self.gaps, "resets": self.resets,
            "rejected": self.rejected(), "rejections": rejections,
            "stamps_flagged": self.stamps_flagged, "rejected_snapshots": self.rejected_snapshots,
            "weights_version": self.weights_version,
            "weights_run_id": format!("{:016x}", self.weights_run_id),
            "log_lines_dropped": self.log_lines_dropped,
        })
    }
}

pub fn run(cmd: TopicCommand) -> Result<()> {
    match cmd {
        TopicCommand::List { ipc, all } => list(&IpcConfig::from(&ipc), all),
        TopicCommand::Echo(a) => match a.topic {
            Topic::Scan => echo::<ScanMsg>(&a),
            Topic::Truth => echo::<TruthMsg>(&a),
            Topic::Occupancy => echo::<OccupancyMsg>(&a),
            Topic::Weights => echo::<WeightsMsg>(&a),
            Topic::Status => echo::<StatusMsg>(&a),
        },
        TopicCommand::Hz(a) => match a.topic {
            Topic::Scan => hz::<ScanMsg>(&a),
            Topic::Truth => hz::<TruthMsg>(&a),
            Topic::Occupancy => hz::<OccupancyMsg>(&a),
            Topic::Weights => hz::<WeightsMsg>(&a),
            Topic::Status => hz::<StatusMsg>(&a),
        },
    }
}

fn list(cfg: &IpcConfig, all: bool) -> Result<()> {
    let icfg = cfg.iceoryx_config()?;
    let wanted = format!("deeptrack/{}/", cfg.instance);
    let mut rows = Vec::new();
    ipc::Service::list(&icfg, |s| {
        let name = s.static_details.name().to_string();
        let matches = if all {
            name.starts_with("deeptrack/")
        } else {
            name.starts_with(&wanted)
        };
        if matches {
            let pattern = format!("{:?}", s.static_details.messaging_pattern());
            let nodes = s.dynamic_details.as_ref().map_or(0, |d| d.nodes.len());
            rows.push((name, pattern, nodes));
        }
        CallbackProgression::Continue
    })
    .context("Unable to list the iceoryx2 services")?;
    rows.sort();
    for (name, pattern, nodes) in rows {
        common::out_line!("{name:<40} {pattern:<18} nodes={nodes}")?;
    }
    Ok(())
}

/// Subscribes to `T`'s topic and calls `on_message` for every sample until it
/// returns false or an error, the deadline passes or the process is told to
/// stop.
fn subscribe<T: TopicPayload + Header>(
    ipc: &IpcArgs,
    deadline: Option<Instant>,
    mut on_message: impl FnMut(&T) -> Result<bool>,
) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let cfg = IpcConfig::from(ipc);
    let node = cfg.node("deeptrack_topic")?;
    let subscriber = cfg.subscriber::<T>(&node)?;
    let listener = cfg.listener(&node, T::TOPIC)?;
    loop {
        while let Some(sample) = subscriber.receive().context("Unable to receive a sample")? {
            if !on_message(&sample)? {
                return Ok(());
            }
        }
        if deadline.is_some_and(|d| Instant::now() >= d) || shutdown.requested() {
            return Ok(());
        }
        // Wakes on the publisher's notification; the timeout also covers
        // publishers that don't notify.
        common::ipc::wait_for_notification(&listener, Duration::from_millis(50))
            .context("Unable to wait for a notification")?;
    }
}

fn echo<T: TopicPayload + Header>(a: &EchoArgs) -> Result<()> {
    let mut n = 0;
    subscribe::<T>(&a.ipc, None, |m| {
        common::out_line!("{}", m.header())?;
        n += 1;
        Ok(a.count == 0 || n < a.count)
    })
}

fn hz<T: TopicPayload + Header>(a: &HzArgs) -> Result<()> {
    anyhow::ensure!(
        a.seconds.is_finite() && a.seconds > 0.0,
        "Unable to measure for --seconds {} since it must be a positive number",
        a.seconds
    );
    let start = Instant::now();
    let deadline = start + Duration::from_secs_f64(a.seconds);
    let (mut count, mut gaps, mut first_at) = (0u64, 0u64, None);
    let mut last_seq = std::collections::HashMap::<u64, u64>::new();
    let mut ages = hdrhistogram::Histogram::<u64>::new(3)?;
    subscribe::<T>(&a.ipc, Some(deadline), |m| {
        let now = now_ns();
        first_at.get_or_insert_with(Instant::now);
        if let Some(prev) = last_seq.insert(m.writer(), m.seq())
            && m.seq() > prev.saturating_add(1)
        {
            gaps += m.seq() - prev - 1;
        }
        if let Some(stamp) = m.stamp_ns() {
            ages.record(now.saturating_sub(stamp) / 1000).ok();
        }
        count += 1;
        Ok(true)
    })?;
    let span = first_at.map_or(0.0, |t| t.elapsed().as_secs_f64());
    let rate = if span > 0.0 {
        (count.saturating_sub(1)) as f64 / span
    } else {
        0.0
    };
    common::out_line!(
        "{}: {count} messages in {:.1} s, rate {rate:.1} Hz, seq gaps {gaps}, age p50 {} us p99 {} us max {} us",
        T::TOPIC.name(),
        start.elapsed().as_secs_f64(),
        ages.value_at_quantile(0.5),
        ages.value_at_quantile(0.99),
        ages.max(),
    )?;
    Ok(())
}
