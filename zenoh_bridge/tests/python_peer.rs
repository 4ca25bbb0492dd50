//! Interoperability with an independent Zenoh implementation: Python's
//! `eclipse-zenoh` (tests/peer/zenoh_peer.py) builds ScanMsg samples from
//! the documented wire format alone, a real filter behind the bridge
//! answers, and the peer decodes every OccupancyMsg. TCP on 127.0.0.1,
//! multicast scouting off. Runs when `DEEPTRACK_PYORACLE` names a Python
//! with `zenoh` (`.ci/run` sets one up); otherwise it says it was skipped
//! and passes.

mod support;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use serde_json::Value;
use support::{bridge, counter, filter, free_port, ready, summary};
use test_support::Pipeline;

/// The oracle's Python, or `None` after saying why the test is skipped.
fn python() -> Option<String> {
    let Some(python) = std::env::var("DEEPTRACK_PYORACLE")
        .ok()
        .filter(|p| !p.is_empty())
    else {
        println!("SKIPPED: DEEPTRACK_PYORACLE is not set (see .ci/run)");
        return None;
    };
    let imports = Command::new(&python)
        .args(["-c", "import zenoh"])
        .output()
        .is_ok_and(|out| out.status.success());
    if !imports {
        println!("SKIPPED: {python} cannot import zenoh (see .ci/run's pyoracle venv)");
        return None;
    }
    Some(python)
}

#[test]
fn a_python_zenoh_peer_sends_scans_and_reads_the_answers() {
    let Some(python) = python() else { return };
    let host = Pipeline::new("zb_py");
    let listen = format!("tcp/127.0.0.1:{}", free_port());
    let _filter = filter(&host);
    let mut bridge = ready(bridge(
        &host,
        &[
            "--robot",
            "py1",
            "--in",
            "scan",
            "--out",
            "occupancy",
            "--listen",
            &listen,
        ],
    ));
    const SCANS: usize = 20;
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peer/zenoh_peer.py");
    let out = Command::new(python)
        .arg(script)
        .args([&listen, "py1", &SCANS.to_string()])
        .output()
        .expect("the peer runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the peer: {stderr}");
    let report: Value = serde_json::from_slice(&out.stdout).expect("the peer's report is JSON");
    let sent: BTreeMap<u64, u64> = report["sent"]
        .as_object()
        .expect("sent")
        .iter()
        .map(|(seq, stamp)| (seq.parse().unwrap(), stamp.as_u64().unwrap()))
        .collect();
    let grids = report["grids"].as_array().expect("grids");
    let mut answered = 0;
    for g in grids {
        assert_eq!(g["errors"], serde_json::json!([]), "{g}");
        let seq = g["seq"].as_u64().unwrap();
        let stamp = sent
            .get(&seq)
            .unwrap_or_else(|| panic!("an answer to a scan never sent: {g}"));
        assert_eq!(g["scan_stamp_ns"].as_u64(), Some(*stamp), "{g}");
        let spec = test_support::tiny_grid();
        assert_eq!(
            (g["width"].as_u64(), g["height"].as_u64()),
            (Some(spec.width as u64), Some(spec.height as u64)),
            "{g}"
        );
        assert!(g["filter_run_id"].as_u64().unwrap() != 0, "{g}");
        answered += 1;
    }
    assert!(
        answered >= SCANS,
        "{answered} answers to {} scans: {report}",
        sent.len()
    );
    let s = summary(&mut bridge);
    assert_eq!(
        counter(&s, "scan", "in", "refused"),
        0,
        "the bridge took every Python scan: {s}"
    );
    assert!(
        counter(&s, "scan", "in", "forwarded") >= SCANS as u64,
        "{s}"
    );
    assert!(
        counter(&s, "occupancy", "out", "forwarded") >= SCANS as u64,
        "{s}"
    );
}
