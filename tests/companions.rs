//! `deeptrack ros2 …` and `deeptrack bridge …` become the companion
//! binaries built beside the launcher (`cargo test --workspace` builds
//! them): each one's own help, flags and exit codes come through
//! untouched; without the binary, one line says how to build it.

use std::path::Path;
use std::process::Command;

fn deeptrack(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_deeptrack"))
        .args(args)
        .output()
        .expect("the launcher runs")
}

/// `deeptrack SUBCOMMAND` runs `binary`, whose help lists `flags`.
fn hands_every_argument_to(subcommand: &str, binary: &str, flags: &[&str]) {
    let beside = Path::new(env!("CARGO_BIN_EXE_deeptrack")).with_file_name(binary);
    let help = deeptrack(&[subcommand, "--help"]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&help.stdout),
        String::from_utf8_lossy(&help.stderr),
    );
    if !beside.is_file() {
        // Only this package built (`cargo test -p deeptrack`).
        assert_eq!(help.status.code(), Some(1), "{stderr}");
        assert!(
            stderr.contains(&format!("Unable to find the {binary} binary"))
                && stderr.contains("cargo build --release --workspace"),
            "{stderr}"
        );
        eprintln!(
            "SKIPPED {binary}'s own flags: {} was not built",
            beside.display()
        );
        return;
    }
    assert!(help.status.success(), "{stderr}");
    for flag in flags {
        assert!(
            stdout.contains(flag),
            "{binary}'s help lists {flag}:\n{stdout}"
        );
    }
    // A flag the companion does not know is its own usage error.
    let bad = deeptrack(&[subcommand, "--no-such-flag"]);
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--no-such-flag"), "{stderr}");
}

#[test]
fn ros2_hands_every_argument_to_the_ros2_bridge() {
    hands_every_argument_to(
        "ros2",
        "deeptrack-ros2",
        &[
            "--scan-topic",
            "--grid-topic",
            "--domain-id",
            "--localhost-only",
        ],
    );
}

#[test]
fn bridge_hands_every_argument_to_the_zenoh_bridge() {
    hands_every_argument_to(
        "bridge",
        "deeptrack-bridge",
        &[
            "--robot",
            "--out",
            "--in",
            "--listen",
            "--connect",
            "--multicast-scouting",
        ],
    );
}
