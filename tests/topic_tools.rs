//! `deeptrack topic list|info|hz|echo|bw` against the real simulator and
//! filter, their output parsed as a user's script would; `topic hz` of a
//! sparse topic with history (weights) reading "n/a" where a rate or an age
//! does not apply; bad flags refused by message and exit code; and every
//! reader (`topic echo`, the example consumer, `view --plain`) saying "no
//! publisher on … yet" within 2 s on an instance where nothing runs.
//!
//! Needs `cargo build --release --workspace --examples` first.

mod support;

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::ipc::{IpcConfig, Topic};
use common::msg::{OccupancyMsg, WeightsMsg};
use deeptrack::stages;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;
use serde_json::Value;
use support::{Child, Pipeline};

/// Bound on every wait (against hangs, not a synchronisation delay).
const TIMEOUT: Duration = Duration::from_secs(60);
/// The simulator's scan rate, so the filter's answer rate.
const RATE_HZ: f64 = 50.0;

/// `deeptrack topic ARGS… <pipeline flags>` to completion: its stdout.
fn topic(pipeline: &Pipeline, args: &[&str]) -> String {
    let mut all: Vec<String> = std::iter::once("topic".to_string())
        .chain(args.iter().map(|s| s.to_string()))
        .collect();
    all.extend(pipeline.args());
    let mut tool = Child::spawn("deeptrack", &all);
    let status = tool
        .process
        .wait_timeout(TIMEOUT)
        .unwrap()
        .unwrap_or_else(|| panic!("topic {args:?} did not exit within {TIMEOUT:?}"));
    assert!(
        status.success(),
        "topic {args:?}: {status:?} {:?}",
        tool.lines()
    );
    tool.process.stdout()
}

/// The number after `key ` in `line` ("rate 49.9 Hz" → 49.9 for "rate").
fn number_after(line: &str, key: &str) -> f64 {
    let rest = line
        .split_once(&format!("{key} "))
        .unwrap_or_else(|| panic!("no {key:?} in {line:?}"))
        .1;
    let word = rest.split([' ', ',']).next().unwrap();
    word.parse()
        .unwrap_or_else(|e| panic!("{key} {word:?} in {line:?}: {e}"))
}

/// Whether a measured rate is the simulator's, give or take a loaded
/// machine.
fn near_the_scan_rate(rate: f64) -> bool {
    (RATE_HZ * 0.5..=RATE_HZ * 1.5).contains(&rate)
}

