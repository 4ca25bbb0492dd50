//! Every user error of issue 20 item 4, through the real binaries: the
//! message each prints and the exit code it ends with. User errors are one
//! line naming the file or flag at fault; negative numbers reach the flag's
//! own validation (not clap's "unexpected argument"); a real-time filter
//! asked for a core this machine lacks refuses to start unless told
//! `--core-optional`; no backtrace, whatever `RUST_BACKTRACE` says.

mod support;

use std::io::Read as _;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use support::{Child, Pipeline, ScratchDir};

/// How long a process that fails on its command line may take to exit (a
/// bound against hanging, never waited out when it exits).
const PATIENCE: Duration = Duration::from_secs(60);

/// clap's exit code for a command line it rejects.
const USAGE: i32 = 2;
/// The code every role and tool exits with on an error it reports.
const FAILURE: i32 = 1;

/// What a finished run printed and how it ended.
struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

impl Run {
    /// The stderr line starting with `lead`, panicking with all of stderr.
    fn line(&self, lead: &str) -> &str {
        self.stderr
            .lines()
            .find(|l| l.starts_with(lead))
            .unwrap_or_else(|| panic!("no line starting {lead:?} in:\n{}", self.stderr))
    }
}

/// Runs the workspace binary `name` with `args` (and `env` added) to its
/// end, killing it if it is still running after [`PATIENCE`].
fn run(name: &str, args: &[&str], env: &[(&str, &str)]) -> Run {
    let program = support::binary(name);
    let mut child = Command::new(&program.path)
        .args(&program.leading_args)
        .args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    let pid = child.id();
    let (mut out, mut err) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
    let (done, finished) = mpsc::channel();
    std::thread::spawn(move || {
        let (mut stdout, mut stderr) = (String::new(), String::new());
        let reader = std::thread::spawn(move || {
            out.read_to_string(&mut stdout).unwrap();
            stdout
        });
        err.read_to_string(&mut stderr).unwrap();
        let status = child.wait().unwrap();
        let _ = done.send((status, reader.join().unwrap(), stderr));
    });
    let (status, stdout, stderr) = finished.recv_timeout(PATIENCE).unwrap_or_else(|_| {
        // SAFETY: kill(2) on the pid of a child this test started and has
        // not reaped (the waiting thread is still blocked on it).
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        panic!("{name} {args:?} still ran after {PATIENCE:?}")
    });
    Run {
        code: status.code(),
        stdout,
        stderr,
    }
}

/// A file no weight loader may accept: a password file's first line.
fn not_weights(dir: &ScratchDir) -> String {
    let path = dir.join("passwd");
    std::fs::write(&path, b"root:x:0:0:root:/root:/bin/bash\n").unwrap();
    path.display().to_string()
}

#[test]
fn a_bad_weight_file_is_named_once_by_every_tool_and_the_demo_blames_no_role() {
    let dir = ScratchDir::new("cli_errors_weights");
    let pipeline = Pipeline::new("cli_errors_weights");
    let file = not_weights(&dir);
    let expected = format!(
        "Unable to load the weights from {file} since the bytes are not a valid safetensors file: "
    );
    let mut filter_args: Vec<String> = pipeline.args();
    filter_args.extend(["--weights".to_string(), file.clone()]);
    let filter_args: Vec<&str> = filter_args.iter().map(String::as_str).collect();
    let instance = &pipeline.ipc.instance;
    let out = dir.arg("render");
    for (name, args, lead) in [
        (
            "deeptrack",
            vec!["eval", "--weights", &file],
            "deeptrack: error: ",
        ),
        (
            "deeptrack",
            vec!["render", "--weights", &file, "--out", &out],
            "deeptrack: error: ",
        ),
        (
            "deeptrack",
            vec![
                "demo",
                "--plain",
                "--instance",
                instance,
                "--weights",
                &file,
            ],
            "deeptrack: error: ",
        ),
        ("filter_process", filter_args, "filter_process: error: "),
    ] {
        let run = run(name, &args, &[]);
        assert_eq!(run.code, Some(FAILURE), "{name} {args:?}: {}", run.stderr);
        let line = run.line(lead);
        let message = line.strip_prefix(lead).unwrap();
        assert!(message.starts_with(&expected), "{name} {args:?}: {line}");
        assert_eq!(line.matches(&file).count(), 1, "{line}");
        assert_eq!(line.matches("Unable to").count(), 1, "one sentence: {line}");
        assert!(!line.contains("trainer"), "{line}");
    }
}

