//! The trainer's snapshot gate in the real pipeline: sim_process scans, the
//! filter runs weights trained by the test, and a live fine-tune made to go
//! bad on purpose (`--positive-weight 1000`, Adam at 0.01: the network learns
//! to call everything occupied while its loss falls) gets none of its
//! snapshots into the filter — its weights stay version 0 and the trainer
//! reports the rejections with their reason — while the shipped demo's
//! benign recipe (Adam 1e-5) on the same stream gets its snapshots published.
//!
//! Needs `cargo build --release -p trainer_process -p filter_process -p sim_process` first.

mod support;

use std::time::{Duration, Instant};

use common::ipc::Topic;
use common::msg::{OccupancyMsg, Role, StatusMsg};
use support::{Child, Pipeline, ScratchDir};
use test_support::tiny_grid_args;

/// Bound on every wait (against hangs, not a synchronisation delay).
const TIMEOUT: Duration = Duration::from_secs(90);

/// Trains the filter's weights: 300 iterations on the simulator, the tiny
/// grid, official dropout over 40-step sequences (a few seconds).
fn train_incumbent(path: &std::path::Path) {
    let mut args = tiny_grid_args();
    args.extend(
        [
            "--source",
            "sim",
            "--seq-len",
            "40",
            "--batch",
            "2",
            "--iterations",
            "300",
            "--optimizer",
            "adam",
            "--lr",
            "0.003",
            "--publish-every",
            "0",
            "--out",
            path.to_str().unwrap(),
        ]
        .map(String::from),
    );
    let mut run = Child::spawn("trainer_process", &args);
    let status = run.process.wait_timeout(TIMEOUT).unwrap();
    assert!(status.is_some_and(|s| s.success()), "{:?}", run.lines());
}

/// A live fine-tune of `weights` in `pipeline`: a snapshot every 5
/// iterations, gated on the newest 40 steps, with `recipe`.
fn live_trainer(pipeline: &Pipeline, weights: &std::path::Path, recipe: &[&str]) -> Child {
    let mut args = pipeline.args();
    args.extend(tiny_grid_args());
    args.extend(
        [
            "--source",
            "live",
            "--iterations",
            "0",
            "--init-weights",
            weights.to_str().unwrap(),
            "--publish-every",
            "5",
            "--gate-window",
            "40",
            "--seq-len",
            "20",
            "--status-interval",
            "0.05",
        ]
        .iter()
        .chain(recipe)
        .map(|s| s.to_string()),
    );
    let trainer = Child::spawn("trainer_process", &args);
    trainer.wait_for_line(&format!("{} 0 ", trainer_process::run::READY_LINE), TIMEOUT);
    trainer
}

#[test]
fn a_fine_tune_gone_bad_never_reaches_the_filter_and_a_benign_one_does() {
    let pipeline = Pipeline::new("snapshot_gate");
    let dir = ScratchDir::new("snapshot-gate");
    let weights = dir.join("incumbent.safetensors");
    train_incumbent(&weights);
    {
        let node = pipeline.ipc.node("snapshot_gate_test").unwrap();
        let answers = pipeline.ipc.subscriber::<OccupancyMsg>(&node).unwrap();
        let statuses = pipeline.ipc.subscriber::<StatusMsg>(&node).unwrap();
        // Woken by each topic's publishers (the timeout only bounds a wait).
        let answered = pipeline.ipc.listener(&node, Topic::Occupancy).unwrap();
        let reported = pipeline.ipc.listener(&node, Topic::Status).unwrap();
        let wait =
            |listener: &iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>| {
                listener
                    .timed_wait(|_| {}, Duration::from_millis(50))
                    .unwrap();
            };

        let mut filter_args = pipeline.args();
        filter_args.extend(tiny_grid_args());
        filter_args.extend(
            [
                "--weights",
                weights.to_str().unwrap(),
                "--budget-ms",
                "1000",
            ]
            .map(String::from),
        );
        let filter = Child::spawn("filter_process", &filter_args);
        filter.wait_for_line(filter_process::READY_LINE, TIMEOUT);
        let mut sim_args = pipeline.args();
        sim_args.extend(tiny_grid_args());
        sim_args.extend(["--rate-hz", "200", "--episode-steps", "200"].map(String::from));
        let _sim = Child::spawn("sim_process", &sim_args);

        // The bad fine-tune: every snapshot is held back, with its reason.
        let mut bad = live_trainer(
            &pipeline,
            &weights,
            &[
                "--optimizer",
                "adam",
                "--lr",
                "0.01",
                "--positive-weight",
                "1000",
            ],
        );
        let line = bad.wait_for_line("not published since", TIMEOUT);
        assert!(line.contains("of unseen cells occupied"), "{line}");
        // Its status counts them (status is published about once a second).
        let deadline = Instant::now() + TIMEOUT;
        let rejected = loop {
            if let Some(s) = statuses.receive().unwrap()
                && s.role() == Some(Role::Trainer)
                && s.rejected_snapshots >= 3
            {
                break s.rejected_snapshots;
            }
            assert!(
                Instant::now() < deadline,
                "no trainer status counting 3 rejections"
            );
            wait(&reported);
        };
        let status = bad.process.stop(TIMEOUT).unwrap();
        assert!(status.success(), "{status:?}");
        let summary = bad.process.last_line();
        assert!(summary.contains("snapshot_version=0"), "{summary}");
        let progress = bad
            .lines()
            .into_iter()
            .rfind(|l| l.contains("rejected_snapshots"))
            .expect("the progress line counts rejections");
        assert!(progress.contains("(last: it calls"), "{progress}");
        let mut seen = 0;
        while let Some(a) = answers.receive().unwrap() {
            assert_eq!(
                a.weights_version, 0,
                "the filter swapped in a rejected snapshot"
            );
            seen += 1;
        }
        assert!(
            seen > 0,
            "the filter answered while the bad fine-tune ran ({rejected} rejected)"
        );

        // The benign recipe on the same stream: its snapshots are published
        // and the filter runs them.
        let benign = live_trainer(
            &pipeline,
            &weights,
            &[
                "--optimizer",
                "adam",
                "--lr",
                "0.00001",
                "--clip-norm",
                "0.3",
                "--dropout",
                "random",
            ],
        );
        let deadline = Instant::now() + TIMEOUT;
        loop {
            if let Some(a) = answers.receive().unwrap()
                && a.weights_version >= 1
            {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "no published snapshot reached the filter: {:?}",
                benign.lines().last()
            );
            wait(&answered);
        }
        assert!(
            benign
                .lines()
                .iter()
                .all(|l| !l.contains("not published since")),
            "a benign fine-tune's snapshot was rejected: {:?}",
            benign.lines()
        );
    }
    assert_eq!(pipeline.leftover_shm(), Vec::<String>::new());
}