#[test]
fn the_topic_tools_describe_a_running_pipeline() {
    let pipeline = Pipeline::new("topic_tools");
    let ipc = &pipeline.ipc;
    let filter = Child::spawn("filter_process", &stages::filter_args(ipc, None, &[]));
    filter.wait_for_line(stages::FILTER_READY, TIMEOUT);
    let sim = Child::spawn("sim_process", &stages::sim_args(ipc, RATE_HZ, 5, 0));
    sim.wait_for_line(sim_process::READY_LINE, TIMEOUT);
    // This test's own subscriber, for `topic info` to find; waiting for an
    // answer on it also makes sure the filter answers before measuring.
    let node = ipc.node("topic_tools_test").unwrap();
    let answers = ipc.subscriber::<OccupancyMsg>(&node).unwrap();
    let deadline = Instant::now() + TIMEOUT;
    while answers.receive().unwrap().is_none() {
        assert!(Instant::now() < deadline, "no answer within {TIMEOUT:?}");
        std::thread::sleep(Duration::from_millis(5));
    }

    // list: every topic of the instance once, by its service name.
    let service = |t: Topic| ipc.service_path(t);
    let listed: Vec<String> = topic(&pipeline, &["list"])
        .lines()
        .map(str::to_string)
        .collect();
    let expected: BTreeSet<String> = Topic::ALL.into_iter().map(service).collect();
    assert_eq!(
        listed.iter().cloned().collect::<BTreeSet<_>>(),
        expected,
        "{listed:?}"
    );
    assert_eq!(listed.len(), expected.len(), "each once: {listed:?}");

    // list -t: the payload type beside each.
    let typed = topic(&pipeline, &["list", "-t"]);
    let occupancy_line = format!("{} [deeptrack::OccupancyMsg]", service(Topic::Occupancy));
    assert!(typed.lines().any(|l| l == occupancy_line), "{typed}");
    for line in typed.lines() {
        let (name, kind) = line.split_once(" [").unwrap_or_else(|| panic!("{line}"));
        assert!(expected.contains(name), "{line}");
        assert!(
            kind.starts_with("deeptrack::") && kind.ends_with("Msg]"),
            "{line}"
        );
    }

    // info: the filter publishes, this test subscribes.
    let info = topic(&pipeline, &["info", "occupancy"]);
    let lines: Vec<&str> = info.lines().collect();
    assert_eq!(lines[0], format!("topic: {}", service(Topic::Occupancy)));
    assert_eq!(lines[1], "type: deeptrack::OccupancyMsg");
    assert_eq!(
        lines[2],
        format!(
            "payload: {} B per message (fixed-size samples)",
            size_of::<OccupancyMsg>()
        )
    );
    let q = <OccupancyMsg as common::ipc::TopicPayload>::QOS;
    assert!(
        lines[3].starts_with(&format!(
            "qos: buffer {}, history {}, max publishers {}, max subscribers {}",
            q.buffer, q.history, q.max_publishers, q.max_subscribers
        )),
        "{info}"
    );
    let section = |title: &str| -> Vec<String> {
        let at = lines
            .iter()
            .position(|l| l.starts_with(&format!("{title}: ")))
            .unwrap_or_else(|| panic!("no {title} in {info}"));
        let count: usize = lines[at].split_once(": ").unwrap().1.parse().unwrap();
        let owners: Vec<String> = lines[at + 1..]
            .iter()
            .take_while(|l| l.starts_with("  "))
            .map(|l| l.trim().to_string())
            .collect();
        assert_eq!(owners.len(), count, "{info}");
        owners
    };
    let publishers = section("publishers");
    assert_eq!(publishers.len(), 1, "{info}");
    assert!(
        publishers[0].starts_with(&format!("pid {} (", filter.process.pid())),
        "{info}"
    );
    let subscribers = section("subscribers");
    let mine = format!("pid {} (", std::process::id());
    assert!(
        subscribers
            .iter()
            .any(|s| s.starts_with(&mine) && s.ends_with("node topic_tools_test")),
        "{info}"
    );

    // hz over a bounded run: the scan rate, no gaps, a measured age.
    let hz = topic(&pipeline, &["hz", "occupancy", "--seconds", "2"]);
    let line = hz.trim_end();
    assert!(line.starts_with("occupancy: "), "{line}");
    assert!(number_after(line, "occupancy:") > 20.0, "{line}");
    assert!(near_the_scan_rate(number_after(line, "rate")), "{line}");
    assert_eq!(number_after(line, "gaps"), 0.0, "{line}");
    assert!(number_after(line, "p50") > 0.0, "{line}");

    // hz every second until SIGTERM.
    rolling_hz_stops_on_sigterm(&pipeline);

    // echo: only the fields asked for, in the compact form and as JSON.
    let echoed = topic(
        &pipeline,
        &["echo", "occupancy", "--field", "seq", "--count", "3"],
    );
    let seqs: Vec<u64> = echoed
        .lines()
        .map(|l| {
            l.strip_prefix("seq=")
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("{l:?} is not seq=N"))
        })
        .collect();
    assert_eq!(seqs.len(), 3, "{echoed}");
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{echoed}");
    let json = topic(
        &pipeline,
        &[
            "echo",
            "occupancy",
            "--field",
            "seq",
            "--field",
            "weights_version",
            "--json",
            "--count",
            "3",
        ],
    );
    assert_eq!(json.lines().count(), 3, "{json}");
    for line in json.lines() {
        let v: Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"));
        let keys: BTreeSet<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys, BTreeSet::from(["seq", "weights_version"]), "{line}");
    }

    // bw: the fixed sample size times the rate.
    let bw = topic(&pipeline, &["bw", "occupancy", "--seconds", "2"]);
    let line = bw.trim_end();
    let size = size_of::<OccupancyMsg>() as f64;
    assert_eq!(number_after(line, "MB/s,"), size, "{line}");
    let rate = number_after(line, "rate");
    assert!(near_the_scan_rate(rate), "{line}");
    let (_, after) = line.split_once("s, ").unwrap();
    let mb_per_s: f64 = after.split(' ').next().unwrap().parse().unwrap();
    assert!(
        (mb_per_s - size * rate / 1e6).abs() < 0.02,
        "{mb_per_s} MB/s is not {size} B × {rate} Hz: {line}"
    );
    drop(answers);
}

