//! `deeptrack record`: what the real simulator and filter publish arrives in
//! the MCAP file bit for bit (read back by our reader and by the `mcap`
//! crate's own), replays bit for bit, survives `kill -9` up to its last
//! flushed chunk, and bad flags are one-line errors.

mod support;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use clap::Parser;
use common::ipc::{IpcConfig, TopicPayload, wait_for_notification};
use common::msg::{OccupancyMsg, ScanMsg, WeightsMsg};
use deeptrack::cli::{Cli, Command as Subcommand};
use deeptrack::record::{
    OCCUPANCY_CHANNEL, OCCUPANCY_GRID_CHANNEL, READY_LINE, SCAN_CHANNEL, TRUTH_CHANNEL,
};
use deeptrack::replay::{ReplayArgs, replay};
use recording::ros2::{CdrMessage, Occupancy, OccupancyGrid, Truth};
use recording::{ReadEnd, RecordedScan};
use support::{Child, Pipeline, ScratchDir, binary, filter_args};
use test_support::{tiny_grid, tiny_grid_args};

const LONG: Duration = Duration::from_secs(60);

fn bits(r: &[f32]) -> Vec<u32> {
    r.iter().map(|v| v.to_bits()).collect()
}

/// Collects `pick(message)` for every message on `T`'s topic of `ipc` in a
/// thread of its own, until `enough` holds for what it has or `stop` is
/// set; returns once its subscriber exists.
fn collect<T: TopicPayload, R: Send + 'static>(
    ipc: &IpcConfig,
    pick: fn(&T) -> R,
    enough: impl Fn(&[R]) -> bool + Send + 'static,
    stop: Arc<AtomicBool>,
) -> JoinHandle<Vec<R>> {
    let (ready_tx, ready_rx) = mpsc::channel();
    let ipc = ipc.clone();
    let handle = std::thread::spawn(move || {
        let node = ipc.node("record_test_rx").unwrap();
        let sub = ipc.subscriber::<T>(&node).unwrap();
        let listener = ipc.listener(&node, T::TOPIC).unwrap();
        ready_tx.send(()).unwrap();
        let deadline = Instant::now() + LONG;
        let mut got = Vec::new();
        while !enough(&got) && !stop.load(Ordering::Relaxed) {
            assert!(
                Instant::now() < deadline,
                "only {} messages came",
                got.len()
            );
            while let Some(m) = sub.receive().unwrap() {
                got.push(pick(&m));
            }
            wait_for_notification(&listener, Duration::from_millis(50)).unwrap();
        }
        got
    });
    ready_rx.recv().expect("the collector subscribes");
    handle
}

fn live_scan(m: &ScanMsg) -> (u64, RecordedScan) {
    (m.seq, RecordedScan::from_scan_msg(m, "laser"))
}

