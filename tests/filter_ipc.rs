//! The real filter binary (`filter_process`) against a scan publisher and
//! an occupancy subscriber in this test: every scan gets exactly one answer with its seq,
//! weight snapshots are swapped in live, corrupt ones are rejected, the
//! belief resets on a new episode, misses are told apart by cause; a moving
//! scanner's scans are all answered, and a pose jump resets the belief with
//! a log line and a count; missed scans are filled with empty steps and an
//! outage resets, both counted on the status line and in the summary.

mod support;

use std::time::{Duration, Instant};

use common::geometry::GridSpec;
use common::ipc::{IpcConfig, Topic};
use common::msg::{OccupancyMsg, RtGrant, SCAN_FLAG_RESET, ScanMsg, ScanPose, WeightsMsg};
use common::summary::FilterSummary;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use network::model::Params;
use network::snapshot::write_snapshot;
use runtime::clock::now_ns;
use support::{Child, Pipeline, filter_args};

/// The filter under test in a pipeline of its own; dropping it stops the
/// filter first, then removes the pipeline's shared memory.
struct Harness {
    filter: Child,
    pipeline: Pipeline,
}

impl Harness {
    /// Starts `filter_process` on untrained weights with `extra` flags and
    /// waits until it is ready for scans.
    fn start(tag: &str, extra: &[&str]) -> Self {
        let pipeline = Pipeline::new(tag);
        let args = filter_args(&pipeline, extra);
        let filter = Child::spawn("filter_process", &args);
        filter.wait_for_line(filter_process::READY_LINE, Duration::from_secs(30));
        Self { filter, pipeline }
    }

    /// Stops the filter (SIGTERM), checks that it exited cleanly and
    /// returns the summary JSON it printed last, parsed and as printed.
    fn stop(&mut self) -> (FilterSummary, String) {
        let exit = self.filter.process.stop(Duration::from_secs(10)).unwrap();
        assert!(exit.success(), "the filter exits cleanly: {exit:?}");
        let stdout = self.filter.process.stdout();
        let line = stdout
            .lines()
            .rev()
            .find(|l| l.starts_with('{'))
            .unwrap_or_else(|| panic!("no summary JSON in {stdout:?}"));
        (serde_json::from_str(line).unwrap(), line.to_string())
    }

    /// A line containing `needle` among those printed so far, if any.
    fn try_line(&self, needle: &str) -> Option<String> {
        self.filter.lines().into_iter().find(|l| l.contains(needle))
    }
}

fn publish_scan(
    p: &Publisher<ipc::Service, ScanMsg, ()>,
    seq: u64,
    episode: u64,
    flags: u32,
    hit: f32,
) {
    publish_scan_with(p, seq, episode, flags, hit, now_ns(), ScanPose::NONE);
}

/// [`publish_scan`] with the scan's stamp and the scanner's odometry pose.
#[allow(clippy::too_many_arguments)]
fn publish_scan_with(
    p: &Publisher<ipc::Service, ScanMsg, ()>,
    seq: u64,
    episode: u64,
    flags: u32,
    hit: f32,
    stamp_ns: u64,
    pose: ScanPose,
) {
    let mut s = p.loan_uninit().unwrap();
    let m = s.payload_mut().as_mut_ptr();
    // SAFETY: every field is written before the sample is sent.
    unsafe {
        (*m).seq = seq;
        (*m).stamp_ns = stamp_ns;
        (*m).episode = episode;
        (*m).flags = flags;
        (*m).beam_count = 720;
        (*m).angle_min = -std::f32::consts::PI;
        (*m).angle_increment = std::f32::consts::PI / 360.0;
        (*m).range_min = 0.05;
        (*m).range_max = 80.0;
        (*m).scan_time = 0.01;
        (*m).time_increment = 0.0;
        (*m).pose = pose;
        let ranges = &mut *core::ptr::addr_of_mut!((*m).ranges);
        ranges.fill(f32::INFINITY);
        ranges[..100].fill(hit);
        s.assume_init().send().unwrap();
    }
}

/// Waits for the answer to `seq`; fails on any other seq.
fn answer(sub: &Subscriber<ipc::Service, OccupancyMsg, ()>, seq: u64) -> (u64, Vec<f32>) {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(s) = sub.receive().unwrap() {
            assert_eq!(s.seq, seq, "answers come in order, one per scan");
            let n = (s.geometry.width * s.geometry.height) as usize;
            return (s.weights_version, s.probabilities[..n].to_vec());
        }
        assert!(Instant::now() < deadline, "no answer to scan {seq}");
        std::hint::spin_loop();
    }
}

