//! What the bridge's interop tests need: the Python peer (Cyclone DDS), a
//! loopback-only Cyclone configuration, and the real processes — a
//! `filter_process` and the bridge — on a private pipeline, killed when
//! dropped.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use serde_json::Value;
use test_support::{Pipeline, Proc, ScratchDir, workspace_binary};

/// The Python with `cyclonedds` installed (`DEEPTRACK_PYORACLE`, which
/// `.ci/run` sets up), or `None` after saying why the test is skipped.
pub fn python() -> Option<String> {
    let python = match std::env::var("DEEPTRACK_PYORACLE") {
        Ok(p) if !p.is_empty() => p,
        _ => {
            println!("SKIPPED: DEEPTRACK_PYORACLE is not set (see .ci/run)");
            return None;
        }
    };
    let imports = Command::new(&python)
        .args(["-c", "import cyclonedds.domain"])
        .output()
        .is_ok_and(|out| out.status.success());
    if !imports {
        println!("SKIPPED: {python} cannot import cyclonedds (see .ci/run's pyoracle venv)");
        return None;
    }
    Some(python)
}

/// Cyclone DDS on the loopback interface only: no multicast, 127.0.0.1 the
/// only peer, a participant index of its own (so discovery's unicast ports
/// are the well-known ones the bridge announces itself to).
const CYCLONE_LOOPBACK: &str = r#"<CycloneDDS><Domain Id="any">
<General><Interfaces><NetworkInterface name="lo"/></Interfaces><AllowMulticast>false</AllowMulticast></General>
<Discovery><ParticipantIndex>auto</ParticipantIndex><Peers><Peer Address="127.0.0.1"/></Peers></Discovery>
</Domain></CycloneDDS>
"#;

/// A filter on the tiny grid and untrained weights, and the bridge in front
/// of it on DDS domain `domain` (loopback only), both ready.
pub struct Rig {
    pub pipeline: Pipeline,
    /// Answers the scans until the rig is dropped.
    _filter: Proc,
    pub bridge: Proc,
    pub domain: u16,
    scratch: ScratchDir,
}

impl Rig {
    pub const READY: Duration = Duration::from_secs(20);

    pub fn start(tag: &str, domain: u16, bridge_flags: &[&str]) -> Self {
        let pipeline = Pipeline::new(tag);
        let mut filter_args = pipeline.args();
        filter_args.extend(test_support::tiny_grid_args());
        filter_args.extend(
            [
                "--untrained",
                "--budget-ms",
                "1000",
                "--status-interval",
                "0.5",
            ]
            .map(String::from),
        );
        let filter = Proc::spawn(
            "filter_process",
            &workspace_binary("filter_process"),
            &filter_args,
        );
        filter.log.wait_for(filter_process::READY_LINE, Self::READY);
        let mut bridge_args = pipeline.args();
        bridge_args.extend(
            [
                "--localhost-only",
                "--domain-id",
                &domain.to_string(),
                "--status-interval",
                "0",
            ]
            .iter()
            .chain(bridge_flags)
            .map(|s| s.to_string()),
        );
        let bridge = Proc::spawn(
            "deeptrack-ros2",
            Path::new(env!("CARGO_BIN_EXE_deeptrack-ros2")),
            &bridge_args,
        );
        bridge
            .log
            .wait_for(ros2_bridge::bridge::READY_LINE, Self::READY);
        Self {
            pipeline,
            _filter: filter,
            bridge,
            domain,
            scratch: ScratchDir::new(tag),
        }
    }

    /// Runs the Cyclone peer (tests/peer/peer.py) with `flags` on this
    /// rig's domain; its JSON report.
    pub fn peer(&self, python: &str, flags: &[&str]) -> Value {
        let config = self.scratch.join("cyclonedds.xml");
        std::fs::write(&config, CYCLONE_LOOPBACK).expect("the scratch dir is writable");
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peer/peer.py");
        let out = Command::new(python)
            .arg(script)
            .args(["--domain", &self.domain.to_string(), "--timeout", "40"])
            .args(flags)
            .env("CYCLONEDDS_URI", format!("file://{}", config.display()))
            .output()
            .expect("the peer runs");
        assert!(
            out.status.success(),
            "the peer failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).expect("the peer prints JSON")
    }

    /// Stops the bridge (SIGTERM) and returns its summary.
    pub fn stop_bridge(&mut self) -> Value {
        let status = self.bridge.terminate(Self::READY);
        assert!(status.success(), "the bridge exited with {status}");
        let line = self.bridge.log.wait_for("ros2: stopped: ", Self::READY);
        let json = line.split_once("ros2: stopped: ").expect("the marker").1;
        serde_json::from_str(json).expect("the summary is JSON")
    }
}