/// The recorder on `pipeline`, writing `out`, once it is ready.
fn start_recorder(pipeline: &Pipeline, out: &Path, extra: &[&str]) -> Child {
    let mut args = vec![
        "record".to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    args.extend(pipeline.args());
    args.extend(extra.iter().map(|s| s.to_string()));
    let recorder = Child::spawn("deeptrack", &args);
    recorder.wait_for_line(READY_LINE, LONG);
    recorder
}

/// Stops the recorder with `signal` and returns its summary line.
fn stop_recorder(mut recorder: Child, signal: i32) -> String {
    recorder.process.signal(signal).unwrap();
    let line = recorder.wait_for_line("record: done", LONG);
    let status = recorder
        .process
        .wait_timeout(LONG)
        .unwrap()
        .expect("the recorder exits");
    assert!(status.success(), "{status:?}");
    line
}

/// The simulator on the tiny grid: `steps` scans of 90 beams at 200 Hz (0: until stopped).
fn start_sim(pipeline: &Pipeline, steps: u64) -> Child {
    let mut args = pipeline.args();
    args.extend(tiny_grid_args());
    args.extend(
        [
            "--steps",
            &steps.to_string(),
            "--rate-hz",
            "200",
            "--seed",
            "7",
            "--beams",
            "90",
        ]
        .map(String::from),
    );
    Child::spawn("sim_process", &args)
}

fn read_scans(path: &Path) -> (Vec<RecordedScan>, Option<ReadEnd>) {
    let mut reader = recording::open(path, None).unwrap();
    let scans = (&mut reader).map(|s| s.unwrap()).collect();
    (scans, reader.end())
}

fn assert_same_scan(got: &RecordedScan, live: &RecordedScan, what: &str) {
    assert_eq!(got.stamp_ns, live.stamp_ns, "{what}");
    assert_eq!(got.frame_id, "laser", "{what}");
    assert_eq!(bits(&got.ranges), bits(&live.ranges), "{what}");
    let (g, l) = (got.geometry, live.geometry);
    assert_eq!(g.beam_count, l.beam_count, "{what}");
    for (a, b) in [
        (g.angle_min, l.angle_min),
        (g.angle_increment, l.angle_increment),
        (g.range_min, l.range_min),
        (g.range_max, l.range_max),
        (g.scan_time, l.scan_time),
        (g.time_increment, l.time_increment),
    ] {
        assert_eq!(a.to_bits(), b.to_bits(), "{what}");
    }
}

fn replay_args(pipeline: &Pipeline, file: &Path) -> ReplayArgs {
    let mut argv = vec![
        "deeptrack".to_string(),
        "replay".into(),
        file.display().to_string(),
    ];
    argv.extend(pipeline.args());
    argv.extend(["--max", "--answer-timeout", "20"].map(String::from));
    match Cli::parse_from(argv).command {
        Some(Subcommand::Replay(a)) => a,
        other => panic!("not a replay command: {other:?}"),
    }
}

/// A stand-in filter on `ipc`: answers each of `n` scans with its seq (so
/// that `replay --max` sends the next) and returns them as received.
fn stand_in_filter(ipc: &IpcConfig, n: usize) -> JoinHandle<Vec<RecordedScan>> {
    let (ready_tx, ready_rx) = mpsc::channel();
    let ipc = ipc.clone();
    let handle = std::thread::spawn(move || {
        let node = ipc.node("record_test_filter").unwrap();
        let scans = ipc.subscriber::<ScanMsg>(&node).unwrap();
        let listener = ipc.listener(&node, common::ipc::Topic::Scan).unwrap();
        let answers = ipc.publisher::<OccupancyMsg>(&node).unwrap();
        let notifier = ipc.notifier(&node, common::ipc::Topic::Occupancy).unwrap();
        ready_tx.send(()).unwrap();
        let deadline = Instant::now() + LONG;
        let mut got = Vec::new();
        while got.len() < n {
            assert!(
                Instant::now() < deadline,
                "only {} of {n} scans were replayed",
                got.len()
            );
            while let Some(scan) = scans.receive().unwrap() {
                got.push(RecordedScan::from_scan_msg(&scan, "laser"));
                let mut sample = answers.loan_uninit().unwrap();
                // SAFETY: the slot is ours and sized for an OccupancyMsg;
                // all-zero bytes are a valid OccupancyMsg (integers and floats).
                let msg = unsafe {
                    sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
                    sample.payload_mut().assume_init_mut()
                };
                msg.seq = scan.seq;
                // SAFETY: fully initialised above.
                unsafe { sample.assume_init() }.send().unwrap();
                notifier.notify().unwrap();
            }
            wait_for_notification(&listener, Duration::from_millis(50)).unwrap();
        }
        got
    });
    ready_rx.recv().expect("the stand-in filter subscribes");
    handle
}

#[test]
fn the_simulators_scans_are_recorded_and_replayed_bit_for_bit() {
    const N: usize = 60;
    let pipeline = Pipeline::new("rec_rt");
    let dir = ScratchDir::new("rec_rt");
    let out = dir.join("sim.mcap");
    let recorder = start_recorder(&pipeline, &out, &[]);
    let stop = Arc::new(AtomicBool::new(false));
    let live = collect(&pipeline.ipc, live_scan, |got: &[_]| got.len() >= N, stop);
    let sim = start_sim(&pipeline, N as u64);
    sim.wait_for_line("sim_process: done", LONG);
    let live = live.join().unwrap();
    let summary = stop_recorder(recorder, libc::SIGINT);
    assert!(
        summary.contains(&format!("{SCAN_CHANNEL}={N} "))
            && summary.contains(&format!("{TRUTH_CHANNEL}={N} "))
            && summary.contains(&format!("{OCCUPANCY_CHANNEL}=0 "))
            && summary.contains(&format!("path={}", out.display())),
        "{summary}"
    );
    let bytes = std::fs::metadata(&out).unwrap().len();
    assert!(summary.contains(&format!("bytes={bytes} ")), "{summary}");

    let (recorded, end) = read_scans(&out);
    assert_eq!(end, Some(ReadEnd::Complete));
    assert_eq!(recorded.len(), N);
    for (i, (got, (seq, live))) in recorded.iter().zip(&live).enumerate() {
        assert_eq!(*seq, i as u64);
        assert_same_scan(got, live, &format!("scan {i}"));
    }
    let (_, topics, _) = recording::topics(&out).unwrap();
    let truth = topics.iter().find(|t| t.topic == TRUTH_CHANNEL).unwrap();
    assert_eq!(
        (truth.type_name.as_str(), truth.message_count),
        (Truth::TYPE_NAME, N as u64)
    );

    // Recorded → replayed: the scans come back bit for bit (REP 117 as
    // replay applies it to any recording).
    let replay_pipeline = Pipeline::new("rec_rt_replay");
    let filter = stand_in_filter(&replay_pipeline.ipc, N);
    let done = replay(&replay_args(&replay_pipeline, &out), &|| false).unwrap();
    assert_eq!((done.scans, done.end), (N as u64, ReadEnd::Complete));
    let replayed = filter.join().unwrap();
    let mut expect = zeroed_scan();
    for (i, (got, (_, live))) in replayed.iter().zip(&live).enumerate() {
        live.to_scan_msg(i as u64, i as u64, &mut expect).unwrap();
        assert_eq!(
            bits(&got.ranges),
            bits(expect.ranges()),
            "replayed scan {i}"
        );
        assert_eq!(got.geometry, live.geometry, "replayed scan {i}");
    }
}

fn zeroed_scan() -> Box<ScanMsg> {
    // SAFETY: ScanMsg is plain old data, valid as all-zero bytes.
    unsafe { test_support::boxed_filled(0) }
}

/// What the test keeps of a live answer.
struct LiveAnswer {
    seq: u64,
    probabilities: Vec<f32>,
}

fn live_answer(m: &OccupancyMsg) -> LiveAnswer {
    let cells = m.geometry.width as usize * m.geometry.height as usize;
    LiveAnswer {
        seq: m.seq,
        probabilities: m.probabilities[..cells].to_vec(),
    }
}

#[test]
fn the_filters_answers_are_recorded_as_grids_and_at_full_precision() {
    const N: usize = 40;
    let pipeline = Pipeline::new("rec_filter");
    let dir = ScratchDir::new("rec_filter");
    let out = dir.join("filter.mcap");
    let grid_flags = tiny_grid_args();
    let grid_flags: Vec<&str> = grid_flags.iter().map(String::as_str).collect();
    let filter = Child::spawn("filter_process", &filter_args(&pipeline, &grid_flags));
    filter.wait_for_line(filter_process::READY_LINE, LONG);
    let recorder = start_recorder(&pipeline, &out, &["--topics", "scan,occupancy"]);
    let stop = Arc::new(AtomicBool::new(false));
    let live = collect(&pipeline.ipc, live_answer, |got: &[_]| got.len() >= N, stop);
    let _sim = start_sim(&pipeline, N as u64);
    let live = live.join().unwrap();
    let summary = stop_recorder(recorder, libc::SIGTERM);
    assert!(
        summary.contains(&format!("{OCCUPANCY_GRID_CHANNEL}={N} "))
            && summary.contains(&format!("{OCCUPANCY_CHANNEL}={N} ")),
        "{summary}"
    );

    // The mcap crate's own reader, then our CDR decoders.
    let bytes = std::fs::read(&out).unwrap();
    let (mut grids, mut full) = (BTreeMap::new(), BTreeMap::new());
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(
            (
                schema.encoding.as_str(),
                m.channel.message_encoding.as_str()
            ),
            ("ros2msg", "cdr")
        );
        match m.channel.topic.as_str() {
            OCCUPANCY_GRID_CHANNEL => {
                assert_eq!(schema.name, OccupancyGrid::TYPE_NAME);
                let g = OccupancyGrid::decode(&m.data).unwrap();
                grids.insert((g.header.stamp.sec, g.header.stamp.nanosec), g);
            }
            OCCUPANCY_CHANNEL => {
                assert_eq!(schema.name, Occupancy::TYPE_NAME);
                let o = Occupancy::decode(&m.data).unwrap();
                assert_eq!(m.log_time, o.publish_stamp_ns);
                full.insert(o.seq, o);
            }
            other => assert_eq!(other, SCAN_CHANNEL),
        }
    }
    assert_eq!((grids.len(), full.len()), (N, N));
    let spec = tiny_grid();
    let (w, h, res) = (spec.width, spec.height, spec.resolution as f64);
    for answer in &live {
        let o = &full[&answer.seq];
        assert_eq!(
            bits(&o.probabilities),
            bits(&answer.probabilities),
            "answer {}",
            answer.seq
        );
        assert_eq!(o.header.frame_id, "laser");
        let g = &grids[&(o.header.stamp.sec, o.header.stamp.nanosec)];
        assert_eq!(g.header.frame_id, "laser");
        assert_eq!((g.info.width as usize, g.info.height as usize), (w, h));
        assert_eq!(g.info.resolution, spec.resolution);
        // The map's corner: the outer corner of grid cell (height-1, 0),
        // the map's +x along the scanner's -y (yaw -90°).
        let [x, y, z] = g.info.origin.position;
        assert_eq!(
            (x, y, z),
            (
                (spec.robot_row as f64 - h as f64 + 0.5) * res,
                (spec.robot_col as f64 + 0.5) * res,
                0.0
            )
        );
        let half = -std::f64::consts::FRAC_PI_4;
        assert_eq!(
            g.info.origin.orientation,
            [0.0, 0.0, half.sin(), half.cos()]
        );
        for row in 0..h {
            for col in 0..w {
                let p = answer.probabilities[row * w + col];
                let percent = (p.clamp(0.0, 1.0) * 100.0).round() as i8;
                assert_eq!(
                    g.data[(h - 1 - row) * w + col],
                    percent,
                    "row {row} col {col}"
                );
            }
        }
    }
    drop(filter);
}

