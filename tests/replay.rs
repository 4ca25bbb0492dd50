//! `deeptrack replay`: a recording's scans arrive on the instance's scan
//! topic bit for bit (REP 117 applied), in order, and under `--max` one at
//! a time, each after the filter's answer to the one before.

mod support;

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use clap::Parser;
use common::ipc::{IpcConfig, Topic, wait_for_notification};
use common::msg::{OccupancyMsg, ScanMsg};
use deeptrack::cli::{Cli, Command};
use deeptrack::replay::{ReplayArgs, replay};
use recording::mcap::{McapWriter, WriterOptions};
use recording::{ReadEnd, RecordedScan, ScanGeometry};
use support::{Child, Pipeline};

/// `n` scans with distinct ranges, some below range_min and some +inf.
fn recorded(n: usize) -> Vec<RecordedScan> {
    (0..n)
        .map(|i| RecordedScan {
            stamp_ns: 5_000_000_000 + i as u64 * 1_000_000,
            frame_id: "laser".into(),
            geometry: ScanGeometry {
                beam_count: 90,
                angle_min: -1.5,
                angle_increment: 3.0 / 89.0,
                range_min: 0.1,
                range_max: 20.0,
                scan_time: 0.001,
                time_increment: 0.0,
            },
            ranges: (0..90)
                .map(|b| match (i + b) % 9 {
                    0 => 0.0,
                    1 => f32::INFINITY,
                    _ => 1.0 + (i * 90 + b) as f32 * 1e-3,
                })
                .collect(),
            pose: None,
        })
        .collect()
}

fn write_mcap(path: &Path, scans: &[RecordedScan]) {
    let mut w = McapWriter::create(path, &WriterOptions::default()).unwrap();
    for s in scans {
        w.write_scan("/scan", s).unwrap();
    }
    w.finish().unwrap();
}

/// The command line, parsed by the launcher's own definitions.
fn args(pipeline: &Pipeline, file: &Path, extra: &[&str]) -> ReplayArgs {
    let mut argv = vec![
        "deeptrack".to_string(),
        "replay".into(),
        file.display().to_string(),
    ];
    argv.extend(pipeline.args());
    argv.extend(extra.iter().map(|s| s.to_string()));
    match Cli::parse_from(argv).command {
        Some(Command::Replay(a)) => a,
        other => panic!("not a replay command: {other:?}"),
    }
}

fn zeroed_scan() -> Box<ScanMsg> {
    // SAFETY: ScanMsg is plain old data, valid as all-zero bytes.
    unsafe { Box::new_zeroed().assume_init() }
}

/// Receives `n` scans on `ipc`'s scan topic within a deadline, calling
/// `on_scan` for each; `ready` is told once the subscriber exists.
fn receive(
    ipc: &IpcConfig,
    n: usize,
    ready: mpsc::Sender<()>,
    mut on_scan: impl FnMut(&ScanMsg),
) -> Vec<Box<ScanMsg>> {
    let node = ipc.node("replay_test_rx").unwrap();
    let sub = ipc.subscriber::<ScanMsg>(&node).unwrap();
    let listener = ipc.listener(&node, Topic::Scan).unwrap();
    ready.send(()).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut got = Vec::new();
    while got.len() < n {
        assert!(
            Instant::now() < deadline,
            "only {} of {n} scans arrived",
            got.len()
        );
        while let Some(s) = sub.receive().unwrap() {
            let mut copy = zeroed_scan();
            *copy = *s;
            on_scan(&copy);
            got.push(copy);
        }
        wait_for_notification(&listener, Duration::from_millis(50)).unwrap();
    }
    got
}

fn check_scans(got: &[Box<ScanMsg>], input: &[RecordedScan]) {
    assert_eq!(got.len(), input.len());
    let mut expect = zeroed_scan();
    for (i, (msg, scan)) in got.iter().zip(input).enumerate() {
        scan.to_scan_msg(i as u64, i as u64, &mut expect).unwrap();
        assert_eq!(msg.seq, i as u64);
        assert_eq!(msg.beam_count, 90);
        let bits = |r: &[f32]| r.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(msg.ranges()), bits(expect.ranges()), "scan {i}");
        assert!(
            msg.ranges()[0].is_nan() == (i % 9 == 0),
            "0 below range_min is invalid"
        );
        assert_eq!((msg.angle_min, msg.angle_increment), (-1.5, 3.0 / 89.0));
        assert_eq!(msg.is_reset(), i == 0);
        assert_eq!(msg.episode, 0);
    }
}

