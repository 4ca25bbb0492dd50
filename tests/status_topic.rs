//! The `status` topic with the real pipeline: the scanner, the filter and
//! the live trainer each publish their health once a second, and
//! `deeptrack topic echo status` — a second process, as a watchdog would
//! be — reads every role's, with the pid and run id of the process that
//! sent it.

mod support;

use std::collections::BTreeMap;
use std::time::Duration;

use deeptrack::stages;
use serde_json::Value;
use support::{Child, Pipeline};

#[test]
fn every_role_publishes_its_health_and_topic_echo_reads_it() {
    let pipeline = Pipeline::new("status");
    let ipc = &pipeline.ipc;
    let filter = Child::spawn("filter_process", &stages::filter_args(ipc, None, &[]));
    filter.wait_for_line(stages::FILTER_READY, Duration::from_secs(60));
    let trainer = Child::spawn(
        "trainer_process",
        &stages::live_trainer_args(ipc, None).unwrap(),
    );
    let sim = Child::spawn("sim_process", &stages::sim_args(ipc, 50.0, 3, 0));
    sim.wait_for_line(sim_process::READY_LINE, Duration::from_secs(60));

    let mut echo_args = vec!["topic".to_string(), "echo".into(), "status".into()];
    echo_args.extend(pipeline.args());
    echo_args.extend(["--count".to_string(), "15".into(), "--json".into()]);
    let mut echo = Child::spawn("deeptrack", &echo_args);
    let status = echo
        .process
        .wait_timeout(Duration::from_secs(60))
        .unwrap()
        .expect("15 status messages within 60 s");
    assert!(status.success(), "{:?}", echo.lines());

    // The latest status of each role, keyed by role name.
    let mut latest = BTreeMap::<String, Value>::new();
    for line in echo.process.stdout().lines() {
        let v: Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"));
        latest.insert(v["role"].as_str().unwrap().to_string(), v);
    }
    let pids = [
        ("sim", sim.process.pid()),
        ("filter", filter.process.pid()),
        ("trainer", trainer.process.pid()),
    ];
    for (role, pid) in pids {
        let s = latest
            .get(role)
            .unwrap_or_else(|| panic!("no status from the {role}: {latest:?}"));
        assert_eq!(s["pid"], pid, "{role}: {s}");
        assert_eq!(s["run_id"].as_str().unwrap().len(), 16, "{role}: {s}");
        assert_ne!(s["run_id"], "0000000000000000", "{role}: {s}");
        assert!(s["window_s"].as_f64().unwrap() > 0.5, "{role}: {s}");
        assert_eq!(s["log_lines_dropped"], 0, "{role}: {s}");
    }
    let sim_status = &latest["sim"];
    assert_eq!(sim_status["state"], "running", "{sim_status}");
    assert!(
        sim_status["rate_hz"].as_f64().unwrap() > 10.0,
        "{sim_status}"
    );
    let filter_status = &latest["filter"];
    assert!(
        filter_status["total"].as_u64().unwrap() > 0,
        "{filter_status}"
    );
    assert_eq!(filter_status["rejected"], 0, "{filter_status}");
    assert_eq!(
        filter_status["rejections"]["beam_count"], 0,
        "{filter_status}"
    );
    assert_eq!(filter_status["stamps_flagged"], 0, "{filter_status}");
    // Misses split by cause (they add up), and the pinning the launcher's
    // filter flags ask for (`--core`) said granted or refused, the
    // SCHED_FIFO priority it asks for by default likewise: never "not asked".
    let misses = |key: &str| filter_status[key].as_u64().unwrap();
    assert_eq!(
        misses("misses"),
        misses("misses_late_input") + misses("misses_slow_step"),
        "{filter_status}"
    );
    for key in ["pinned", "sched_fifo"] {
        let grant = filter_status[key].as_str().unwrap();
        assert!(
            ["granted", "refused"].contains(&grant),
            "{key}: {filter_status}"
        );
    }
    assert_eq!(
        filter_status["realtime"],
        filter_status["pinned"] == "granted" && filter_status["sched_fifo"] == "granted",
        "{filter_status}"
    );
    let run_ids: std::collections::BTreeSet<String> = latest
        .values()
        .map(|s| s["run_id"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(run_ids.len(), 3, "one run id per process: {latest:?}");
}