#[test]
fn a_recorder_killed_with_sigkill_leaves_a_file_readable_to_its_last_chunk() {
    let pipeline = Pipeline::new("rec_kill");
    let dir = ScratchDir::new("rec_kill");
    let out = dir.join("killed.mcap");
    let recorder = start_recorder(
        &pipeline,
        &out,
        &["--topics", "scan", "--flush-every", "0.05"],
    );
    let stop = Arc::new(AtomicBool::new(false));
    let live = collect(&pipeline.ipc, live_scan, |_: &[_]| false, Arc::clone(&stop));
    let sim = start_sim(&pipeline, 0);
    sim.wait_for_line("sim_process: publishing", LONG);
    // Wait (bounded) until several chunks are down.
    let deadline = Instant::now() + LONG;
    while std::fs::metadata(&out).map_or(0, |m| m.len()) < 20_000 {
        assert!(Instant::now() < deadline, "the recorder wrote too little");
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut recorder = recorder;
    recorder.process.signal(libc::SIGKILL).unwrap();
    recorder
        .process
        .wait_timeout(LONG)
        .unwrap()
        .expect("the recorder dies");
    drop(sim);
    stop.store(true, Ordering::Relaxed);
    let live = live.join().unwrap();
    assert!(
        !recorder.lines().iter().any(|l| l.contains("record: done")),
        "killed before finishing"
    );

    let (recorded, end) = read_scans(&out);
    let len = std::fs::metadata(&out).unwrap().len();
    let Some(ReadEnd::Truncated { offset, file_len }) = end else {
        panic!("{end:?}");
    };
    assert_eq!(file_len, len);
    assert!(recorded.len() >= 10, "{} scans", recorded.len());
    // In order, the live stream's first scans, none missing.
    for (i, (got, (seq, live))) in recorded.iter().zip(&live).enumerate() {
        assert_eq!(*seq, i as u64);
        assert_same_scan(got, live, &format!("scan {i}"));
    }
    // The part read ends on a record boundary: the mcap crate walks it
    // whole, and it holds exactly the scans read.
    let bytes = std::fs::read(&out).unwrap();
    let messages = mcap::read::LinearReader::sans_magic(&bytes[8..offset as usize])
        .map(|r| r.unwrap())
        .filter(|r| matches!(r, mcap::records::Record::Message { .. }))
        .count();
    assert_eq!(messages, recorded.len());
}

/// `deeptrack ARGS` run to its end: exit code and stderr.
fn run_launcher(args: &[String]) -> (Option<i32>, String) {
    let program = binary("deeptrack");
    let out = Command::new(&program.path)
        .args(&program.leading_args)
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_flags_and_paths_are_one_line_errors_naming_them() {
    let pipeline = Pipeline::new("rec_bad");
    let dir = ScratchDir::new("rec_bad");
    let with = |extra: &[&str]| {
        let mut args = vec!["record".to_string()];
        args.extend(pipeline.args());
        args.extend(extra.iter().map(|s| s.to_string()));
        args
    };
    let out = dir.arg("x.mcap");
    for (extra, expect) in [
        (
            &["--seconds", "0"][..],
            "Unable to record for --seconds 0 since",
        ),
        (&["--flush-every", "-1"][..], "--flush-every -1"),
    ] {
        let mut args = with(extra);
        args.extend(["--out".into(), out.clone()]);
        let (code, stderr) = run_launcher(&args);
        assert_eq!(code, Some(1), "{stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(
            stderr.starts_with("deeptrack: error: ") && stderr.contains(expect),
            "{stderr}"
        );
    }
    let missing_dir = dir.join("no/such/dir/x.mcap");
    let (code, stderr) = run_launcher(&with(&[
        "--out",
        missing_dir.to_str().unwrap(),
        "--seconds",
        "1",
    ]));
    assert_eq!(code, Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains(&format!(
            "Unable to create the recording {}",
            missing_dir.display()
        )),
        "{stderr}"
    );
    // clap's own error: the flag and the value on the first line.
    let (code, stderr) = run_launcher(&with(&["--out", &out, "--topics", "scan,bogus"]));
    assert_eq!(code, Some(2), "{stderr}");
    let first = stderr.lines().next().unwrap();
    assert!(
        first.contains("'bogus'") && first.contains("--topics"),
        "{stderr}"
    );
    assert!(!Path::new(&out).exists());

    // A topic that has all the subscribers its QoS allows refuses the recorder.
    let node = pipeline.ipc.node("rec_bad_readers").unwrap();
    let _readers: Vec<_> = (0..WeightsMsg::QOS.max_subscribers)
        .map(|_| pipeline.ipc.subscriber::<WeightsMsg>(&node).unwrap())
        .collect();
    let (code, stderr) = run_launcher(&with(&["--out", &out, "--topics", "scan,weights"]));
    assert_eq!(code, Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    let service = pipeline.ipc.service_path(common::ipc::Topic::Weights);
    assert!(
        stderr.contains(&format!(
            "Unable to record --topics weights since {service} already has the 4 subscribers"
        )),
        "{stderr}"
    );
    assert!(
        !Path::new(&out).exists(),
        "no file for a recording that never started"
    );
}

#[test]
fn the_command_line_defaults_to_every_topic() {
    let parsed = Cli::parse_from(["deeptrack", "record", "--out", "x.mcap"]);
    let Some(Subcommand::Record(args)) = parsed.command else {
        panic!("{parsed:?}");
    };
    assert_eq!(args.topics, common::ipc::Topic::ALL.to_vec());
    assert_eq!((args.seconds, args.flush_every), (None, 1.0));
}

/// The Python oracle of `recording/tests/oracle.rs` (`DEEPTRACK_PYORACLE`
/// names a Python with `mcap` and `mcap-ros2-support`; `.ci/run` sets it
/// up), or `None` after saying the test is skipped.
fn python() -> Option<String> {
    match std::env::var("DEEPTRACK_PYORACLE") {
        Ok(p) if !p.is_empty() => Some(p),
        _ => {
            println!("SKIPPED: DEEPTRACK_PYORACLE is not set (see .ci/run)");
            None
        }
    }
}

/// Publishes one weights snapshot header (`run_id`, `version`; the
/// tensors zero) on `ipc`, as a trainer would; returns the publisher,
/// whose samples go when it goes.
fn publish_weights(ipc: &IpcConfig, run_id: u64, version: u64) -> impl Drop {
    let node = ipc.node("record_test_trainer").unwrap();
    let publisher = ipc.publisher::<WeightsMsg>(&node).unwrap();
    let notifier = ipc.notifier(&node, common::ipc::Topic::Weights).unwrap();
    let mut sample = publisher.loan_uninit().unwrap();
    // SAFETY: the slot is ours and sized for a WeightsMsg; all-zero bytes
    // are a valid WeightsMsg (integers and floats).
    let msg = unsafe {
        sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
        sample.payload_mut().assume_init_mut()
    };
    msg.run_id = run_id;
    msg.version = version;
    msg.geometry = common::msg::GridGeometry::from(&tiny_grid());
    // SAFETY: fully initialised above.
    unsafe { sample.assume_init() }.send().unwrap();
    notifier.notify().unwrap();
    publisher
}

#[test]
fn python_mcap_ros2_decodes_every_channel_the_recorder_writes() {
    let Some(python) = python() else { return };
    const N: usize = 30;
    let pipeline = Pipeline::new("rec_oracle");
    let dir = ScratchDir::new("rec_oracle");
    let out = dir.join("all.mcap");
    let grid_flags = tiny_grid_args();
    let grid_flags: Vec<&str> = grid_flags.iter().map(String::as_str).collect();
    let filter = Child::spawn("filter_process", &filter_args(&pipeline, &grid_flags));
    filter.wait_for_line(filter_process::READY_LINE, LONG);
    let recorder = start_recorder(&pipeline, &out, &[]);
    let stop = Arc::new(AtomicBool::new(false));
    let live = collect(
        &pipeline.ipc,
        live_answer,
        |got: &[_]| got.len() >= N,
        Arc::clone(&stop),
    );
    let statuses = collect(
        &pipeline.ipc,
        |m: &common::msg::StatusMsg| m.pid,
        |got: &[_]| !got.is_empty(),
        stop,
    );
    let _trainer = publish_weights(&pipeline.ipc, 0xabc, 3);
    let _sim = start_sim(&pipeline, N as u64);
    let live = live.join().unwrap();
    statuses.join().unwrap();
    let summary = stop_recorder(recorder, libc::SIGTERM);

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("recording/tests/oracle/oracle.py");
    let decoded = Command::new(&python)
        .arg(script)
        .arg("decode")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        decoded.status.success(),
        "{}",
        String::from_utf8_lossy(&decoded.stderr)
    );
    let items: Vec<serde_json::Value> = serde_json::from_slice(&decoded.stdout).unwrap();
    let on = |channel: &str| -> Vec<&serde_json::Value> {
        items.iter().filter(|m| m["topic"] == channel).collect()
    };
    use deeptrack::record::{STATUS_CHANNEL, WEIGHTS_CHANNEL};
    for (channel, schema) in [
        (SCAN_CHANNEL, "sensor_msgs/msg/LaserScan"),
        (OCCUPANCY_GRID_CHANNEL, "nav_msgs/msg/OccupancyGrid"),
        (OCCUPANCY_CHANNEL, "deeptrack_msgs/msg/Occupancy"),
        (TRUTH_CHANNEL, "deeptrack_msgs/msg/Truth"),
        (WEIGHTS_CHANNEL, "deeptrack_msgs/msg/WeightsVersion"),
        (STATUS_CHANNEL, "deeptrack_msgs/msg/Status"),
    ] {
        let messages = on(channel);
        assert!(!messages.is_empty(), "nothing decoded on {channel}");
        assert!(
            summary.contains(&format!("{channel}={} ", messages.len())),
            "{channel}: {} decoded; {summary}",
            messages.len()
        );
        assert!(
            messages
                .iter()
                .all(|m| m["schema"] == schema && m["encoding"] == "cdr")
        );
    }
    for (channel, n) in [
        (SCAN_CHANNEL, N),
        (TRUTH_CHANNEL, N),
        (OCCUPANCY_CHANNEL, N),
    ] {
        assert_eq!(on(channel).len(), n, "{channel}");
    }
    let truth_seqs: Vec<u64> = on(TRUTH_CHANNEL)
        .iter()
        .map(|m| m["seq"].as_u64().unwrap())
        .collect();
    assert_eq!(truth_seqs, (0..N as u64).collect::<Vec<_>>());
    let full = on(OCCUPANCY_CHANNEL);
    for answer in &live {
        let m = full.iter().find(|m| m["seq"] == answer.seq).unwrap();
        let expect: Vec<serde_json::Value> = answer
            .probabilities
            .iter()
            .map(|p| {
                if p.is_nan() {
                    "nan".into()
                } else {
                    p.to_bits().into()
                }
            })
            .collect();
        assert_eq!(
            m["probabilities"],
            serde_json::Value::Array(expect),
            "answer {}",
            answer.seq
        );
    }
    let weights = on(WEIGHTS_CHANNEL);
    assert_eq!(
        (
            weights[0]["run_id"].as_u64(),
            weights[0]["version"].as_u64()
        ),
        (Some(0xabc), Some(3))
    );
    assert!(
        on(STATUS_CHANNEL)
            .iter()
            .any(|m| m["pid"] == filter.process.pid())
    );
}

#[test]
fn an_answer_whose_geometry_no_consumer_can_use_is_skipped_and_counted() {
    let pipeline = Pipeline::new("rec_skip");
    let dir = ScratchDir::new("rec_skip");
    let out = dir.join("skip.mcap");
    let recorder = start_recorder(&pipeline, &out, &["--topics", "occupancy"]);
    let node = pipeline.ipc.node("record_test_bad_filter").unwrap();
    let answers = pipeline.ipc.publisher::<OccupancyMsg>(&node).unwrap();
    let notifier = pipeline
        .ipc
        .notifier(&node, common::ipc::Topic::Occupancy)
        .unwrap();
    for (seq, geometry) in [
        (0, common::msg::GridGeometry::from(&tiny_grid())),
        // Zero width: no grid.
        (
            1,
            common::msg::GridGeometry {
                width: 0,
                ..common::msg::GridGeometry::from(&tiny_grid())
            },
        ),
        (2, common::msg::GridGeometry::from(&tiny_grid())),
    ] {
        let mut sample = answers.loan_uninit().unwrap();
        // SAFETY: the slot is ours and sized for an OccupancyMsg; all-zero
        // bytes are a valid OccupancyMsg (integers and floats).
        let msg = unsafe {
            sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
            sample.payload_mut().assume_init_mut()
        };
        msg.seq = seq;
        msg.geometry = geometry;
        // SAFETY: fully initialised above.
        unsafe { sample.assume_init() }.send().unwrap();
        notifier.notify().unwrap();
    }
    recorder.wait_for_line("record: skipping a message on occupancy since", LONG);
    let summary = stop_recorder(recorder, libc::SIGTERM);
    assert!(
        summary.contains(&format!("{OCCUPANCY_CHANNEL}=2 skipped=1 ")),
        "{summary}"
    );
}

/// A scan's stamp and pose, as the filter gets it.
fn live_pose(m: &ScanMsg) -> (u64, common::msg::ScanPose) {
    (m.stamp_ns, m.pose)
}

#[test]
fn a_driving_robots_poses_are_recorded_as_odometry_that_replay_reads_back() {
    use deeptrack::record::ODOM_CHANNEL;
    use recording::poses::PoseSource;
    const N: usize = 40;
    let pipeline = Pipeline::new("rec_odom");
    let dir = ScratchDir::new("rec_odom");
    let out = dir.join("drive.mcap");
    let recorder = start_recorder(&pipeline, &out, &["--topics", "scan"]);
    let stop = Arc::new(AtomicBool::new(false));
    let live = collect(&pipeline.ipc, live_pose, |got: &[_]| got.len() >= N, stop);
    let mut args = pipeline.args();
    args.extend(
        [
            "--world",
            "people-indoor",
            "--resolution",
            "0.2",
            "--grid-width",
            "40",
            "--grid-height",
            "40",
            "--robot-row",
            "20",
            "--robot-col",
            "20",
            "--robot-motion",
            "drive",
            "--rate-hz",
            "200",
            "--steps",
            &N.to_string(),
            "--seed",
            "3",
        ]
        .map(String::from),
    );
    let sim = Child::spawn("sim_process", &args);
    sim.wait_for_line("sim_process: done", LONG);
    let live = live.join().unwrap();
    let summary = stop_recorder(recorder, libc::SIGINT);
    assert!(
        summary.contains(&format!("{ODOM_CHANNEL}={N} ")),
        "{summary}"
    );
    let source = PoseSource::Odometry {
        topic: ODOM_CHANNEL.into(),
    };
    let mut reader = recording::open_with_poses(&out, None, Some(&source)).unwrap();
    let replayed: Vec<RecordedScan> = (&mut reader).map(|s| s.unwrap()).collect();
    assert_eq!(replayed.len(), N);
    assert_eq!(reader.unposed(), 0);
    let mut moved = 0.0f64;
    for (scan, (stamp, pose)) in replayed.iter().zip(&live) {
        assert_eq!(scan.stamp_ns, *stamp);
        let (x, y, yaw) = pose.get().expect("a driving robot's scans carry a pose");
        let p = scan.pose.unwrap();
        // The same stamp hits the odometry sample itself: exact but for the
        // quaternion's yaw round trip.
        assert_eq!((p.x, p.y), (x, y));
        assert!((p.yaw - yaw).abs() < 1e-12, "{} vs {yaw}", p.yaw);
        moved = moved.max(x.hypot(y));
    }
    assert!(moved > 0.05, "the robot drove {moved} m");
}
