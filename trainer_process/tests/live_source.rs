//! The live source against real iceoryx2 topics, in one process: the test
//! publishes simulated scans (and truths) and checks that every training
//! window is a run of consecutive decoded scans of one segment (each with
//! its scan's odometry pose, or none where the scan had none), that
//! supervised windows carry each scan's own truth, that training waits for
//! fresh data, that a stop request ends the wait, and that several
//! instances (robots with scanners of their own geometry) are decoded each
//! by its own decoder and never mixed in one window.

use std::time::{Duration, Instant};

use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use common::ipc::{IpcConfig, Topic};
use common::msg::{GridGeometry, ScanMsg, ScanPose, TruthMsg};
use common::scan::ScanDecoder;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use network::warp::OdometryPose;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use runtime::shutdown::Shutdown;
use simulator::{ScannerConfig, SimConfig, Simulator};
use test_support::Pipeline;
use trainer_process::progress::Log;
use trainer_process::source::live::{Filled, InstanceCounts, LiveConfig, LiveSource, LiveStats};
use trainer_process::train::Sequence;

const STEPS: usize = 5;

/// The pose scan `seq` is published with: moving and turning, with every
/// fifth scan carrying none.
fn scan_pose(seq: u64) -> ScanPose {
    match seq % 5 {
        3 => ScanPose::NONE,
        _ => ScanPose::new(0.1 * seq as f64, -0.05 * seq as f64, 0.02 * seq as f64),
    }
}

fn grid() -> GridSpec {
    GridSpec {
        width: 12,
        height: 12,
        resolution: 1.0,
        robot_row: 9,
        robot_col: 6,
    }
}

/// Publishes a simulated world's scans and truths, and remembers what the
/// trainer should make of them.
struct Stream {
    scans: Publisher<ipc::Service, ScanMsg, ()>,
    truths: Publisher<ipc::Service, TruthMsg, ()>,
    notifier: Notifier<ipc::Service>,
    sim: Simulator,
    decoder: ScanDecoder,
    /// (seq, decoded observation, truth) of every step published.
    sent: Vec<(u64, Observation, Occupancy)>,
    /// The same scans decoded by the behind rule.
    behind: Vec<Observation>,
}

impl Stream {
    fn new(ipc: &IpcConfig, node: &Node<ipc::Service>) -> Self {
        Self::with_scanner(ipc, node, ScannerConfig::default(), 11)
    }

    /// A stream of a world of its own (`seed`) seen by `scanner`.
    fn with_scanner(
        ipc: &IpcConfig,
        node: &Node<ipc::Service>,
        scanner: ScannerConfig,
        seed: u64,
    ) -> Self {
        let sim = Simulator::new(
            SimConfig {
                grid: grid(),
                scanner,
                ..SimConfig::default()
            },
            seed,
        )
        .unwrap();
        Self {
            scans: ipc.publisher::<ScanMsg>(node).unwrap(),
            truths: ipc.publisher::<TruthMsg>(node).unwrap(),
            notifier: ipc.notifier(node, Topic::Scan).unwrap(),
            decoder: ScanDecoder::new(&grid(), sim.scan_geometry()).unwrap(),
            sim,
            sent: Vec::new(),
            behind: Vec::new(),
        }
    }