struct Ports {
    _node: Node<ipc::Service>,
    scans: Publisher<ipc::Service, ScanMsg, ()>,
    answers: Subscriber<ipc::Service, OccupancyMsg, ()>,
    weights: Publisher<ipc::Service, WeightsMsg, ()>,
}

fn ports(ipc: &IpcConfig) -> Ports {
    let node = ipc.node("filter_test").unwrap();
    let scans = ipc.publisher::<ScanMsg>(&node).unwrap();
    let answers = ipc.subscriber::<OccupancyMsg>(&node).unwrap();
    let weights = ipc.publisher::<WeightsMsg>(&node).unwrap();
    // The filter blocks on the scan event: keep a notifier alive and notify.
    let _ = ipc.open_event(&node, Topic::Scan).unwrap();
    Ports {
        _node: node,
        scans,
        answers,
        weights,
    }
}

fn send_weights(
    p: &Publisher<ipc::Service, WeightsMsg, ()>,
    params: &Params,
    version: u64,
    corrupt: bool,
) {
    let mut s = p.loan_uninit().unwrap();
    let msg = write_snapshot(
        s.payload_mut(),
        params,
        &GridSpec::default(),
        version,
        1,
        0.5,
    )
    .unwrap();
    if corrupt {
        msg.parameters[17] += 1.0; // checksum no longer matches
    }
    // SAFETY: write_snapshot initialised the whole message.
    unsafe { s.assume_init() }.send().unwrap();
}

#[test]
fn every_scan_gets_one_answer_and_weights_swap_live() {
    let h = Harness::start("filt_swap", &["--wait", "spin"]);
    let p = ports(&h.pipeline.ipc);
    let mut seq = 0;
    for _ in 0..50 {
        seq += 1;
        publish_scan(&p.scans, seq, 1, 0, 5.0);
        assert_eq!(
            answer(&p.answers, seq).0,
            0,
            "starts on the initial weights"
        );
    }
    send_weights(
        &p.weights,
        &Params::init(&GridSpec::default(), 99),
        7,
        false,
    );
    let mut switched_at = None;
    for _ in 0..5_000 {
        seq += 1;
        publish_scan(&p.scans, seq, 1, 0, 5.0);
        let (version, _) = answer(&p.answers, seq);
        if version == 7 {
            switched_at = Some(seq);
            break;
        }
        assert_eq!(version, 0);
    }
    assert!(switched_at.is_some(), "the snapshot was never swapped in");

    send_weights(&p.weights, &Params::init(&GridSpec::default(), 5), 8, true);
    // Keep the stream going until the monitor has said why it rejected it.
    let rejected = loop {
        if let Some(line) = h.try_line("rejected weights snapshot") {
            break line;
        }
        seq += 1;
        publish_scan(&p.scans, seq, 1, 0, 5.0);
        assert_eq!(
            answer(&p.answers, seq).0,
            7,
            "the corrupt snapshot must not be used"
        );
        assert!(seq < 1_000_000, "the corrupt snapshot was never reported");
    };
    assert!(
        rejected.contains("v8") && rejected.contains("checksum"),
        "{rejected}"
    );
    for _ in 0..20 {
        seq += 1;
        publish_scan(&p.scans, seq, 1, 0, 5.0);
        assert_eq!(answer(&p.answers, seq).0, 7);
    }
}

#[test]
fn belief_resets_on_a_new_episode_and_a_backwards_seq() {
    let h = Harness::start("filt_reset", &["--wait", "block"]);
    let ipc = &h.pipeline.ipc;
    let p = ports(ipc);
    let notifier = ipc.notifier(&p._node, Topic::Scan).unwrap();
    let run = |seq: u64, episode: u64, flags: u32, hit: f32| {
        publish_scan(&p.scans, seq, episode, flags, hit);
        notifier.notify().unwrap();
        answer(&p.answers, seq).1
    };
    // The same stream from a fresh belief gives the same outputs; after a
    // history of different scans it does not, unless the belief was reset.
    let first = run(1, 1, 0, 5.0);
    for s in 2..30 {
        run(s, 1, 0, 12.0);
    }
    let continued = run(30, 1, 0, 5.0);
    assert_ne!(first, continued, "the belief carries history");
    assert_eq!(run(31, 2, 0, 5.0), first, "a new episode resets the belief");
    for s in 32..40 {
        run(s, 2, 0, 12.0);
    }
    assert_eq!(
        run(3, 2, 0, 5.0),
        first,
        "a backwards seq resets the belief"
    );
    for s in 4..10 {
        run(s, 2, 0, 12.0);
    }
    assert_eq!(
        run(10, 2, SCAN_FLAG_RESET, 5.0),
        first,
        "the reset flag resets the belief"
    );
}

