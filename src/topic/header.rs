//! What the topic tools know of each message type: its header fields
//! (not the arrays), sequence number, writer and stamp.

use common::ipc::TopicPayload;
use common::msg::{OccupancyMsg, ScanMsg, ScanRejection, StatusMsg, TruthMsg, WeightsMsg};
use serde_json::{Value, json};

/// One header field: its name and how to read it from a message. One
/// table per message type, so `--field` is checked before anything is
/// received and the output follows the table's order.
pub(super) type Field<T> = (&'static str, fn(&T) -> Value);

/// What the topic tools know how to say about a message.
pub(super) trait Header: TopicPayload + Sized {
    const FIELDS: &'static [Field<Self>];
    /// Sequence number (the version, for weights), counted per writer.
    fn seq(&self) -> u64;
    /// Which writer the message comes from: a process's run id on topics
    /// with several (status) or whose writer may restart with its
    /// sequence carried on (weights). Sequence gaps are counted, and
    /// history replays told apart, per writer.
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
        // `[x, y, yaw]` in the odometry frame (m, m, rad), null without one.
        ("pose", |m| {
            json!(m.pose.get().map(|(x, y, yaw)| [x, y, yaw]))
        }),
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
    fn writer(&self) -> u64 {
        self.run_id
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
        ("pinned", |m| {
            json!(m.pinned().map_or("unknown", |g| g.name()))
        }),
        ("sched_fifo", |m| {
            json!(m.sched_fifo().map_or("unknown", |g| g.name()))
        }),
        ("window_s", |m| json!(m.window_ns as f64 / 1e9)),
        ("rate_hz", |m| short(m.rate_hz)),
        ("total", |m| json!(m.total)),
        ("step_p50_us", |m| json!(m.step_p50_ns as f64 / 1e3)),
        ("step_p99_us", |m| json!(m.step_p99_ns as f64 / 1e3)),
        ("step_max_us", |m| json!(m.step_max_ns as f64 / 1e3)),
        ("misses", |m| json!(m.misses)),
        ("misses_late_input", |m| json!(m.misses_late_input)),
        ("misses_slow_step", |m| json!(m.misses_slow_step)),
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
        ("gap_steps", |m| json!(m.gap_steps)),
        ("gap_resets", |m| json!(m.gap_resets)),
        ("links_lost", |m| json!(m.links_lost)),
        ("peer_restarts", |m| json!(m.peer_restarts)),
        ("duplicate_writers", |m| json!(m.duplicate_writers)),
        ("refused_samples", |m| json!(m.refused_samples)),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scan_pose_prints_as_x_y_yaw_and_its_absence_as_null() {
        let pose = |m: &ScanMsg| {
            let (_, field) = ScanMsg::FIELDS.iter().find(|(n, _)| *n == "pose").unwrap();
            field(m)
        };
        // SAFETY: all-zero bytes are a valid ScanMsg (integers and floats only).
        let mut msg: Box<ScanMsg> = unsafe { Box::new_zeroed().assume_init() };
        assert_eq!(pose(&msg), Value::Null);
        msg.pose = common::msg::ScanPose::new(1.5, -2.0, 0.25);
        assert_eq!(pose(&msg), json!([1.5, -2.0, 0.25]));
    }

    #[test]
    fn floats_print_as_written_and_non_finite_ones_as_null() {
        assert_eq!(short(50.01).to_string(), "50.01");
        assert_eq!(short(f32::INFINITY), Value::Null);
    }
}