    /// Publishes the steps `seqs` (one world step each); truths first when
    /// `truth_first`, so both arrival orders are exercised.
    fn publish(&mut self, seqs: std::ops::Range<u64>, with_truth: bool, truth_first: bool) {
        for seq in seqs {
            let mut scan = self.scans.loan_uninit().unwrap();
            // SAFETY: all-zero bytes are a valid ScanMsg; the fields read are written below.
            let msg = unsafe {
                scan.payload_mut().as_mut_ptr().write_bytes(0, 1);
                scan.payload_mut().assume_init_mut()
            };
            let g = *self.sim.scan_geometry();
            msg.seq = seq;
            msg.beam_count = g.beam_count as u32;
            msg.angle_min = g.angle_min;
            msg.angle_increment = g.angle_increment;
            msg.range_min = g.range_min;
            msg.range_max = g.range_max;
            msg.pose = scan_pose(seq);
            self.sim.scan_into(&mut msg.ranges).unwrap();
            let mut observation = Observation::empty(&grid());
            self.decoder.decode(msg.ranges(), &mut observation).unwrap();
            let mut behind = Observation::empty(&grid());
            self.decoder
                .decode_behind(msg.ranges(), &mut behind)
                .unwrap();
            self.behind.push(behind);
            // SAFETY: initialised above.
            let scan = unsafe { scan.assume_init() };

            let mut truth = self.truths.loan_uninit().unwrap();
            // SAFETY: as above, for TruthMsg.
            let t = unsafe {
                truth.payload_mut().as_mut_ptr().write_bytes(0, 1);
                truth.payload_mut().assume_init_mut()
            };
            t.seq = seq;
            t.geometry = GridGeometry::from(&grid());
            self.sim.truth_into(&mut t.cells).unwrap();
            let mut occupancy = Occupancy::zeros(&grid());
            for (p, &c) in occupancy.as_slice_mut().iter_mut().zip(&t.cells) {
                *p = f32::from(c);
            }
            // SAFETY: initialised above.
            let truth = unsafe { truth.assume_init() };

            if with_truth && truth_first {
                truth.send().unwrap();
                scan.send().unwrap();
            } else {
                scan.send().unwrap();
                if with_truth {
                    truth.send().unwrap();
                }
            }
            self.notifier.notify().unwrap();
            self.sent.push((seq, observation, occupancy));
            self.sim.step();
        }
    }

    /// Checks that each step of `sequence` carries the pose its scan was
    /// published with.
    fn check_poses(&self, sequence: &Sequence) {
        for (t, seq) in self.locate(sequence).into_iter().enumerate() {
            assert_eq!(
                sequence.poses[t],
                OdometryPose::from_scan_pose(&scan_pose(seq)),
                "step {t} (seq {seq})"
            );
        }
    }

    /// The seqs of the published steps a window matches, in order.
    fn locate(&self, sequence: &Sequence) -> Vec<u64> {
        sequence
            .observations
            .iter()
            .enumerate()
            .map(|(t, o)| {
                let (seq, _, truth) = self
                    .sent
                    .iter()
                    .find(|(_, sent, _)| sent == o)
                    .expect("every window step is a published scan");
                if let Some(truths) = &sequence.truth {
                    assert_eq!(&truths[t], truth, "step {t} carries its own truth");
                }
                *seq
            })
            .collect()
    }
}

fn batch(n: usize, supervised: bool) -> Vec<Sequence> {
    (0..n)
        .map(|_| Sequence {
            observations: vec![Observation::empty(&grid()); STEPS],
            truth: supervised.then(|| vec![Occupancy::zeros(&grid()); STEPS]),
            targets: None,
            poses: vec![None; STEPS],
        })
        .collect()
}

#[test]
fn behind_targets_are_each_steps_scan_decoded_by_the_behind_rule() {
    let pipeline = Pipeline::new("live_behind");
    let node = pipeline.ipc.node("live_behind_test").unwrap();
    let live = LiveSource::start(
        LiveConfig {
            instances: vec![pipeline.ipc.clone()],
            grid: grid(),
            capacity: 64,
            held_back: 0,
            supervised: false,
            target_occupied: network::loss::TargetOccupied::Behind,
        },
        STEPS,
        Log::plain(),
    )
    .unwrap();
    let mut stream = Stream::new(&pipeline.ipc, &node);
    stream.publish(0..10, false, false);
    let mut b = batch(4, false);
    for sequence in &mut b {
        sequence.targets = Some(vec![Observation::empty(&grid()); STEPS]);
    }
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    let filled = live.fill_batch(&mut rng, &mut b, &Shutdown::default(), |_| {});
    assert_eq!(filled.unwrap(), Filled::Batch);
    let mut differs = false;
    for sequence in &b {
        let seqs = stream.locate(sequence);
        let targets = sequence.targets.as_ref().unwrap();
        for (t, &seq) in seqs.iter().enumerate() {
            assert_eq!(targets[t], stream.behind[seq as usize], "seq {seq}");
            differs |= targets[t] != sequence.observations[t];
        }
    }
    assert!(differs, "the behind rule changed some target");
}