/// `topic hz occupancy` without `--seconds`: a parseable rate line every
/// second over the window, until SIGTERM ends it with status 0.
fn rolling_hz_stops_on_sigterm(pipeline: &Pipeline) {
    let program = support::binary("deeptrack");
    let mut hz = Command::new(&program.path)
        .args(&program.leading_args)
        .args(["topic", "hz", "occupancy", "--window", "20"])
        .args(pipeline.args())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("topic hz starts");
    let stdout = hz.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut rates = Vec::new();
    let deadline = Instant::now() + TIMEOUT;
    while rates.len() < 2 {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = rx
            .recv_timeout(left)
            .unwrap_or_else(|e| panic!("two rate lines within {TIMEOUT:?}: {e}"));
        assert!(line.starts_with("occupancy: "), "{line}");
        if line.contains("no new messages") {
            continue;
        }
        assert!(line.ends_with(" over 20 messages"), "{line}");
        rates.push(number_after(&line, "rate"));
    }
    assert!(rates.iter().all(|r| near_the_scan_rate(*r)), "{rates:?}");
    // SAFETY: signalling our own child, not yet reaped.
    unsafe { libc::kill(hz.id() as i32, libc::SIGTERM) };
    let deadline = Instant::now() + TIMEOUT;
    let status = loop {
        if let Some(s) = hz.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "hz ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(5));
    };
    assert!(status.success(), "{status:?}");
    reader.join().unwrap();
}

/// Starts `name args…` on an instance where nothing runs and expects
/// "no publisher on deeptrack/<instance>/occupancy yet" on stderr within
/// 2 s of the start.
fn says_no_publisher(tag: &str, name: &str, args: &[&str]) {
    let pipeline = Pipeline::new(tag);
    let mut all: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    all.extend(pipeline.args());
    let started = Instant::now();
    let reader = Child::spawn(name, &all);
    let expected = format!(
        "no publisher on {} yet",
        pipeline.ipc.service_path(Topic::Occupancy)
    );
    reader.wait_for_line(&expected, Duration::from_secs(2));
    let took = started.elapsed();
    assert!(
        took >= Duration::from_secs(1),
        "{name} spoke after {took:?}, before its second of grace"
    );
}

#[test]
fn topic_echo_says_when_nothing_publishes() {
    says_no_publisher(
        "tt_nopub_echo",
        "deeptrack",
        &["topic", "echo", "occupancy"],
    );
}

#[test]
fn the_example_consumer_says_when_nothing_publishes() {
    says_no_publisher("tt_nopub_consumer", "examples/occupancy_consumer", &[]);
}

#[test]
fn view_plain_says_when_nothing_publishes() {
    says_no_publisher("tt_nopub_view", "deeptrack", &["view", "--plain"]);
}

/// Sends a weights snapshot header (`run_id`, `version`; the tensors
/// zero) as a trainer would, and wakes the topic's listeners.
fn send_weights(
    publisher: &Publisher<ipc::Service, WeightsMsg, ()>,
    notifier: &iceoryx2::port::notifier::Notifier<ipc::Service>,
    run_id: u64,
    version: u64,
) {
    let mut sample = publisher.loan_uninit().unwrap();
    // SAFETY: the slot is ours and sized for a WeightsMsg; all-zero bytes
    // are a valid WeightsMsg (integers and floats).
    let msg = unsafe {
        sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
        sample.payload_mut().assume_init_mut()
    };
    msg.run_id = run_id;
    msg.version = version;
    // SAFETY: fully initialised above.
    unsafe { sample.assume_init() }.send().unwrap();
    notifier.notify().unwrap();
}

