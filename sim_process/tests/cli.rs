//! The command line: bad arguments fail fast with one line naming the flag;
//! a short bounded run publishes and exits 0 with its summary line.

use std::process::{Command, Output};

fn sim_process(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sim_process"))
        .args(args)
        .output()
        .expect("sim_process starts")
}

#[test]
fn bad_arguments_exit_non_zero_naming_the_argument() {
    let cases: &[(&[&str], &str)] = &[
        (&["--rate-hz", "0"], "--rate-hz"),
        (&["--rate-hz", "-5"], "--rate-hz"),
        (&["--rate-hz", "inf"], "--rate-hz"),
        (&["--rate-hz", "fast"], "--rate-hz"),
        (&["--noise", "1.5"], "--noise"),
        (
            &["--min-objects", "8", "--max-objects", "3"],
            "--min-objects",
        ),
        (&["--max-objects", "100"], "--max-objects"),
        (&["--grid-width", "0"], "--grid-width"),
        (&["--grid-height", "500"], "--grid-height"),
        (&["--resolution", "0"], "--resolution"),
        (&["--robot-col", "50"], "--robot-col"),
        (&["--beams", "0"], "--beams"),
        (&["--beams", "4096"], "--beams"),
        (&["--fov-deg", "0"], "--fov-deg"),
        (&["--shape", "triangle"], "--shape"),
        (&["--steps=-1"], "--steps"),
    ];
    for (args, flag) in cases {
        let out = sim_process(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(
            stderr.contains(flag),
            "{args:?}: stderr does not name {flag}: {stderr}"
        );
    }
}

#[test]
fn validation_errors_are_one_line() {
    let out = sim_process(&["--noise", "2"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("sim_process: error: Unable to start since --noise is invalid"),
        "{stderr}"
    );
}

#[test]
fn help_explains_units_and_defaults() {
    let out = sim_process(&["--help"]);
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "--rate-hz",
        "Hz",
        "[default: 10]",
        "--fov-deg",
        "degrees",
        "--episode-steps",
        "metres",
    ] {
        assert!(help.contains(needle), "--help lacks {needle:?}");
    }
}

#[test]
fn a_bounded_run_publishes_and_exits_zero() {
    let prefix = format!("dt_simcli_{}_", std::process::id());
    let out = sim_process(&[
        "--iox2-prefix",
        &prefix,
        "--instance",
        "cli",
        "--rate-hz",
        "2000",
        "--steps",
        "50",
        "--episode-steps",
        "20",
    ]);
    common::ipc::remove_shm_files(&prefix).expect("/dev/shm is readable");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let last = stderr.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("sim_process: done steps=50 episodes=3 "),
        "{last}"
    );
    assert!(last.ends_with("reason=steps"), "{last}");
}
