//! A scanner publisher in place of `sim_process`: what a driver for a real
//! 2D laser scanner does to feed the filter.
//!
//! Per scan: loan a `ScanMsg` sample (it is ~8 KB in shared memory, never
//! built on the stack), fill it with the driver's `sensor_msgs/LaserScan`
//! fields, send it, then notify the `scan` event so that a filter blocked
//! waiting wakes up. Nothing else is needed — no ground truth (`truth` is
//! only for evaluation), no weights.
//!
//! The "driver" here is a stand-in: three people walking on circles around
//! the robot, seen by a 360°, 720-beam scanner, with ranges from exact
//! ray/disc intersections. Replace [`Driver::scan`] with your device's read.
//!
//! ```sh
//! cargo build --release --workspace --examples
//! target/release/filter_process --core 0 &
//! target/release/examples/scanner_publisher --rate-hz 10
//! target/release/deeptrack view          # observation | prediction (no truth)
//! ```

use std::f32::consts::{PI, TAU};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use common::ipc::{IpcArgs, IpcConfig, Topic};
use common::msg::{MAX_BEAMS, ScanMsg};
use glam::Vec2;
use runtime::clock::now_ns;
use runtime::shutdown::Shutdown;

/// A scanner publisher in place of sim_process: publishes a stand-in 2D
/// laser scanner's scans on the instance's scan topic, as a real scanner's
/// driver would.
#[derive(Debug, Parser)]
struct Args {
    #[command(flatten)]
    ipc: IpcArgs,
    /// Scans per second.
    #[arg(long, allow_negative_numbers = true, default_value_t = 10.0)]
    rate_hz: f64,
    /// Stop after this many scans (0 = until Ctrl-C).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    scans: u64,
}

/// What a LaserScan driver hands over for one revolution.
struct Driver {
    beam_count: usize,
    range_max: f32,
}

impl Driver {
    const ANGLE_MIN: f32 = -PI;
    const RANGE_MIN: f32 = 0.05;

    fn angle_increment(&self) -> f32 {
        TAU / self.beam_count as f32
    }

    /// Ranges at time `t_s`, REP 117: `+inf` where a beam hits nothing.
    fn scan(&self, t_s: f32, ranges: &mut [f32]) {
        // (orbit radius m, angular speed rad/s, phase rad, body radius m) in
        // the robot frame, +x forward.
        let people = [
            (6.0, 0.30, 0.0, 0.5),
            (11.0, -0.15, 2.0, 0.6),
            (16.0, 0.10, 4.0, 0.5),
        ];
        for (i, range) in ranges.iter_mut().enumerate() {
            let bearing = Self::ANGLE_MIN + i as f32 * self.angle_increment();
            let ray = Vec2::from_angle(bearing);
            *range = people
                .iter()
                .filter_map(|&(orbit, speed, phase, radius)| {
                    let centre_in_robot = orbit * Vec2::from_angle(phase + speed * t_s);
                    hit_distance(ray, centre_in_robot, radius)
                })
                .fold(f32::INFINITY, f32::min);
            if *range > self.range_max {
                *range = f32::INFINITY;
            }
        }
    }
}

/// Distance along the unit `ray` from the robot to the disc at `centre`,
/// if the ray meets it in front of the robot.
fn hit_distance(ray: Vec2, centre: Vec2, radius: f32) -> Option<f32> {
    let along = ray.dot(centre);
    let miss_sq = centre.length_squared() - along * along;
    let half_chord_sq = radius * radius - miss_sq;
    (along > 0.0 && half_chord_sq >= 0.0).then(|| along - half_chord_sq.sqrt())
}

fn main() -> ExitCode {
    // Errors as one line (never anyhow's `{:?}` with a backtrace).
    match publish(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => runtime::log::tool_exit("scanner_publisher", &*e),
    }
}

fn publish(args: &Args) -> Result<()> {
    anyhow::ensure!(
        args.rate_hz.is_finite() && args.rate_hz > 0.0,
        "Unable to publish at --rate-hz {} since it is not a positive number",
        args.rate_hz
    );
    let ipc = IpcConfig::from(&args.ipc);
    let node = ipc.node("scanner_publisher")?;
    let publisher = ipc.publisher::<ScanMsg>(&node)?;
    let notifier = ipc.notifier(&node, Topic::Scan)?;
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;

    let driver = Driver {
        beam_count: 720,
        range_max: 30.0,
    };
    assert!(driver.beam_count <= MAX_BEAMS);
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let start = Instant::now();
    let mut seq = 0;
    while !shutdown.requested() && (args.scans == 0 || seq < args.scans) {
        let mut sample = publisher
            .loan_uninit()
            .context("Unable to loan a scan sample")?;
        // SAFETY: the slot is ours, aligned and sized for a ScanMsg, and
        // all-zero bytes are a valid ScanMsg (integers and floats only).
        let msg = unsafe {
            sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
            sample.payload_mut().assume_init_mut()
        };
        msg.seq = seq;
        msg.stamp_ns = now_ns(); // CLOCK_MONOTONIC, when the scan was taken
        msg.episode = 0; // bump it when the robot is moved to an unrelated place
        msg.beam_count = driver.beam_count as u32;
        msg.angle_min = Driver::ANGLE_MIN;
        msg.angle_increment = driver.angle_increment();
        msg.range_min = Driver::RANGE_MIN;
        msg.range_max = driver.range_max;
        msg.scan_time = period.as_secs_f32();
        msg.time_increment = 0.0;
        driver.scan(
            start.elapsed().as_secs_f32(),
            &mut msg.ranges[..driver.beam_count],
        );
        // SAFETY: zeroed, then every field written.
        unsafe { sample.assume_init() }
            .send()
            .context("Unable to send a scan")?;
        notifier
            .notify()
            .context("Unable to notify the scan listeners")?;
        seq += 1;
        // Pace on the absolute schedule (no drift from the work above).
        let next = start + period.mul_f64(seq as f64);
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    runtime::log_line!("scanner_publisher: sent {seq} scans");
    Ok(())
}