#[test]
fn replay_at_a_rate_delivers_every_scan_bit_for_bit() {
    let pipeline = Pipeline::new("replay_rate");
    let file = std::env::temp_dir().join(format!("{}rate.mcap", pipeline.prefix));
    let input = recorded(40);
    write_mcap(&file, &input);
    let a = args(&pipeline, &file, &["--rate-hz", "2000"]);
    let (ready_tx, ready_rx) = mpsc::channel();
    let ipc = pipeline.ipc.clone();
    let rx = std::thread::spawn(move || receive(&ipc, 40, ready_tx, |_| {}));
    ready_rx.recv().unwrap();
    let summary = replay(&a, &|| false).unwrap();
    assert_eq!(
        (summary.scans, summary.passes, summary.end),
        (40, 1, ReadEnd::Complete)
    );
    let got = rx.join().unwrap();
    check_scans(&got, &input);
    std::fs::remove_file(&file).unwrap();
}

#[test]
fn replay_max_waits_for_each_answer_and_drops_nothing() {
    let pipeline = Pipeline::new("replay_max");
    let file = std::env::temp_dir().join(format!("{}max.mcap", pipeline.prefix));
    // More scans than the scan topic buffers (64): without back-pressure a
    // slow reader would lose some.
    let input = recorded(150);
    write_mcap(&file, &input);
    let a = args(&pipeline, &file, &["--max", "--answer-timeout", "10"]);
    let (ready_tx, ready_rx) = mpsc::channel();
    let ipc = pipeline.ipc.clone();
    // A stand-in filter: answers every scan with its seq, and checks that
    // no scan arrives before the previous one was answered.
    let filter = std::thread::spawn(move || {
        let node = ipc.node("replay_test_filter").unwrap();
        let answers = ipc.publisher::<OccupancyMsg>(&node).unwrap();
        let notifier = ipc.notifier(&node, Topic::Occupancy).unwrap();
        let mut answered = 0u64;
        receive(&ipc, 150, ready_tx, |scan| {
            assert_eq!(scan.seq, answered, "a scan came before the previous answer");
            let mut sample = answers.loan_uninit().unwrap();
            // SAFETY: the slot is ours and sized for an OccupancyMsg; all-zero
            // bytes are a valid OccupancyMsg (integers and floats).
            let msg = unsafe {
                sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
                sample.payload_mut().assume_init_mut()
            };
            msg.seq = scan.seq;
            // SAFETY: fully initialised above.
            unsafe { sample.assume_init() }.send().unwrap();
            notifier.notify().unwrap();
            answered += 1;
        })
    });
    ready_rx.recv().unwrap();
    let summary = replay(&a, &|| false).unwrap();
    assert_eq!(summary.scans, 150);
    let got = filter.join().unwrap();
    check_scans(&got, &input);
    std::fs::remove_file(&file).unwrap();
}

#[test]
fn replay_refuses_bad_flags_and_files_before_publishing() {
    let pipeline = Pipeline::new("replay_bad");
    let missing = Path::new("/nonexistent/recording.mcap");
    let err = replay(&args(&pipeline, missing, &[]), &|| false).unwrap_err();
    assert!(format!("{err:#}").contains("recording.mcap"), "{err:#}");
    let file = std::env::temp_dir().join(format!("{}bad.mcap", pipeline.prefix));
    write_mcap(&file, &recorded(2));
    for (flags, expect) in [
        (&["--rate-hz", "0"][..], "--rate-hz"),
        (&["--start", "5", "--end", "1"][..], "--end 1"),
        (&["--topic", "/other"][..], "no such topic"),
        (
            &["--odom-topic", "/odom"][..],
            "has no such topic (its odometry topics: none)",
        ),
    ] {
        let err = replay(&args(&pipeline, &file, flags), &|| false).unwrap_err();
        assert!(format!("{err:#}").contains(expect), "{flags:?}: {err:#}");
    }
    std::fs::remove_file(&file).unwrap();
}

