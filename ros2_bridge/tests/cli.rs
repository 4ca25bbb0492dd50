//! Bad flags give one line naming the flag and a failure status, before
//! any DDS or iceoryx2 port exists (no Python needed).

use std::process::Command;

fn refused(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_deeptrack-ros2"))
        .args(["--instance", &test_support::unique_name("ros2_cli")])
        .args(args)
        .output()
        .expect("the bridge runs");
    assert!(!out.status.success(), "{args:?} was accepted");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(stderr.lines().count(), 1, "{args:?}: {stderr}");
    stderr
}

#[test]
fn bad_names_domains_and_durations_are_refused_naming_the_flag() {
    for (args, needle) in [
        (&["--scan-topic", "~/scan"][..], "--scan-topic ~/scan"),
        (&["--grid-topic", "/a//b"], "--grid-topic /a//b"),
        (&["--odom-topic", "/9odom"], "--odom-topic /9odom"),
        (
            &["--probabilities-topic", "/p q"],
            "--probabilities-topic /p q",
        ),
        (&["--domain-id", "233"], "--domain-id 233"),
        (&["--node-name", "9lives"], "--node-name \"9lives\""),
        (&["--seconds", "0"], "--seconds 0"),
        (&["--status-interval=-1"], "--status-interval -1"),
    ] {
        let line = refused(args);
        assert!(line.contains(needle), "{args:?}: {line}");
        assert!(line.contains("Unable to"), "{args:?}: {line}");
    }
}