#[test]
fn late_scans_are_late_input_misses_and_the_summary_says_what_was_granted() {
    // Pinned to core 0 (every machine has it), SCHED_FIFO not asked; the
    // harness's budget is 1000 ms.
    let mut h = Harness::start(
        "filt_misses",
        &["--wait", "block", "--core", "0", "--fifo-priority", "0"],
    );
    let ready = h.try_line(filter_process::READY_LINE).unwrap();
    assert!(
        ready.contains("pinned granted, sched_fifo not_asked"),
        "{ready}"
    );
    let ipc = &h.pipeline.ipc;
    let p = ports(ipc);
    let notifier = ipc.notifier(&p._node, Topic::Scan).unwrap();
    let (fresh, late) = (5, 3);
    for seq in 1..=fresh + late {
        // The last three were taken 5 s ago: older than the budget before
        // the filter sees them (within the 60 s a stamp is trusted).
        let stamp = match seq > fresh {
            true => now_ns() - 5_000_000_000,
            false => now_ns(),
        };
        publish_scan_with(&p.scans, seq, 1, 0, 5.0, stamp, ScanPose::NONE);
        notifier.notify().unwrap();
        answer(&p.answers, seq);
    }
    h.filter.wait_for_line(
        &format!("misses {late} (late input {late}, slow step 0)"),
        Duration::from_secs(10),
    );
    drop(p);
    let (summary, line) = h.stop();
    assert_eq!(summary.steps, fresh + late, "{summary:?}");
    assert_eq!(
        (
            summary.misses,
            summary.misses_late_input,
            summary.misses_slow_step
        ),
        (late, late, 0),
        "{summary:?}"
    );
    assert_eq!(
        (summary.pinned, summary.sched_fifo),
        (RtGrant::Granted, RtGrant::NotAsked),
        "{summary:?}"
    );
    let json: serde_json::Value = serde_json::from_str(&line).unwrap();
    assert_eq!(json["pinned"], "granted", "{line}");
    assert_eq!(json["sched_fifo"], "not_asked", "{line}");
}

#[test]
fn sched_fifo_is_reported_granted_exactly_when_the_system_allowed_it() {
    let h = Harness::start("filt_fifo", &["--fifo-priority", "10"]);
    let ready = h.try_line(filter_process::READY_LINE).unwrap();
    let refused = h.try_line("Unable to use SCHED_FIFO priority 10");
    let expected = match refused {
        Some(_) => "pinned not_asked, sched_fifo refused",
        None => "pinned not_asked, sched_fifo granted",
    };
    assert!(ready.contains(expected), "{ready} (refusal: {refused:?})");
}

#[test]
fn a_moving_scanner_is_answered_and_a_pose_jump_resets_the_belief() {
    let h = Harness::start("filt_ego", &["--wait", "block"]);
    let ipc = &h.pipeline.ipc;
    let p = ports(ipc);
    let notifier = ipc.notifier(&p._node, Topic::Scan).unwrap();
    let run = |seq: u64, hit: f32, pose: ScanPose| {
        publish_scan_with(&p.scans, seq, 1, 0, hit, now_ns(), pose);
        notifier.notify().unwrap();
        answer(&p.answers, seq).1
    };
    let first = run(1, 5.0, ScanPose::new(0.0, 0.0, 0.0));
    // Walking pace at 10 Hz while turning: every step resamples the belief,
    // and every scan is answered, in order.
    let mut moving = Vec::new();
    for s in 2..40 {
        let t = s as f64;
        moving.push(run(s, 12.0, ScanPose::new(0.1 * t, 0.01 * t, 0.05 * t)));
    }
    assert!(
        moving.iter().flatten().all(|p| p.is_finite()),
        "a warped belief gives finite probabilities"
    );
    // A relocalisation 50 m away: the belief starts over, as for a new
    // stream, instead of being smeared across the grid.
    assert_eq!(
        run(40, 5.0, ScanPose::new(50.0, 0.0, 0.0)),
        first,
        "a pose jump resets the belief"
    );
    let line = h
        .filter
        .wait_for_line("scan pose jumps", Duration::from_secs(10));
    assert!(
        line.contains("so far: 1,") && line.contains("seq 40"),
        "{line}"
    );
    // The reset is counted where resets are: the status line.
    h.filter.wait_for_line("resets 1,", Duration::from_secs(10));
}

