//! A closed stderr or stdout never takes a process down (issue 17).
//!
//! Each role runs with stderr, then with stdout, connected to a pipe whose
//! reader is already gone, so that every write to it fails with EPIPE (as
//! after a journald restart or a `2>&1 | head`): it keeps doing its job —
//! the filter answers every scan, the simulator keeps publishing, the
//! trainer keeps publishing snapshots — through many lost status lines,
//! exits 0 on SIGTERM and removes its shared memory. Each tool whose stdout
//! reader goes away after the first line (`| head -1`) exits quietly with
//! status 0: no panic, no backtrace, no shared memory left behind.
//!
//! Every role and tool runs with `RUST_BACKTRACE=1`, so that a panic or an
//! error printed with `{:?}` would show a backtrace.
//!
//! Needs `cargo build --release --workspace --examples` first.

mod support;

use std::io::{BufRead, BufReader, Read};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::geometry::GridSpec;
use common::ipc::Topic;
use common::msg::{GridGeometry, OccupancyMsg, ScanMsg, WeightsMsg};
use runtime::clock::now_ns;
use simulator::{SimConfig, Simulator};
use support::{Pipeline, ScratchDir};

/// Bound on every wait (against hangs, not a synchronisation delay).
const TIMEOUT: Duration = Duration::from_secs(60);
/// How long a role must keep working with a stream closed, at least: 20 of
/// the 0.05 s status intervals the roles are given here, so that about 20
/// status lines are lost.
const LOSSES: Duration = Duration::from_secs(1);

/// Which of a process's output streams has no reader.
#[derive(Debug, Clone, Copy)]
enum Closed {
    Stdout,
    Stderr,
}

/// A pipe whose read end is already closed: every write to it fails with
/// EPIPE.
fn pipe_without_reader() -> std::io::PipeWriter {
    let (reader, writer) = std::io::pipe().expect("a pipe");
    drop(reader);
    writer
}

/// The command that runs the workspace binary (or example) `name` in
/// `pipeline` with `extra` flags and `RUST_BACKTRACE=1`.
fn command(name: &str, pipeline: &Pipeline, extra: &[&str]) -> Command {
    let program = support::binary(name);
    let mut command = Command::new(&program.path);
    command
        .args(&program.leading_args)
        .args(extra)
        .args(pipeline.args())
        .stdin(Stdio::null())
        .env("RUST_BACKTRACE", "1");
    command
}

/// Collects everything `stream` says until it closes.
fn collect(mut stream: impl Read + Send + 'static) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let mut text = String::new();
        stream.read_to_string(&mut text).ok();
        text
    })
}