#[test]
fn replay_gives_each_scan_its_pose_from_the_odometry_topic() {
    use recording::ros2::{Header, Odometry, Time};
    let pipeline = Pipeline::new("replay_odom");
    let file = std::env::temp_dir().join(format!("{}odom.mcap", pipeline.prefix));
    let input = recorded(30);
    // Odometry at twice the scan rate, half a period early: each scan's
    // pose is interpolated between two samples of a straight, turning path.
    let path = |ns: u64| {
        let t = (ns - 4_999_000_000) as f64 * 1e-9;
        (0.2 * t, -0.1 * t, 0.5 * t)
    };
    let mut w = McapWriter::create(&file, &WriterOptions::default()).unwrap();
    for k in 0..61u64 {
        let ns = 4_999_500_000 + k * 500_000;
        let (x, y, yaw) = path(ns);
        let header = Header {
            stamp: Time::from_ns(ns),
            frame_id: "odom".into(),
        };
        w.write(
            "/odom",
            ns,
            ns,
            &Odometry::planar(header, "base_link", x, y, yaw),
        )
        .unwrap();
        if k % 2 == 1 {
            w.write_scan("/scan", &input[(k / 2) as usize]).unwrap();
        }
    }
    w.finish().unwrap();
    let a = args(
        &pipeline,
        &file,
        &[
            "--rate-hz",
            "2000",
            "--topic",
            "/scan",
            "--odom-topic",
            "/odom",
        ],
    );
    let (ready_tx, ready_rx) = mpsc::channel();
    let ipc = pipeline.ipc.clone();
    let rx = std::thread::spawn(move || receive(&ipc, 30, ready_tx, |_| {}));
    ready_rx.recv().unwrap();
    assert_eq!(replay(&a, &|| false).unwrap().scans, 30);
    let got = rx.join().unwrap();
    check_scans(&got, &input);
    for (msg, scan) in got.iter().zip(&input) {
        let (x, y, yaw) = path(scan.stamp_ns);
        let p = msg.pose;
        assert_eq!(p.valid, 1, "scan {}", msg.seq);
        assert!(
            (p.x - x).abs() < 1e-9 && (p.y - y).abs() < 1e-9 && (p.yaw - yaw).abs() < 1e-9,
            "scan {}: {p:?} vs ({x}, {y}, {yaw})",
            msg.seq
        );
    }
    std::fs::remove_file(&file).unwrap();
}

#[test]
fn start_end_and_loop_replay_a_span_again_as_new_episodes() {
    let pipeline = Pipeline::new("replay_loop");
    let file = std::env::temp_dir().join(format!("{}loop.mcap", pipeline.prefix));
    // Scans 1 ms apart: --start 0.010 --end 0.019 is scans 10..=19.
    let input = recorded(40);
    write_mcap(&file, &input);
    let a = args(
        &pipeline,
        &file,
        &[
            "--rate-hz",
            "2000",
            "--start",
            "0.010",
            "--end",
            "0.019",
            "--loop",
        ],
    );
    let (ready_tx, ready_rx) = mpsc::channel();
    let ipc = pipeline.ipc.clone();
    let done = Arc::new(AtomicBool::new(false));
    let done_rx = Arc::clone(&done);
    let rx = std::thread::spawn(move || {
        let got = receive(&ipc, 25, ready_tx, |_| {});
        done_rx.store(true, Ordering::Relaxed);
        got
    });
    ready_rx.recv().unwrap();
    let summary = replay(&a, &|| done.load(Ordering::Relaxed)).unwrap();
    assert!(summary.passes >= 3, "{summary:?}");
    let got = rx.join().unwrap();
    let mut expect = zeroed_scan();
    for (k, msg) in got.iter().take(25).enumerate() {
        let source = &input[10 + k % 10];
        source.to_scan_msg(0, 0, &mut expect).unwrap();
        let bits = |r: &[f32]| r.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(msg.ranges()), bits(expect.ranges()), "scan {k}");
        assert_eq!(msg.seq, k as u64);
        assert_eq!(msg.episode, (k / 10) as u64);
        assert_eq!(msg.is_reset(), k % 10 == 0);
    }
    std::fs::remove_file(&file).unwrap();
}

#[test]
fn the_real_filter_fed_by_replay_max_answers_every_scan_in_order() {
    let pipeline = Pipeline::new("replay_filter");
    let mut filter_args = pipeline.args();
    filter_args.extend(["--untrained", "--budget-ms", "1000"].map(String::from));
    let filter = Child::spawn("filter_process", &filter_args);
    filter.wait_for_line(filter_process::READY_LINE, Duration::from_secs(30));
    let file = std::env::temp_dir().join(format!("{}filter.mcap", pipeline.prefix));
    // More scans than the occupancy topic buffers (16) and the scan topic (64).
    let input = recorded(200);
    write_mcap(&file, &input);
    let summary = replay(&args(&pipeline, &file, &["--max"]), &|| false).unwrap();
    assert_eq!(summary.scans, 200);
    // Replay waited for the answer to each scan before the next; the
    // filter's status says it stepped all 200, none missing or rejected.
    let status = filter.wait_for_line("steps 200,", Duration::from_secs(30));
    assert!(
        status.contains("gaps 0,")
            && status.contains("bad scans 0,")
            && status.contains("resets 1,"),
        "{status}"
    );
    drop(filter);
    std::fs::remove_file(&file).unwrap();
}