#[test]
fn missed_scans_are_filled_and_an_outage_resets_both_counted() {
    let mut h = Harness::start("filt_gaps", &["--wait", "block"]);
    let ipc = &h.pipeline.ipc;
    let p = ports(ipc);
    let notifier = ipc.notifier(&p._node, Topic::Scan).unwrap();
    // Stamped as a 10 Hz scanner 5 s ago (trusted: within the 60 s window),
    // published as fast as answered.
    let base = now_ns() - 5_000_000_000;
    let run = |seq: u64, hit: f32| {
        publish_scan_with(
            &p.scans,
            seq,
            1,
            0,
            hit,
            base + seq * 100_000_000,
            ScanPose::NONE,
        );
        notifier.notify().unwrap();
        answer(&p.answers, seq).1
    };
    let first = run(1, 5.0);
    for seq in 2..=20 {
        run(seq, 12.0);
    }
    // Scans 21 and 22 missed (seq and stamps say so): two empty steps.
    run(23, 12.0);
    run(24, 12.0);
    // 15 missed, beyond --max-gap-steps 10: a fresh belief.
    assert_eq!(run(40, 5.0), first, "an outage resets the belief");
    let line = h.filter.wait_for_line(
        "outages longer than --max-gap-steps",
        Duration::from_secs(10),
    );
    assert!(
        line.contains("so far: 1,") && line.contains("seq 40: 15 scans missed"),
        "{line}"
    );
    h.filter.wait_for_line(
        "resets 1, gap fill 2 empty steps (1 outage resets)",
        Duration::from_secs(10),
    );
    drop(p);
    let (summary, _) = h.stop();
    assert_eq!(
        (
            summary.gaps,
            summary.gap_steps,
            summary.gap_resets,
            summary.resets
        ),
        (2 + 15, 2, 1, 1),
        "{summary:?}"
    );
    assert_eq!(summary.warm_up_us, 0, "--wait block never warms up");
}

#[test]
fn the_hybrid_wait_answers_every_scan_early_on_time_or_after_a_pause_and_counts_its_warm_up() {
    // A 1 ms scanner with a 0.9 ms window: after each answer the filter is
    // inside the window of the next scan, which this test sends only once
    // it has the answer, so it warms up between every two scans.
    let mut h = Harness::start(
        "filt_hybrid",
        &[
            "--wait",
            "hybrid",
            "--warm-up-us",
            "900",
            "--scan-period-ms",
            "1",
        ],
    );
    let ipc = &h.pipeline.ipc;
    let p = ports(ipc);
    let notifier = ipc.notifier(&p._node, Topic::Scan).unwrap();
    let base = now_ns() - 1_000_000_000;
    let mut seq = 0;
    let mut run = |hit: f32| {
        seq += 1;
        publish_scan_with(
            &p.scans,
            seq,
            1,
            0,
            hit,
            base + seq * 1_000_000,
            ScanPose::NONE,
        );
        notifier.notify().unwrap();
        answer(&p.answers, seq);
    };
    for _ in 0..50 {
        run(5.0);
    }
    // The scenario, not a synchronisation: the scanner pauses for 20
    // periods, past MAX_MISSED_PERIODS, so the filter is back to sleeping on
    // the event; the next scan still wakes it.
    std::thread::sleep(Duration::from_millis(20));
    run(7.0);
    drop(p);
    let (summary, _) = h.stop();
    assert_eq!((summary.steps, summary.bad_scans), (51, 0), "{summary:?}");
    assert!(
        summary.warm_up_us > 0,
        "it warmed up between scans: {summary:?}"
    );
}