/// Waits until the receiver's counters satisfy `done` (a bounded poll:
/// the counters have no notification of their own).
fn wait_stats(live: &LiveSource, done: impl Fn(&LiveStats) -> bool) -> LiveStats {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let stats = live.stats();
        if done(&stats) {
            return stats;
        }
        assert!(Instant::now() < deadline, "receiver stuck at {stats}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn start(ipc: &IpcConfig, supervised: bool) -> LiveSource {
    LiveSource::start(
        LiveConfig {
            instances: vec![ipc.clone()],
            grid: grid(),
            capacity: 64,
            held_back: 0,
            supervised,
            target_occupied: network::loss::TargetOccupied::Official,
        },
        STEPS,
        Log::plain(),
    )
    .unwrap()
}

#[test]
fn windows_are_consecutive_decoded_scans_of_one_segment() {
    let pipeline = Pipeline::new("live_windows");
    let node = pipeline.ipc.node("live_windows_test").unwrap();
    let live = start(&pipeline.ipc, false);
    let mut stream = Stream::new(&pipeline.ipc, &node);
    let shutdown = Shutdown::default();
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    // Two segments: seq 0..8, then a gap, then 20..26.
    stream.publish(0..8, false, false);
    stream.publish(20..26, false, false);
    let mut b = batch(4, false);
    let mut starts = Vec::new();
    // Each batch needs fresh data: publish one more step of the second segment each time.
    for (round, next) in (26..40).enumerate() {
        assert_eq!(
            live.fill_batch(&mut rng, &mut b, &shutdown, |_| {})
                .unwrap(),
            Filled::Batch
        );
        for sequence in &b {
            let seqs = stream.locate(sequence);
            stream.check_poses(sequence);
            assert!(
                seqs.windows(2).all(|w| w[1] == w[0] + 1),
                "round {round}: window {seqs:?} is not consecutive"
            );
            starts.push(seqs[0]);
        }
        stream.publish(next..next + 1, false, false);
    }
    // Both segments were drawn from.
    assert!(starts.iter().any(|&s| s < 8) && starts.iter().any(|&s| s >= 20));
    let stats = wait_stats(&live, |s| s.scans == 8 + 6 + 14);
    assert_eq!(stats.lost_scans, 12);
    assert_eq!(stats.segments, 2);
}

#[test]
fn supervised_windows_pair_scans_with_their_truth() {
    let pipeline = Pipeline::new("live_truth");
    let node = pipeline.ipc.node("live_truth_test").unwrap();
    let live = start(&pipeline.ipc, true);
    let mut stream = Stream::new(&pipeline.ipc, &node);
    let shutdown = Shutdown::default();
    let mut rng = Pcg64Mcg::seed_from_u64(2);
    stream.publish(0..6, true, false);
    stream.publish(6..12, true, true);
    let mut b = batch(8, true);
    assert_eq!(
        live.fill_batch(&mut rng, &mut b, &shutdown, |_| {})
            .unwrap(),
        Filled::Batch
    );
    for sequence in &b {
        let seqs = stream.locate(sequence);
        assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "{seqs:?}");
    }
    let stats = wait_stats(&live, |s| s.scans == 12 && s.truths == 12);
    assert_eq!(stats.unpaired, 0);
    assert_eq!(stats.stored, 12);
    assert_eq!(stats.segments, 1);
}