/// Waits for `process` to exit (panics after `TIMEOUT`).
fn wait_exit(process: &mut std::process::Child, what: &str) -> ExitStatus {
    let deadline = Instant::now() + TIMEOUT;
    loop {
        if let Some(status) = process.try_wait().expect("the child can be polled") {
            return status;
        }
        assert!(
            Instant::now() < deadline,
            "{what} did not exit within {TIMEOUT:?}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The signs of a panic or of an error printed with its backtrace.
fn assert_no_panic(what: &str, text: &str) {
    assert!(
        !text.contains("panicked") && !text.to_lowercase().contains("backtrace"),
        "{what} panicked or printed a backtrace:\n{text}"
    );
}

/// A role running with one stream closed; killed if the test fails first.
struct Role {
    name: &'static str,
    process: std::process::Child,
    /// The text of the stream that stays open, once the role has exited.
    open: Option<std::thread::JoinHandle<String>>,
}

impl Role {
    fn start(name: &'static str, pipeline: &Pipeline, extra: &[&str], closed: Closed) -> Self {
        let mut command = command(name, pipeline, extra);
        match closed {
            Closed::Stdout => command.stdout(pipe_without_reader()).stderr(Stdio::piped()),
            Closed::Stderr => command.stdout(Stdio::piped()).stderr(pipe_without_reader()),
        };
        let mut process = command
            .spawn()
            .unwrap_or_else(|e| panic!("{name} starts: {e}"));
        let open = match closed {
            Closed::Stdout => collect(process.stderr.take().expect("piped")),
            Closed::Stderr => collect(process.stdout.take().expect("piped")),
        };
        Self {
            name,
            process,
            open: Some(open),
        }
    }

    /// Sends SIGTERM; returns the exit status and the open stream's text.
    fn stop(mut self) -> (ExitStatus, String) {
        // SAFETY: kill(2) on our own child's pid.
        let sent = unsafe { libc::kill(self.process.id() as i32, libc::SIGTERM) };
        assert_eq!(sent, 0, "SIGTERM reaches {}", self.name);
        let status = wait_exit(&mut self.process, self.name);
        let open = self
            .open
            .take()
            .expect("stopped once")
            .join()
            .expect("the reader thread");
        (status, open)
    }
}

impl Drop for Role {
    fn drop(&mut self) {
        if self.process.try_wait().ok().flatten().is_none() {
            self.process.kill().ok();
            self.process.wait().ok();
        }
    }
}

/// Calls `work` (one bounded wait for the role's next piece of work; it
/// returns how many pieces have come so far) until at least `count` have
/// come over at least [`LOSSES`] since the first; panics after `TIMEOUT`.
fn keeps_working(role: &str, count: u64, mut work: impl FnMut() -> u64) -> u64 {
    let deadline = Instant::now() + TIMEOUT;
    let mut first = None;
    loop {
        let done = work();
        if done > 0 {
            let since = *first.get_or_insert_with(Instant::now);
            if done >= count && since.elapsed() >= LOSSES {
                return done;
            }
        }
        assert!(
            Instant::now() < deadline,
            "{role} did only {done} of {count} within {TIMEOUT:?}"
        );
    }
}

/// After a role's stop: exit 0, no panic, the role's closing words on the
/// open stream, and no shared memory left (the test's own ports are gone by
/// then).
fn assert_clean_stop(pipeline: &Pipeline, role: &str, status: ExitStatus, open: &str) {
    assert!(status.success(), "{role}: {status:?}\n{open}");
    assert_no_panic(role, open);
    assert_eq!(pipeline.leftover_shm(), Vec::<String>::new(), "{role}");
}

fn filter_keeps_answering(tag: &str, closed: Closed) {
    let pipeline = Pipeline::new(tag);
    let (filter, answered) = {
        let node = pipeline.ipc.node("broken_pipes_test").unwrap();
        let scans = pipeline.ipc.publisher::<ScanMsg>(&node).unwrap();
        let wake = pipeline.ipc.notifier(&node, Topic::Scan).unwrap();
        let answers = pipeline.ipc.subscriber::<OccupancyMsg>(&node).unwrap();
        let answered_event = pipeline.ipc.listener(&node, Topic::Occupancy).unwrap();
        let filter = Role::start(
            "filter_process",
            &pipeline,
            &[
                "--untrained",
                "--budget-ms",
                "1000",
                "--status-interval",
                "0.05",
            ],
            closed,
        );
        let mut sim = Simulator::new(SimConfig::default(), 1).unwrap();
        let (mut seq, mut answered, mut synced) = (0u64, 0u64, false);
        let answered = keeps_working("filter", 100, || {
            seq += 1;
            sim.step();
            let mut sample = scans.loan_uninit().unwrap();
            // SAFETY: all-zero bytes are a valid ScanMsg; the simulator and
            // the lines below fill in every field that matters.
            let scan = unsafe {
                sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
                sample.payload_mut().assume_init_mut()
            };
            sim.scan_into_msg(scan);
            scan.seq = seq;
            scan.stamp_ns = now_ns();
            // SAFETY: initialised above.
            unsafe { sample.assume_init() }.send().unwrap();
            wake.notify().unwrap();
            // Until it answers a scan as it comes, the filter may still be
            // starting (or answering an earlier scan): wait briefly, then send
            // another. From then on it answers every scan, in order.
            let mut deadline = Instant::now()
                + if synced {
                    TIMEOUT
                } else {
                    Duration::from_millis(50)
                };
            loop {
                if let Some(answer) = answers.receive().unwrap() {
                    answered += 1;
                    if answer.seq == seq {
                        synced = true;
                        break;
                    }
                    assert!(
                        !synced && answer.seq < seq,
                        "one answer per scan, in order: seq {} after scan {seq}",
                        answer.seq
                    );
                    deadline = Instant::now() + TIMEOUT;
                    continue;
                }
                if Instant::now() >= deadline {
                    assert!(
                        !synced,
                        "the filter stopped answering after {answered} answers (scan {seq})"
                    );
                    break;
                }
                answered_event
                    .timed_wait(|_| {}, Duration::from_millis(1))
                    .unwrap();
            }
            answered
        });
        (filter, answered)
    };
    let (status, open) = filter.stop();
    assert_clean_stop(&pipeline, "filter_process", status, &open);
    match closed {
        // Its log says it stopped with its summary.
        Closed::Stdout => assert!(open.contains("filter: stopped:"), "{open}"),
        // The summary (JSON) reached stdout.
        Closed::Stderr => {
            let summary: common::summary::FilterSummary = serde_json::from_str(open.trim())
                .unwrap_or_else(|e| panic!("the summary is a filter summary: {e}: {open}"));
            assert!(
                summary.steps >= answered,
                "{answered} answers, summary {summary:?}"
            );
        }
    }
}

#[test]
fn the_filter_keeps_answering_with_stderr_closed() {
    filter_keeps_answering("bp_filter_err", Closed::Stderr);
}

#[test]
fn the_filter_keeps_answering_with_stdout_closed() {
    filter_keeps_answering("bp_filter_out", Closed::Stdout);
}

fn sim_keeps_publishing(tag: &str, closed: Closed) {
    let pipeline = Pipeline::new(tag);
    let sim = {
        let node = pipeline.ipc.node("broken_pipes_test").unwrap();
        let scans = pipeline.ipc.subscriber::<ScanMsg>(&node).unwrap();
        let wake = pipeline.ipc.listener(&node, Topic::Scan).unwrap();
        let sim = Role::start(
            "sim_process",
            &pipeline,
            &["--rate-hz", "200", "--status-interval", "0.05"],
            closed,
        );
        let (mut received, mut last_seq) = (0u64, None::<u64>);
        keeps_working("sim_process", 100, || {
            // Wakes on the simulator's notification; the timeout also covers
            // the scans published before this listener was seen.
            wake.timed_wait(|_| {}, Duration::from_millis(50)).unwrap();
            while let Some(scan) = scans.receive().unwrap() {
                assert!(last_seq.is_none_or(|s| scan.seq > s), "seq increases");
                last_seq = Some(scan.seq);
                received += 1;
            }
            received
        });
        sim
    };
    let (status, open) = sim.stop();
    assert_clean_stop(&pipeline, "sim_process", status, &open);
    if let Closed::Stdout = closed {
        assert!(
            open.contains("sim_process: done"),
            "its summary line: {open}"
        );
    }
}

#[test]
fn the_simulator_keeps_publishing_with_stderr_closed() {
    sim_keeps_publishing("bp_sim_err", Closed::Stderr);
}

#[test]
fn the_simulator_keeps_publishing_with_stdout_closed() {
    sim_keeps_publishing("bp_sim_out", Closed::Stdout);
}

fn trainer_keeps_training(tag: &str, closed: Closed) {
    let pipeline = Pipeline::new(tag);
    let scratch = ScratchDir::new(tag);
    let out = scratch.join("final.safetensors");
    let out_arg = out.to_str().expect("a UTF-8 temp path");
    let trainer = {
        let node = pipeline.ipc.node("broken_pipes_test").unwrap();
        let snapshots = pipeline.ipc.subscriber::<WeightsMsg>(&node).unwrap();
        let wake = pipeline.ipc.listener(&node, Topic::Weights).unwrap();
        let mut args = test_support::tiny_trainer_args(1);
        args.extend(["--source", "sim", "--iterations", "0", "--out", out_arg].map(String::from));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let trainer = Role::start("trainer_process", &pipeline, &args, closed);
        let (mut received, mut last_version) = (0u64, 0u64);
        keeps_working("trainer_process", 20, || {
            wake.timed_wait(|_| {}, Duration::from_millis(50)).unwrap();
            while let Some(snapshot) = snapshots.receive().unwrap() {
                assert!(snapshot.version > last_version, "versions increase");
                last_version = snapshot.version;
                received += 1;
            }
            received
        });
        trainer
    };
    let (status, open) = trainer.stop();
    assert_clean_stop(&pipeline, "trainer_process", status, &open);
    // Its last act on SIGTERM: the final weights, a loadable file.
    let (_, meta) = network::weight_file::load(&out)
        .unwrap_or_else(|e| panic!("--out was written: {e}\n{open}"));
    assert!(meta.iteration >= 20, "iteration {}", meta.iteration);
}

#[test]
fn the_trainer_keeps_training_with_stderr_closed() {
    trainer_keeps_training("bp_trainer_err", Closed::Stderr);
}

#[test]
fn the_trainer_keeps_training_with_stdout_closed() {
    trainer_keeps_training("bp_trainer_out", Closed::Stdout);
}

/// Runs the tool `name` with `args` while this test publishes occupancy; its
/// stdout reader goes away after the first line. The tool must exit 0
/// without a panic or a backtrace and leave no shared memory behind.
fn tool_stops_quietly(tag: &str, name: &str, args: &[&str]) {
    let pipeline = Pipeline::new(tag);
    {
        let node = pipeline.ipc.node("broken_pipes_test").unwrap();
        let answers = pipeline.ipc.publisher::<OccupancyMsg>(&node).unwrap();
        let wake = pipeline.ipc.notifier(&node, Topic::Occupancy).unwrap();
        let mut tool = command(name, &pipeline, args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{name} starts: {e}"));
        let stderr = collect(tool.stderr.take().expect("piped"));
        // `| head -1`: read one line, then close the read end.
        let (first_line, first) = mpsc::channel();
        let stdout = BufReader::new(tool.stdout.take().expect("piped"));
        std::thread::spawn(move || {
            let line = stdout.lines().next().and_then(Result::ok);
            first_line.send(line).ok();
        });
        let grid = GridSpec::default();
        let deadline = Instant::now() + TIMEOUT;
        let (mut seq, mut line) = (0u64, None);
        let status = loop {
            if let Some(status) = tool.try_wait().unwrap() {
                break status;
            }
            assert!(
                Instant::now() < deadline,
                "{name} did not exit within {TIMEOUT:?} (first line {line:?})"
            );
            seq += 1;
            let mut sample = answers.loan_uninit().unwrap();
            // SAFETY: all-zero bytes are a valid OccupancyMsg.
            let answer = unsafe {
                sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
                sample.payload_mut().assume_init_mut()
            };
            answer.seq = seq;
            answer.scan_stamp_ns = now_ns();
            answer.publish_stamp_ns = now_ns();
            answer.geometry = GridGeometry::from(&grid);
            // SAFETY: initialised above.
            unsafe { sample.assume_init() }.send().unwrap();
            wake.notify().unwrap();
            // Paces the stream (about 200 answers a second) while waiting
            // for the first line.
            if let Ok(first_line) = first.recv_timeout(Duration::from_millis(5)) {
                line = Some(first_line.unwrap_or_else(|| panic!("{name} printed no line")));
            }
        };
        let stderr = stderr.join().expect("the reader thread");
        assert!(
            line.is_some(),
            "{name} exited before its first line: {status:?}\n{stderr}"
        );
        assert!(status.success(), "{name}: {status:?}\n{stderr}");
        assert_no_panic(name, &stderr);
    }
    assert_eq!(pipeline.leftover_shm(), Vec::<String>::new(), "{name}");
}

#[test]
fn view_plain_exits_quietly_when_its_reader_goes_away() {
    tool_stops_quietly("bp_view", "deeptrack", &["view", "--plain"]);
}

#[test]
fn topic_echo_exits_quietly_when_its_reader_goes_away() {
    tool_stops_quietly("bp_echo", "deeptrack", &["topic", "echo", "occupancy"]);
}

#[test]
fn the_example_consumer_exits_quietly_when_its_reader_goes_away() {
    tool_stops_quietly("bp_consumer", "examples/occupancy_consumer", &[]);
}

/// A user error is one line naming what was wrong, never anyhow's `{:?}`
/// with a backtrace (even with `RUST_BACKTRACE=1`).
#[test]
fn a_tool_error_is_one_line_without_a_backtrace() {
    let pipeline = Pipeline::new("bp_bad_rate");
    let output = command("examples/scanner_publisher", &pipeline, &["--rate-hz", "0"])
        .output()
        .expect("scanner_publisher runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert_eq!(
        stderr.trim_end(),
        "scanner_publisher: error: Unable to publish at --rate-hz 0 since it is not a positive number"
    );
}
