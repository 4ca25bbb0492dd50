//! sim_process and a subscriber in two processes: every scan and truth
//! arrives, in order, with matching seq numbers, bit-identical to the
//! simulator run in-process from the same seed; SIGTERM stops it cleanly;
//! nothing is left in /dev/shm.

mod support;

use std::time::{Duration, Instant};

use common::ipc::Topic;
use common::msg::{ScanMsg, TruthMsg};
use simulator::{SimConfig, Simulator};
use support::{Child, Pipeline};

const STEPS: u64 = 500;
const EPISODE_STEPS: u64 = 200;
const SEED: u64 = 7;

/// What the test keeps of one message.
struct Got {
    seq: u64,
    stamp_ns: u64,
    episode: u64,
    reset: bool,
    /// Scan ranges as bits, or truth cells.
    data: Vec<u32>,
}

#[test]
fn every_scan_and_truth_arrives_in_order_and_matches_the_in_process_simulator() {
    let pipeline = Pipeline::new("sim_pubsub");
    let (mut scans, mut truths) = (Vec::new(), Vec::new());
    let status;
    {
        // Subscribe before the publisher exists, so nothing is missed.
        let node = pipeline.ipc.node("sim_pubsub_test").unwrap();
        let scan_sub = pipeline.ipc.subscriber::<ScanMsg>(&node).unwrap();
        let truth_sub = pipeline.ipc.subscriber::<TruthMsg>(&node).unwrap();
        let listener = pipeline.ipc.listener(&node, Topic::Scan).unwrap();

        let mut args = pipeline.args();
        for a in [
            "--rate-hz",
            "500",
            "--steps",
            &STEPS.to_string(),
            "--episode-steps",
            &EPISODE_STEPS.to_string(),
            "--seed",
            &SEED.to_string(),
        ] {
            args.push(a.to_string());
        }
        let mut sim = Child::spawn("sim_process", &args);

        // Read continuously until everything arrived, or the process has
        // exited and its last samples are drained. The deadline only bounds
        // a failing run.
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let exited = sim.process.try_exit().unwrap().is_some();
            while let Some(s) = scan_sub.receive().unwrap() {
                scans.push(Got {
                    seq: s.seq,
                    stamp_ns: s.stamp_ns,
                    episode: s.episode,
                    reset: s.is_reset(),
                    data: s.ranges().iter().map(|r| r.to_bits()).collect(),
                });
            }
            while let Some(t) = truth_sub.receive().unwrap() {
                let cells = (t.geometry.width * t.geometry.height) as usize;
                truths.push(Got {
                    seq: t.seq,
                    stamp_ns: t.stamp_ns,
                    episode: t.episode,
                    reset: false,
                    data: t.cells[..cells].iter().map(|&c| u32::from(c)).collect(),
                });
            }
            let complete = scans.len() as u64 >= STEPS && truths.len() as u64 >= STEPS;
            if complete || exited {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "timed out with {} scans, {} truths",
                scans.len(),
                truths.len()
            );
            listener
                .timed_wait(|_| {}, Duration::from_millis(10))
                .unwrap();
        }
        status = sim
            .process
            .wait_timeout(Duration::from_secs(30))
            .unwrap()
            .expect("sim_process exits after --steps");
        let last = sim.process.last_line();
        assert!(
            last.starts_with(&format!("sim_process: done steps={STEPS} episodes=3 ")),
            "{last}"
        );
        assert!(last.ends_with("reason=steps"), "{last}");
    }
    assert!(status.success(), "{status:?}");

    assert_eq!(scans.len() as u64, STEPS, "scans received");
    assert_eq!(truths.len() as u64, STEPS, "truths received");
    for (k, (s, t)) in scans.iter().zip(&truths).enumerate() {
        let k = k as u64;
        assert_eq!(s.seq, k, "scan order");
        assert_eq!(t.seq, k, "truth order");
        assert_eq!(s.stamp_ns, t.stamp_ns, "truth {k} stamped like its scan");
        assert_eq!(s.episode, k / EPISODE_STEPS);
        assert_eq!(t.episode, k / EPISODE_STEPS);
        assert_eq!(
            s.reset,
            k.is_multiple_of(EPISODE_STEPS),
            "reset flag of scan {k}"
        );
    }
    assert!(scans.windows(2).all(|w| w[1].stamp_ns > w[0].stamp_ns));

    // Episode 0 is the simulator of --seed itself: the bytes that crossed
    // the process boundary are the ones computed here.
    let mut reference = Simulator::new(SimConfig::default(), SEED).unwrap();
    let mut ranges = vec![0.0f32; 720];
    let mut cells = vec![0u8; 2500];
    for k in 0..EPISODE_STEPS as usize {
        reference.scan_into(&mut ranges).unwrap();
        reference.truth_into(&mut cells).unwrap();
        let bits: Vec<u32> = ranges.iter().map(|r| r.to_bits()).collect();
        assert!(
            scans[k].data == bits,
            "scan {k} differs from the in-process simulator"
        );
        let cells: Vec<u32> = cells.iter().map(|&c| u32::from(c)).collect();
        assert!(
            truths[k].data == cells,
            "truth {k} differs from the in-process simulator"
        );
        reference.step();
    }
    // Later episodes are different worlds.
    assert!(scans[EPISODE_STEPS as usize].data != scans[0].data);

    assert_eq!(
        pipeline.leftover_shm(),
        Vec::<String>::new(),
        "shared memory left behind"
    );
}

#[test]
fn sigterm_stops_the_endless_run_cleanly() {
    let pipeline = Pipeline::new("sim_sigterm");
    {
        let node = pipeline.ipc.node("sim_sigterm_test").unwrap();
        let scan_sub = pipeline.ipc.subscriber::<ScanMsg>(&node).unwrap();
        let listener = pipeline.ipc.listener(&node, Topic::Scan).unwrap();
        let mut args = pipeline.args();
        args.extend(["--rate-hz", "100", "--steps", "0"].map(String::from));
        let mut sim = Child::spawn("sim_process", &args);

        // Running: it has published at least one scan.
        let deadline = Instant::now() + Duration::from_secs(30);
        while scan_sub.receive().unwrap().is_none() {
            assert!(Instant::now() < deadline, "no scan within 30 s");
            listener
                .timed_wait(|_| {}, Duration::from_millis(10))
                .unwrap();
        }
        let status = sim.process.stop(Duration::from_secs(10)).unwrap();
        assert_eq!(
            status.code(),
            Some(0),
            "{}",
            deeptrack::procs::describe_exit(status)
        );
        let last = sim.process.last_line();
        assert!(last.starts_with("sim_process: done steps="), "{last}");
        assert!(last.ends_with("reason=signal"), "{last}");
    }
    assert_eq!(
        pipeline.leftover_shm(),
        Vec::<String>::new(),
        "shared memory left behind"
    );
}