/// Waits until process `pid` subscribes to `T`'s topic of `ipc`.
fn wait_for_subscriber<T: common::ipc::TopicPayload>(
    ipc: &IpcConfig,
    node: &iceoryx2::node::Node<ipc::Service>,
    pid: u32,
) {
    let deadline = Instant::now() + TIMEOUT;
    loop {
        let ports = ipc.topic_ports::<T>(node).unwrap();
        let subscribed = ports
            .subscribers
            .iter()
            .any(|s| s.process.as_ref().is_some_and(|p| p.pid as u32 == pid));
        if subscribed {
            return;
        }
        assert!(Instant::now() < deadline, "pid {pid} did not subscribe");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// `topic hz weights` over a run that sees the snapshot published before
/// it started (replayed by the topic's history when it connects) and one
/// fresh snapshot: both are counted, the replay is said, and neither a rate
/// (one message published in the run has no interval) nor an age (weights
/// carry no stamp) is made up: "n/a" for both.
#[test]
fn hz_of_sparse_weights_says_n_a_for_rate_and_age() {
    let pipeline = Pipeline::new("tt_weights_hz");
    let ipc = &pipeline.ipc;
    let node = ipc.node("topic_tools_trainer").unwrap();
    let publisher = ipc.publisher::<WeightsMsg>(&node).unwrap();
    let notifier = ipc.notifier(&node, Topic::Weights).unwrap();
    send_weights(&publisher, &notifier, 0xabc, 1);
    let mut args: Vec<String> = ["topic", "hz", "weights", "--seconds", "3"]
        .map(String::from)
        .to_vec();
    args.extend(pipeline.args());
    let mut hz = Child::spawn("deeptrack", &args);
    wait_for_subscriber::<WeightsMsg>(ipc, &node, hz.process.pid());
    // As the trainer does between iterations: hands the new reader the
    // history (version 1), then publishes version 2.
    publisher.update_connections().unwrap();
    send_weights(&publisher, &notifier, 0xabc, 2);
    let status = hz
        .process
        .wait_timeout(TIMEOUT)
        .unwrap()
        .expect("topic hz --seconds 3 ends");
    assert!(status.success(), "{status:?} {:?}", hz.lines());
    let out = hz.process.stdout();
    let line = out.trim_end();
    assert!(
        line.starts_with("weights: 2 messages in "),
        "both snapshots received: {line}"
    );
    assert!(line.contains(" s (1 from history), "), "{line}");
    assert!(
        line.ends_with(", rate n/a, seq gaps 0, age n/a"),
        "no rate from one fresh snapshot, no age without a stamp: {line}"
    );
}

/// `deeptrack topic ARGS… <pipeline flags>` on an instance where nothing
/// runs: its exit code, stdout and stderr.
fn topic_output(pipeline: &Pipeline, args: &[&str]) -> (Option<i32>, String, String) {
    let program = support::binary("deeptrack");
    let output = Command::new(&program.path)
        .args(&program.leading_args)
        .arg("topic")
        .args(args)
        .args(pipeline.args())
        .stdin(Stdio::null())
        .output()
        .expect("deeptrack runs");
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stdout).into_owned(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// A bad flag value is refused before anything is received: one line
/// naming the flag, status 1 (2 for what clap refuses, as for every
/// clap tool), nothing on stdout.
#[test]
fn bad_flags_are_refused_by_message_and_exit_code() {
    let pipeline = Pipeline::new("tt_bad_flags");
    let cases: [(&[&str], i32, &str); 4] = [
        (
            &["echo", "occupancy", "--field", "seq", "--field", "bogus"],
            1,
            "deeptrack: error: Unable to select --field bogus since occupancy messages have no such field (they have: run_id, seq, ",
        ),
        (
            &["hz", "occupancy", "--seconds", "0"],
            1,
            "deeptrack: error: Unable to measure for --seconds 0 since it must be a positive number",
        ),
        (
            &["bw", "scan", "--window", "1"],
            1,
            "deeptrack: error: Unable to measure over --window 1 since a rate needs at least 2 messages",
        ),
        (
            &["info", "bogus"],
            2,
            "error: invalid value 'bogus' for '<TOPIC>'",
        ),
    ];
    for (args, code, message) in cases {
        let (status, stdout, stderr) = topic_output(&pipeline, args);
        assert_eq!(status, Some(code), "{args:?}: {stderr}");
        assert!(
            stderr
                .lines()
                .next()
                .is_some_and(|l| l.starts_with(message)),
            "{args:?}: {stderr}"
        );
        assert_eq!(stdout, "", "{args:?}");
    }
    // Nothing runs: `list` lists nothing and says so on stderr, which a
    // script reading the names does not see.
    let (status, stdout, stderr) = topic_output(&pipeline, &["list"]);
    assert_eq!(status, Some(0), "{stderr}");
    assert_eq!(stdout, "");
    assert_eq!(
        stderr.trim_end(),
        format!("no topics on instance {} yet", pipeline.ipc.instance)
    );
}