#[test]
fn negative_numbers_reach_each_flags_own_validation() {
    let pipeline = Pipeline::new("cli_errors_negative");
    let instance = &pipeline.ipc.instance;
    let demo = run(
        "deeptrack",
        &["demo", "--plain", "--instance", instance, "--rate-hz", "-5"],
        &[],
    );
    assert_eq!(demo.code, Some(FAILURE), "{}", demo.stderr);
    assert_eq!(
        demo.line("deeptrack: error: "),
        "deeptrack: error: Unable to run the demo with --rate-hz -5 since it must be a positive number"
    );
    let hz = run(
        "deeptrack",
        &[
            "topic",
            "hz",
            "scan",
            "--instance",
            instance,
            "--seconds",
            "-1",
        ],
        &[],
    );
    assert_eq!(hz.code, Some(FAILURE), "{}", hz.stderr);
    assert!(
        hz.line("deeptrack: error: ")
            .contains("Unable to measure for --seconds -1 since it must be a positive number"),
        "{}",
        hz.stderr
    );
    // A core is a count: clap's own parser refuses -1, naming the flag.
    for name in ["filter_process", "trainer_process"] {
        let core = run(name, &["--core", "-1"], &[]);
        assert_eq!(core.code, Some(USAGE), "{name}: {}", core.stderr);
        assert!(
            core.stderr
                .contains("invalid value '-1' for '--core <CORE>'")
                && !core.stderr.contains("unexpected argument")
                && !core.stderr.contains("-- -1"),
            "{name}: {}",
            core.stderr
        );
    }
}

/// A core id no machine running these tests has.
const MISSING_CORE: &str = "4095";

#[test]
fn a_core_this_machine_lacks_is_refused_unless_optional() {
    let pipeline = Pipeline::new("cli_errors_core");
    let cores = format!("{:?}", runtime::rt::core_ids());
    let mut args = support::filter_args(&pipeline, &["--core", MISSING_CORE]);
    let refused = run(
        "filter_process",
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        &[],
    );
    assert_eq!(refused.code, Some(FAILURE), "{}", refused.stderr);
    assert_eq!(
        refused.line("filter_process: error: "),
        format!(
            "filter_process: error: Unable to pin to --core {MISSING_CORE} since this machine has cores {cores}; pass --core-optional to run unpinned"
        )
    );
    let trainer = run(
        "trainer_process",
        &["--core", MISSING_CORE, "--iterations", "1"],
        &[],
    );
    assert_eq!(trainer.code, Some(FAILURE), "{}", trainer.stderr);
    assert!(
        trainer
            .stderr
            .contains(&format!("Unable to pin to --core {MISSING_CORE} since")),
        "{}",
        trainer.stderr
    );

    // Told the core is optional, the filter starts, unpinned, and says so.
    args.push("--core-optional".into());
    let filter = Child::spawn("filter_process", &args);
    filter.wait_for_line(
        &format!("filter: Unable to pin to core {MISSING_CORE} since this machine has cores"),
        PATIENCE,
    );
    filter.wait_for_line(filter_process::READY_LINE, PATIENCE);
}

#[test]
fn the_examples_help_is_their_own_and_user_errors_print_no_backtrace() {
    for (name, about) in [
        (
            "examples/scanner_publisher",
            "A scanner publisher in place of sim_process",
        ),
        (
            "examples/occupancy_consumer",
            "A consumer of the filter's answers",
        ),
    ] {
        let help = run(name, &["--help"], &[]);
        assert_eq!(help.code, Some(0), "{}", help.stderr);
        assert!(help.stdout.starts_with(about), "{name}: {}", help.stdout);
        assert!(
            !help.stdout.contains("IpcConfig"),
            "{name}: {}",
            help.stdout
        );
    }
    let run = run(
        "examples/scanner_publisher",
        &["--rate-hz", "0"],
        &[("RUST_BACKTRACE", "1")],
    );
    assert_eq!(run.code, Some(FAILURE), "{}", run.stderr);
    assert_eq!(
        run.stderr,
        "scanner_publisher: error: Unable to publish at --rate-hz 0 since it is not a positive number\n"
    );
}
