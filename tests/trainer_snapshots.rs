//! trainer_process and weight-snapshot subscribers in two processes:
//! snapshots arrive with increasing versions and valid checksums, a
//! subscriber that connects late still gets the latest one (the topic's
//! history), and the trainer learns from a live scan stream — published by
//! the test itself or by the real sim_process.
//!
//! Needs `cargo build --release -p trainer_process -p sim_process` first.

mod support;

use std::time::{Duration, Instant};

use common::ipc::{IpcConfig, Topic};
use common::msg::{SCAN_FLAG_RESET, ScanMsg, WeightsMsg};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use network::model::Params;
use network::snapshot::{SnapshotInfo, read_snapshot};
use simulator::{SimConfig, Simulator};
use support::{Child, Pipeline, trainer_args};
use test_support::{TINY_SEQ_LEN, tiny_grid};

/// Bound on every wait (against hangs, not a synchronisation delay).
const TIMEOUT: Duration = Duration::from_secs(60);

/// A `weights` subscriber of the test, with its wake-up listener.
struct Snapshots {
    subscriber: Subscriber<ipc::Service, WeightsMsg, ()>,
    listener: Listener<ipc::Service>,
    params: Params,
}

impl Snapshots {
    fn new(ipc: &IpcConfig, node: &Node<ipc::Service>) -> Self {
        Self {
            subscriber: ipc.subscriber::<WeightsMsg>(node).unwrap(),
            listener: ipc.listener(node, Topic::Weights).unwrap(),
            params: Params::zeros(&tiny_grid()),
        }
    }

    /// The next snapshot, validated (size, grid, checksum, values).
    fn next(&mut self) -> SnapshotInfo {
        let deadline = Instant::now() + TIMEOUT;
        loop {
            if let Some(sample) = self.subscriber.receive().unwrap() {
                return read_snapshot(&sample, &tiny_grid(), &mut self.params)
                    .unwrap_or_else(|e| panic!("invalid snapshot: {e}"));
            }
            assert!(Instant::now() < deadline, "no snapshot within {TIMEOUT:?}");
            // Wakes on the trainer's notification; the timeout covers
            // history, which arrives without one.
            self.listener
                .timed_wait(|_| {}, Duration::from_millis(10))
                .unwrap();
        }
    }

    /// Everything received so far, without waiting.
    fn drain(&mut self) -> Vec<SnapshotInfo> {
        let mut got = Vec::new();
        while let Some(sample) = self.subscriber.receive().unwrap() {
            got.push(read_snapshot(&sample, &tiny_grid(), &mut self.params).unwrap());
        }
        got
    }
}

#[test]
fn snapshots_increase_validate_and_reach_late_subscribers() {
    let pipeline = Pipeline::new("trainer_snap");
    {
        let node = pipeline.ipc.node("trainer_snap_test").unwrap();
        let mut early = Snapshots::new(&pipeline.ipc, &node);
        let mut trainer = Child::spawn("trainer_process", &trainer_args(&pipeline, 1, &[]));

        let mut last = 0;
        for _ in 0..5 {
            let s = early.next();
            assert!(
                s.version > last,
                "versions increase: {} after {last}",
                s.version
            );
            // A fresh run publishing every iteration: version = iteration.
            assert_eq!(s.iteration, s.version);
            assert!(s.loss.is_finite() && s.loss > 0.0, "{s:?}");
            last = s.version;
        }
        last = early.drain().last().map_or(last, |s| s.version);

        // A subscriber that connects now still gets the latest snapshot at
        // once (history), then follows the stream.
        let mut late = Snapshots::new(&pipeline.ipc, &node);
        let first = late.next();
        assert!(first.version >= last, "{} < {last}", first.version);
        let second = late.next();
        assert!(second.version > first.version);
        assert!(
            !late.params.initial_belief.iter().all(|&v| v == 0.0),
            "the learned initial belief travels with the snapshot"
        );

        // SIGTERM: the trainer finishes its iteration and exits cleanly.
        let status = trainer.process.stop(TIMEOUT).unwrap();
        assert!(status.success(), "{status:?}");
        let summary = trainer.process.last_line();
        assert!(summary.contains("reason=signal"), "{summary}");
    }
    assert_eq!(
        pipeline.leftover_shm(),
        Vec::<String>::new(),
        "shared memory left behind"
    );
}

