//! `deeptrack ros2 …` becomes the bridge binary built beside the launcher
//! (`cargo test --workspace` builds it): the bridge's own help, flags and
//! exit codes come through untouched; without the binary, one line says how
//! to build it.

use std::path::Path;
use std::process::Command;

fn deeptrack(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_deeptrack"))
        .args(args)
        .output()
        .expect("the launcher runs")
}

#[test]
fn ros2_hands_every_argument_to_the_bridge_binary() {
    let beside = Path::new(env!("CARGO_BIN_EXE_deeptrack")).with_file_name("deeptrack-ros2");
    let help = deeptrack(&["ros2", "--help"]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&help.stdout),
        String::from_utf8_lossy(&help.stderr),
    );
    if !beside.is_file() {
        // Only this package built (`cargo test -p deeptrack`).
        assert_eq!(help.status.code(), Some(1), "{stderr}");
        assert!(
            stderr.contains("Unable to find the deeptrack-ros2 binary")
                && stderr.contains("cargo build --release --workspace"),
            "{stderr}"
        );
        eprintln!(
            "SKIPPED the bridge's own flags: {} was not built",
            beside.display()
        );
        return;
    }
    assert!(help.status.success(), "{stderr}");
    for flag in [
        "--scan-topic",
        "--grid-topic",
        "--domain-id",
        "--localhost-only",
    ] {
        assert!(
            stdout.contains(flag),
            "the bridge's help lists {flag}:\n{stdout}"
        );
    }
    // A flag the bridge does not know is its own usage error.
    let bad = deeptrack(&["ros2", "--no-such-flag"]);
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--no-such-flag"), "{stderr}");
}
