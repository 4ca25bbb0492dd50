//! Fleet training: one live trainer on the scan streams of three robots,
//! each a pipeline instance of its own (`r1`, `r2`, `r3`, as a bridge
//! carries each robot's scans into a local instance named after it) with a
//! sim_process for its scanner — each of another geometry, so each needs
//! its own decoder — and a filter_process. The trainer (`--live-instance
//! r1,r2,r3`, its own `--instance` elsewhere) draws windows from all three,
//! and every robot's filter swaps in its snapshots: the trainer's run id on
//! every filter's `status`. A robot whose `weights` another trainer holds
//! refuses the fleet trainer, which names the robot.
//!
//! Needs `cargo build --release -p trainer_process -p filter_process -p sim_process` first.

mod support;

use std::time::{Duration, Instant};

use common::ipc::Topic;
use common::msg::{Role, StatusMsg};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use serde_json::Value;
use support::{Child, Pipeline, filter_args_for, trainer_args, trainer_args_for};
use test_support::tiny_grid_args;

/// Bound on every wait (against hangs, not a synchronisation delay).
const TIMEOUT: Duration = Duration::from_secs(60);

/// The robots: instance, and its scanner's beams and field of view (degrees).
const ROBOTS: [(&str, &str, &str); 3] = [
    ("r1", "720", "360"),
    ("r2", "360", "270"),
    ("r3", "181", "180"),
];

/// The `status` topic of one instance, with its wake-up listener.
struct Statuses {
    subscriber: Subscriber<ipc::Service, StatusMsg, ()>,
    listener: Listener<ipc::Service>,
}

impl Statuses {
    /// Waits for a status of `role` that satisfies `done`; panics after
    /// [`TIMEOUT`] naming `what`.
    fn wait(&self, role: Role, what: &str, done: impl Fn(&StatusMsg) -> bool) -> StatusMsg {
        let deadline = Instant::now() + TIMEOUT;
        loop {
            while let Some(s) = self.subscriber.receive().unwrap() {
                if s.role() == Some(role) && done(&s) {
                    return *s;
                }
            }
            assert!(Instant::now() < deadline, "no {what} within {TIMEOUT:?}");
            // Woken by each status sent (the timeout only bounds a wait).
            self.listener
                .timed_wait(|_| {}, Duration::from_millis(50))
                .unwrap();
        }
    }
}

/// The `scans/windows r1 120/40 …` counters of a trainer progress line:
/// (instance, scans, windows) each.
fn live_counters(line: &str) -> Vec<(String, u64, u64)> {
    let Some((_, counters)) = line.split_once(" scans/windows ") else {
        return Vec::new();
    };
    let words: Vec<&str> = counters.split_whitespace().collect();
    words
        .chunks(2)
        .map_while(|pair| {
            let (scans, windows) = pair.get(1)?.split_once('/')?;
            Some((
                pair[0].to_string(),
                scans.parse().ok()?,
                windows.parse().ok()?,
            ))
        })
        .collect()
}