/// Publishes scans of a simulated world on the `scan` topic, like a scanner.
struct ScanSource {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, ScanMsg, ()>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    sim: Simulator,
    seq: u64,
}

impl ScanSource {
    fn new(ipc: &IpcConfig, node: &Node<ipc::Service>) -> Self {
        Self {
            publisher: ipc.publisher::<ScanMsg>(node).unwrap(),
            notifier: ipc.notifier(node, Topic::Scan).unwrap(),
            sim: Simulator::new(
                SimConfig {
                    grid: tiny_grid(),
                    ..SimConfig::default()
                },
                5,
            )
            .unwrap(),
            seq: 0,
        }
    }

    fn publish(&mut self, steps: usize) {
        for _ in 0..steps {
            let mut sample = self.publisher.loan_uninit().unwrap();
            // SAFETY: all-zero bytes are a valid ScanMsg (integers and
            // floats only); every field read is written below.
            let msg = unsafe {
                sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
                sample.payload_mut().assume_init_mut()
            };
            let g = *self.sim.scan_geometry();
            msg.seq = self.seq;
            msg.flags = if self.seq == 0 { SCAN_FLAG_RESET } else { 0 };
            msg.beam_count = g.beam_count as u32;
            msg.angle_min = g.angle_min;
            msg.angle_increment = g.angle_increment;
            msg.range_min = g.range_min;
            msg.range_max = g.range_max;
            msg.stamp_ns = runtime::clock::now_ns();
            self.sim.scan_into(&mut msg.ranges).unwrap();
            // SAFETY: initialised above.
            unsafe { sample.assume_init() }.send().unwrap();
            self.notifier.notify().unwrap();
            self.sim.step();
            self.seq += 1;
        }
    }
}

#[test]
fn live_training_follows_the_stream_and_history_reaches_a_late_filter() {
    let pipeline = Pipeline::new("trainer_live");
    {
        let node = pipeline.ipc.node("trainer_live_test").unwrap();
        let mut early = Snapshots::new(&pipeline.ipc, &node);
        let mut trainer = Child::spawn(
            "trainer_process",
            // Without the snapshot gate (tests/snapshot_gate.rs): every
            // iteration's snapshot is sent, and one window of data suffices.
            &trainer_args(
                &pipeline,
                1,
                &["--source", "live", "--live-capacity", "64", "--gate", "off"],
            ),
        );
        // Subscribed to scan once the run has started.
        trainer.wait_for_line(&format!("{} 0 ", trainer_process::run::READY_LINE), TIMEOUT);
        let mut scans = ScanSource::new(&pipeline.ipc, &node);

        // Exactly one window of data: exactly one iteration, then the
        // trainer waits for the stream (it trains only on fresh data).
        scans.publish(TINY_SEQ_LEN);
        let s = early.next();
        assert_eq!((s.version, s.iteration), (1, 1));
        trainer.wait_for_line("waiting: live data: scans 10", TIMEOUT);
        assert!(early.drain().is_empty(), "no training without new data");

        // A filter that starts now gets v1 from the topic's history, while
        // the trainer is idle (nothing new is published meanwhile).
        let mut late = Snapshots::new(&pipeline.ipc, &node);
        let first = late.next();
        assert_eq!(first.version, 1);
        assert_eq!(late.params, early.params, "history is the same snapshot");

        // New scans: training resumes and both subscribers follow.
        scans.publish(5);
        let a = early.next();
        let b = late.next();
        assert!(a.version >= 2 && b.version == a.version, "{a:?} {b:?}");
        assert!(a.iteration >= 2);

        // SIGTERM while it waits for data: a clean exit.
        let status = trainer.process.stop(TIMEOUT).unwrap();
        assert!(status.success(), "{status:?}");
        let summary = trainer.process.last_line();
        assert!(summary.contains("reason=signal"), "{summary}");
    }
}