#[test]
fn training_waits_for_fresh_data_and_stops_on_request() {
    let pipeline = Pipeline::new("live_wait");
    let node = pipeline.ipc.node("live_wait_test").unwrap();
    let live = start(&pipeline.ipc, false);
    let mut stream = Stream::new(&pipeline.ipc, &node);
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    let mut b = batch(1, false);
    stream.publish(0..STEPS as u64, false, false);
    let shutdown = Shutdown::default();
    assert_eq!(
        live.fill_batch(&mut rng, &mut b, &shutdown, |_| {})
            .unwrap(),
        Filled::Batch
    );
    // No new step: the next batch waits, calling `idle`, until the stop
    // request (made from `idle` itself, after a few rounds).
    let mut idles = 0;
    let filled = live
        .fill_batch(&mut rng, &mut b, &shutdown, |stats| {
            assert_eq!(stats.scans, STEPS as u64);
            idles += 1;
            if idles == 3 {
                shutdown.request();
            }
        })
        .unwrap();
    assert_eq!(filled, Filled::Stopped);
    assert_eq!(idles, 3);
    // The stop request wins even when data is there.
    stream.publish(STEPS as u64..STEPS as u64 + 1, false, false);
    wait_stats(&live, |s| s.scans == STEPS as u64 + 1);
    assert_eq!(
        live.fill_batch(&mut rng, &mut b, &shutdown, |_| {})
            .unwrap(),
        Filled::Stopped
    );
}

#[test]
fn each_instance_is_decoded_by_its_own_scanner_and_windows_never_mix_them() {
    let pipeline = Pipeline::new("live_fleet");
    // Two robots on the pipeline's prefix: a 360° scanner of 720 beams and
    // a 270° one of 181, each in a world of its own.
    let robot = |name: &str| IpcConfig {
        instance: format!("{}_{name}", pipeline.ipc.instance),
        ..pipeline.ipc.clone()
    };
    let (a, b) = (robot("a"), robot("b"));
    let node = pipeline.ipc.node("live_fleet_test").unwrap();
    let live = LiveSource::start(
        LiveConfig {
            instances: vec![a.clone(), b.clone()],
            grid: grid(),
            capacity: 64,
            held_back: 0,
            supervised: false,
            target_occupied: network::loss::TargetOccupied::Official,
        },
        STEPS,
        Log::plain(),
    )
    .unwrap();
    let mut streams = [
        Stream::with_scanner(&a, &node, ScannerConfig::default(), 11),
        Stream::with_scanner(
            &b,
            &node,
            ScannerConfig::field_of_view(181, 270f32.to_radians()),
            12,
        ),
    ];
    // Robot a sends twice as fast as robot b.
    streams[0].publish(0..12, false, false);
    streams[1].publish(0..6, false, false);
    wait_stats(&live, |s| s.scans == 18);
    let shutdown = Shutdown::default();
    let mut rng = Pcg64Mcg::seed_from_u64(4);
    let mut sequences = batch(4, false);
    let mut from = [0u64; 2];
    for round in 0..10u64 {
        assert_eq!(
            live.fill_batch(&mut rng, &mut sequences, &shutdown, |_| {})
                .unwrap(),
            Filled::Batch
        );
        for sequence in &sequences {
            // Every step of the window is a scan of one robot (its own
            // decoder's output), consecutive in that robot's stream.
            let owner = streams
                .iter()
                .position(|s| {
                    s.sent
                        .iter()
                        .any(|(_, o, _)| o == &sequence.observations[0])
                })
                .expect("the first step is a published scan");
            let seqs = streams[owner].locate(sequence);
            assert!(
                seqs.windows(2).all(|w| w[1] == w[0] + 1),
                "round {round}: window {seqs:?} of robot {owner} is not consecutive"
            );
            streams[owner].check_poses(sequence);
            from[owner] += 1;
        }
        // Fresh data from either robot lets the next batch through.
        let robot = (round % 2) as usize;
        let next = streams[robot].sent.len() as u64;
        streams[robot].publish(next..next + 1, false, false);
    }
    assert!(from.iter().all(|&n| n > 0), "windows from both: {from:?}");
    let stats = wait_stats(&live, |s| s.scans == 28);
    assert_eq!(stats.bad_scans, 0, "each geometry has its decoder");
    assert_eq!(
        live.instance_counts(),
        vec![
            InstanceCounts {
                instance: a.instance.clone(),
                scans: 17,
                windows: from[0],
            },
            InstanceCounts {
                instance: b.instance.clone(),
                scans: 11,
                windows: from[1],
            },
        ]
    );
}
