//! A fleet over Zenoh: three robots, each a host of its own (an iceoryx2
//! prefix) with a scanner (`sim_process`) and a filter, and a training host
//! whose one trainer learns from all three robots' scans and whose
//! snapshots reach every robot's filter. Every link is TCP on 127.0.0.1,
//! multicast scouting off.

mod support;

use common::msg::Role;
use support::{READY, Watch, bridge, counter, filter, free_port, ready, sim, summary};
use test_support::{Pipeline, Proc, workspace_binary};

const ROBOTS: [&str; 3] = ["r1", "r2", "r3"];

#[test]
fn three_robots_feed_one_trainer_whose_snapshots_reach_all_three_filters() {
    let listen = format!("tcp/127.0.0.1:{}", free_port());
    let trainer_host = Pipeline::new("zf_t");

    // The training host: one bridge, which every robot's bridge connects
    // to, takes each robot's scans into a local instance named after the
    // robot and sends back the snapshots the trainer publishes there.
    let mut flags = vec!["--in", "scan", "--out", "weights", "--listen", &listen];
    for robot in ROBOTS {
        flags.extend(["--robot", robot]);
    }
    let mut hub = ready(bridge(&trainer_host, &flags));
    let mut trainer_args = trainer_host.args();
    trainer_args.extend(test_support::tiny_trainer_args(2));
    trainer_args.extend(
        [
            "--iterations",
            "0",
            "--source",
            "live",
            "--live-instance",
            &ROBOTS.join(","),
            "--live-capacity",
            "64",
        ]
        .into_iter()
        // Every snapshot passes the gate: this test is about where they go.
        .chain(test_support::GATE_PASSES_ALL)
        .map(String::from),
    );
    let trainer = Proc::spawn(
        "trainer_process",
        &workspace_binary("trainer_process"),
        &trainer_args,
    );
    trainer
        .log
        .wait_for(trainer_process::run::READY_LINE, READY);
    let trainer_watch = Watch::new(&trainer_host.ipc);

    // The robots.
    let hosts: Vec<Pipeline> = ROBOTS
        .iter()
        .map(|r| Pipeline::new(&format!("zf_{r}")))
        .collect();
    let mut robots = Vec::new();
    for (seed, (robot, host)) in ROBOTS.iter().zip(&hosts).enumerate() {
        let filter = filter(host);
        let bridge = ready(bridge(
            host,
            &[
                "--robot",
                robot,
                "--out",
                "scan",
                "--in",
                "weights",
                "--connect",
                &listen,
            ],
        ));
        let sim = sim(
            host,
            50,
            &["--episode-steps", "50", "--seed", &seed.to_string()],
        );
        robots.push((filter, bridge, sim, Watch::new(&host.ipc)));
    }

    let trainer_run = trainer_watch
        .status(Role::Trainer, |s| s.weights_run_id != 0)
        .weights_run_id;
    for (robot, (.., watch)) in ROBOTS.iter().zip(&robots) {
        let s = watch.status(Role::Filter, |s| {
            s.weights_run_id == trainer_run && s.weights_version >= 1
        });
        assert_eq!(s.rejected_snapshots, 0, "{robot}: {s:?}");
        assert_eq!(
            s.misses, 0,
            "{robot}'s filter never waited on the network: {s:?}"
        );
    }
    // Every robot's scans reached the trainer's host, and the snapshots left it.
    let hub = summary(&mut hub);
    for robot in ROBOTS {
        for topic in ["scan", "weights"] {
            let route = hub["routes"]
                .as_array()
                .unwrap()
                .iter()
                .find(|r| r["robot"] == robot && r["topic"] == topic)
                .unwrap_or_else(|| panic!("{robot}'s {topic} route: {hub}"));
            assert!(route["forwarded"].as_u64().unwrap() > 0, "{robot}: {hub}");
        }
    }
    for (robot, (_, bridge, ..)) in ROBOTS.iter().zip(&mut robots) {
        let s = summary(bridge);
        assert!(
            counter(&s, "weights", "in", "forwarded") >= 1,
            "{robot}: {s}"
        );
        assert_eq!(counter(&s, "weights", "in", "refused"), 0, "{robot}: {s}");
    }
}
