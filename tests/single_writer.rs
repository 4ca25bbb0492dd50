//! One writer per topic and run ids, with the real binaries: a second
//! filter or scanner on an instance is refused naming the one that holds
//! the topic (once, two filters both answered every scan and consumers saw
//! each seq twice), a writer killed with SIGKILL leaves the topic free for
//! its restart, and a restarted trainer's snapshot is taken although its
//! version number equals the last one seen.

mod support;

use std::time::{Duration, Instant};

use common::geometry::GridSpec;
use common::ipc::{IpcConfig, Topic};
use common::msg::{OccupancyMsg, ScanMsg, WeightsMsg};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use network::model::Params;
use network::snapshot::write_snapshot;
use runtime::clock::now_ns;
use support::{Child, Pipeline, filter_args};

fn start_filter(pipeline: &Pipeline) -> Child {
    let filter = Child::spawn("filter_process", &filter_args(pipeline, &[]));
    filter.wait_for_line(filter_process::READY_LINE, Duration::from_secs(30));
    filter
}

/// Waits for `child` to exit by itself; its exit code and last line.
fn exit_of(child: &mut Child) -> (Option<i32>, String) {
    let status = child
        .process
        .wait_timeout(Duration::from_secs(30))
        .unwrap()
        .expect("the refused process exits by itself");
    (status.code(), child.process.last_line())
}

struct Ports {
    _node: Node<ipc::Service>,
    scans: Publisher<ipc::Service, ScanMsg, ()>,
    notifier: Notifier<ipc::Service>,
    answers: Subscriber<ipc::Service, OccupancyMsg, ()>,
}

impl Ports {
    fn open(ipc: &IpcConfig) -> Self {
        let node = ipc.node("single_writer_test").unwrap();
        Self {
            scans: ipc.publisher::<ScanMsg>(&node).unwrap(),
            notifier: ipc.notifier(&node, Topic::Scan).unwrap(),
            answers: ipc.subscriber::<OccupancyMsg>(&node).unwrap(),
            _node: node,
        }
    }

    fn send(&self, seq: u64) {
        let mut s = self.scans.loan_uninit().unwrap();
        let m = s.payload_mut().as_mut_ptr();
        // SAFETY: every field the filter reads is written before sending.
        unsafe {
            std::ptr::write_bytes(m, 0, 1);
            (*m).seq = seq;
            (*m).stamp_ns = now_ns();
            (*m).episode = 1;
            (*m).beam_count = 720;
            (*m).angle_min = -std::f32::consts::PI;
            (*m).angle_increment = std::f32::consts::PI / 360.0;
            (*m).range_min = 0.05;
            (*m).range_max = 30.0;
            (&mut (*m).ranges)[..720].fill(5.0);
            s.assume_init().send().unwrap();
        }
        self.notifier.notify().unwrap();
    }

    /// The next answer within 10 s, as (seq, filter run id, weights run id, weights version).
    fn answer(&self) -> (u64, u64, u64, u64) {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(a) = self.answers.receive().unwrap() {
                return (a.seq, a.run_id, a.weights_run_id, a.weights_version);
            }
            assert!(Instant::now() < deadline, "no answer within 10 s");
            std::thread::yield_now();
        }
    }
}

#[test]
fn a_second_filter_is_refused_and_a_killed_ones_restart_takes_over() {
    let pipeline = Pipeline::new("one_filter");
    let mut first = start_filter(&pipeline);
    let mut second = Child::spawn("filter_process", &filter_args(&pipeline, &[]));
    let (code, last) = exit_of(&mut second);
    assert_eq!(code, Some(1), "{last}");
    let occupancy = pipeline.ipc.service_path(Topic::Occupancy);
    assert!(
        last.contains(&format!(
            "Unable to publish on {occupancy} since pid {} (",
            first.process.pid()
        )),
        "{last}"
    );

    // One answer per scan: the refused filter answers nothing.
    let ports = Ports::open(&pipeline.ipc);
    let mut filter_run = None;
    for seq in 1..=20 {
        ports.send(seq);
        let (got, run_id, _, _) = ports.answer();
        assert_eq!(got, seq, "exactly one answer per scan, in order");
        assert_eq!(
            *filter_run.get_or_insert(run_id),
            run_id,
            "one filter answers"
        );
    }
    assert_eq!(ports.answers.receive().unwrap().map(|a| a.seq), None);

    // A filter killed with SIGKILL holds nothing: its restart takes over
    // the topic, and its answers carry a new run id.
    first.process.signal(libc::SIGKILL).unwrap();
    first.process.wait_timeout(Duration::from_secs(10)).unwrap();
    let _restarted = start_filter(&pipeline);
    ports.send(21);
    let (seq, run_id, _, _) = ports.answer();
    assert_eq!(seq, 21);
    assert_ne!(
        Some(run_id),
        filter_run,
        "the restarted filter has its own run id"
    );
}

#[test]
fn a_second_scanner_is_refused() {
    let pipeline = Pipeline::new("one_scanner");
    let mut sim_args = pipeline.args();
    sim_args.extend(["--rate-hz", "50"].map(String::from));
    let first = Child::spawn("sim_process", &sim_args);
    first.wait_for_line(sim_process::READY_LINE, Duration::from_secs(30));
    let mut second = Child::spawn("sim_process", &sim_args);
    let (code, last) = exit_of(&mut second);
    assert_eq!(code, Some(1), "{last}");
    let scan = pipeline.ipc.service_path(Topic::Scan);
    assert!(
        last.contains(&format!(
            "Unable to publish on {scan} since pid {} (",
            first.process.pid()
        )),
        "{last}"
    );
}

#[test]
fn a_restarted_trainers_snapshot_is_taken_although_its_version_repeats() {
    let pipeline = Pipeline::new("run_ids");
    let _filter = start_filter(&pipeline);
    let ports = Ports::open(&pipeline.ipc);
    let node = pipeline.ipc.node("fake_trainer").unwrap();
    let weights = pipeline.ipc.publisher::<WeightsMsg>(&node).unwrap();
    let weights_notifier = pipeline.ipc.notifier(&node, Topic::Weights).unwrap();
    let send = |run_id: u64, version: u64, seed: u64| {
        let mut s = weights.loan_uninit().unwrap();
        let params = Params::init(&GridSpec::default(), seed);
        write_snapshot(
            s.payload_mut(),
            &params,
            &GridSpec::default(),
            version,
            1,
            0.5,
        )
        .unwrap()
        .run_id = run_id;
        // SAFETY: write_snapshot initialised the whole message.
        unsafe { s.assume_init() }.send().unwrap();
        weights_notifier.notify().unwrap();
    };
    // Scans until the answers name (run_id, version) as their weights.
    let mut seq = 0;
    let mut wait_for_weights = |run_id: u64, version: u64| {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            seq += 1;
            ports.send(seq);
            let (got, _, weights_run, weights_version) = ports.answer();
            assert_eq!(got, seq);
            if (weights_run, weights_version) == (run_id, version) {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "snapshot v{version} of run {run_id:x} never swapped in (answers say v{weights_version} of {weights_run:x})"
            );
        }
    };
    send(0xA, 1, 11);
    wait_for_weights(0xA, 1);
    // The trainer restarts: a new run id, its versions start again at 1.
    send(0xB, 1, 12);
    wait_for_weights(0xB, 1);
}