#[test]
fn versions_keep_increasing_across_a_resume() {
    /// The checkpoint directory, removed even if the test fails.
    struct Dir(std::path::PathBuf);
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
    let pipeline = Pipeline::new("trainer_resume");
    let dir = Dir(std::env::temp_dir().join(format!("dt-trainer-resume-{}", std::process::id())));
    let dir = &dir.0;
    {
        let node = pipeline.ipc.node("trainer_resume_test").unwrap();
        let mut snapshots = Snapshots::new(&pipeline.ipc, &node);
        let dir_arg = dir.to_string_lossy().into_owned();
        // Runs the trainer to `iterations`, collecting snapshots while it
        // runs (samples still queued when a publisher exits go with it).
        let mut run = |iterations: &str, resume: bool| {
            let mut args = trainer_args(&pipeline, 1, &[]);
            let at = args.iter().position(|a| a == "--iterations").unwrap();
            args[at + 1] = iterations.to_string();
            args.extend(["--checkpoint-dir".to_string(), dir_arg.clone()]);
            if resume {
                args.push("--resume".into());
            }
            let mut trainer = Child::spawn("trainer_process", &args);
            let deadline = Instant::now() + TIMEOUT;
            let mut seen = Vec::new();
            let status = loop {
                seen.extend(snapshots.drain());
                if let Some(status) = trainer.process.try_exit().unwrap() {
                    break status;
                }
                assert!(Instant::now() < deadline, "the trainer did not finish");
                snapshots
                    .listener
                    .timed_wait(|_| {}, Duration::from_millis(10))
                    .unwrap();
            };
            assert!(status.success(), "{status:?}");
            (trainer.process.last_line(), seen)
        };
        let (first, first_seen) = run("20", false);
        assert!(first.contains("snapshot_version=20"), "{first}");
        let (second, second_seen) = run("40", true);
        assert!(second.contains("snapshot_version=40"), "{second}");
        let versions: Vec<u64> = first_seen
            .iter()
            .chain(&second_seen)
            .map(|s| s.version)
            .collect();
        assert!(versions.windows(2).all(|w| w[1] > w[0]), "{versions:?}");
        assert!(
            !second_seen.is_empty(),
            "the resumed run's snapshots arrive"
        );
        assert!(
            second_seen
                .iter()
                .all(|s| s.version > 20 && s.iteration == s.version),
            "{second_seen:?}"
        );
    }
}

#[test]
fn supervised_training_on_the_live_stream_of_sim_process() {
    let pipeline = Pipeline::new("trainer_sim");
    {
        let node = pipeline.ipc.node("trainer_sim_test").unwrap();
        let mut snapshots = Snapshots::new(&pipeline.ipc, &node);
        let trainer = Child::spawn(
            "trainer_process",
            // Every second iteration's snapshot, ungated (tests/snapshot_gate.rs).
            &trainer_args(
                &pipeline,
                2,
                &["--source", "live", "--mode", "supervised", "--gate", "off"],
            ),
        );
        trainer.wait_for_line(&format!("{} 0 ", trainer_process::run::READY_LINE), TIMEOUT);
        let mut sim_args = pipeline.args();
        sim_args.extend(test_support::tiny_grid_args());
        sim_args.extend(["--rate-hz", "200", "--episode-steps", "50"].map(String::from));
        let _sim = Child::spawn("sim_process", &sim_args);
        // Three snapshots: six iterations on windows of scans paired with their truth.
        let mut last = 0;
        for _ in 0..3 {
            let s = snapshots.next();
            assert!(s.version > last && s.iteration == 2 * s.version, "{s:?}");
            last = s.version;
        }
        let line = trainer.wait_for_line(" loss ", TIMEOUT);
        assert!(line.contains("iteration "), "{line}");
    }
}