#[test]
fn one_trainer_learns_from_three_robots_and_every_robots_filter_runs_its_snapshots() {
    // The pipeline's own instance is the trainer's; the robots' share its
    // (unique) prefix.
    let pipeline = Pipeline::new("fleet_training");
    {
        let grid = tiny_grid_args();
        let grid: Vec<&str> = grid.iter().map(String::as_str).collect();
        let node = pipeline.ipc.node("fleet_training_test").unwrap();
        let statuses = |instance: &str| {
            let ipc = pipeline.ipc_for(instance);
            Statuses {
                subscriber: ipc.subscriber::<StatusMsg>(&node).unwrap(),
                listener: ipc.listener(&node, Topic::Status).unwrap(),
            }
        };
        let mut filters = Vec::new();
        let mut robot_statuses = Vec::new();
        for (robot, ..) in ROBOTS {
            let filter = Child::spawn("filter_process", &filter_args_for(&pipeline, robot, &grid));
            filter.wait_for_line(filter_process::READY_LINE, TIMEOUT);
            filters.push(filter);
            robot_statuses.push(statuses(robot));
        }
        let trainer_statuses = statuses(&pipeline.ipc.instance);
        let names = ROBOTS.map(|(robot, ..)| robot).join(",");
        // A snapshot every 2 iterations of 10-step windows, through the
        // gate on each robot's newest 20 steps with every tolerance wide
        // open: the fleet's held-back steps are copied out and scored (3 ×
        // 20 frames of 16 × 16 cells, milliseconds) while every snapshot
        // passes, so whether a filter gets one does not hang on what a few
        // iterations from random weights learned (tests/snapshot_gate.rs
        // tests the judging itself).
        let mut trainer = Child::spawn(
            "trainer_process",
            &trainer_args(
                &pipeline,
                2,
                &[
                    "--source",
                    "live",
                    "--live-instance",
                    &names,
                    "--live-capacity",
                    "64",
                ]
                .into_iter()
                .chain(test_support::GATE_PASSES_ALL)
                .collect::<Vec<_>>(),
            ),
        );
        trainer.wait_for_line(&format!("{} 0 ", trainer_process::run::READY_LINE), TIMEOUT);
        let mut sims = Vec::new();
        for (seed, (robot, beams, fov)) in ROBOTS.into_iter().enumerate() {
            let mut args = pipeline.args_for(robot);
            args.extend(grid.iter().map(|s| s.to_string()));
            args.extend(
                [
                    "--rate-hz",
                    "100",
                    "--episode-steps",
                    "50",
                    "--beams",
                    beams,
                    "--fov-deg",
                    fov,
                    "--seed",
                    &seed.to_string(),
                ]
                .map(String::from),
            );
            let sim = Child::spawn("sim_process", &args);
            sim.wait_for_line(sim_process::READY_LINE, TIMEOUT);
            sims.push(sim);
        }

        // Every robot's filter runs a snapshot of this trainer's run.
        let run_id = trainer_statuses
            .wait(Role::Trainer, "trainer status", |s| s.weights_run_id != 0)
            .weights_run_id;
        for (statuses, (robot, ..)) in robot_statuses.iter().zip(ROBOTS) {
            let s = statuses.wait(
                Role::Filter,
                &format!("{robot}'s filter on a snapshot"),
                |s| s.weights_run_id == run_id && s.weights_version >= 1,
            );
            assert_eq!(s.rejected_snapshots, 0, "{robot}: {s:?}");
        }

        // Training draws windows from all three (the progress line counts
        // them per instance).
        let mut at = 0;
        loop {
            let (index, line) = trainer.wait_for_line_from(at, " scans/windows ", TIMEOUT);
            let counters = live_counters(&line);
            assert_eq!(
                counters
                    .iter()
                    .map(|(r, ..)| r.as_str())
                    .collect::<Vec<_>>(),
                ROBOTS.map(|(robot, ..)| robot),
                "{line}"
            );
            if counters
                .iter()
                .all(|&(_, scans, windows)| scans > 0 && windows > 0)
            {
                break;
            }
            at = index + 1;
        }

        let status = trainer.process.stop(TIMEOUT).unwrap();
        assert!(status.success(), "{status:?}");
        let summary = trainer.process.last_line();
        assert!(summary.contains("reason=signal"), "{summary}");
        let (_, json) = summary
            .split_once(" live_instances=")
            .unwrap_or_else(|| panic!("no live_instances in {summary}"));
        let instances: Value = serde_json::from_str(json).unwrap();
        let instances = instances.as_array().unwrap();
        assert_eq!(instances.len(), 3, "{summary}");
        for (i, (robot, ..)) in instances.iter().zip(ROBOTS) {
            assert_eq!(i["instance"], robot, "{summary}");
            assert!(i["scans"].as_u64().unwrap() > 0, "{summary}");
            assert!(i["windows"].as_u64().unwrap() > 0, "{summary}");
        }
        // Each robot's geometry decoded by its own decoder: no bad scans.
        let data = trainer
            .lines()
            .into_iter()
            .rfind(|l| l.contains("live data: "))
            .expect("the trainer's last live data line");
        assert!(data.contains(" bad_scans 0 "), "{data}");

        for mut child in sims.into_iter().chain(filters) {
            let status = child.process.stop(TIMEOUT).unwrap();
            assert!(status.success(), "{status:?}");
        }
    }
    assert_eq!(
        pipeline.leftover_shm(),
        Vec::<String>::new(),
        "shared memory left behind"
    );
}

#[test]
fn a_robot_whose_weights_another_trainer_holds_is_refused_by_name() {
    let pipeline = Pipeline::new("fleet_refused");
    {
        // A trainer of robot r2's own holds r2's weights topic once ready.
        let holder = Child::spawn(
            "trainer_process",
            &trainer_args_for(&pipeline, "r2", 1, &[]),
        );
        holder.wait_for_line(trainer_process::run::READY_LINE, TIMEOUT);
        let mut fleet = Child::spawn(
            "trainer_process",
            &trainer_args(
                &pipeline,
                1,
                &["--source", "live", "--live-instance", "r1,r2"],
            ),
        );
        let status = fleet
            .process
            .wait_timeout(TIMEOUT)
            .unwrap()
            .expect("the refused trainer exits by itself");
        let last = fleet.process.last_line();
        assert_eq!(status.code(), Some(1), "{last}");
        assert!(
            last.contains(&format!(
                "error: Unable to send snapshots to --live-instance r2: Unable to publish on {} since pid {} (",
                pipeline.ipc_for("r2").service_path(Topic::Weights),
                holder.process.pid()
            )),
            "{last}"
        );
    }
    assert_eq!(pipeline.leftover_shm(), Vec::<String>::new());
}
