//! Running the real `trainer_process` binary in tests: tiny, fast runs
//! ([`test_support::tiny_trainer_args`]: 16×16 grid, 10-step sequences),
//! stderr collected line by line ([`test_support::LineLog`]), scratch
//! directories removed afterwards ([`test_support::ScratchDir`]).
#![allow(dead_code)] // each test binary uses a different part

use std::path::Path;
use std::process::{Child, Command, ExitStatus};
use std::time::Duration;

use network::model::Params;
use test_support::LineLog;
pub use test_support::ScratchDir;
use trainer_process::checkpoint::{self, Checkpoint};

/// Bound on every wait for the binary (against hangs, not a synchronisation delay).
pub const TIMEOUT: Duration = Duration::from_secs(120);

/// A small, fast training setup: a 16×16 grid, 10-step sequences, no snapshots.
pub fn tiny() -> Vec<String> {
    test_support::tiny_trainer_args(0)
}

/// `tiny()` plus `extra`.
pub fn tiny_with(extra: &[&str]) -> Vec<String> {
    let mut args = tiny();
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

/// The trainer binary, running, with its stderr lines arriving in a log.
pub struct Running {
    pub child: Child,
    lines: LineLog,
    /// Lines before this index were matched or passed by a wait already.
    next: usize,
}

impl Running {
    pub fn spawn(args: &[String]) -> Self {
        let (child, lines) = test_support::spawn_logged(
            "trainer",
            Command::new(env!("CARGO_BIN_EXE_trainer_process")).args(args),
        );
        Self {
            child,
            lines,
            next: 0,
        }
    }

    /// Waits for a stderr line containing `needle` after the lines earlier
    /// waits went past, and returns it.
    pub fn wait_line(&mut self, needle: &str) -> String {
        let (at, line) = self.lines.wait_for_from(self.next, needle, TIMEOUT);
        self.next = at + 1;
        line
    }

    /// Waits for the exit; returns the status and every stderr line.
    pub fn finish(mut self) -> (ExitStatus, Vec<String>) {
        // The log closes with the pipe, so waiting for that gets every line.
        let lines = self.lines.wait_closed(TIMEOUT);
        let status = self.child.wait().expect("the trainer exits");
        (status, lines)
    }

    /// Sends `signal` to the trainer.
    pub fn signal(&self, signal: i32) {
        // SAFETY: plain syscall on our own child's pid.
        let rc = unsafe { libc::kill(self.child.id() as i32, signal) };
        assert_eq!(rc, 0, "kill({signal})");
    }
}
/// Runs the trainer to completion.
pub fn run(args: &[String]) -> (ExitStatus, Vec<String>) {
    Running::spawn(args).finish()
}

/// Runs the trainer and asserts it succeeded.
pub fn run_ok(args: &[String]) -> Vec<String> {
    let (status, lines) = run(args);
    assert!(status.success(), "{status}: {lines:#?}");
    lines
}

/// Runs the trainer, asserts it failed with one `error:` line, returns that line.
pub fn run_err(args: &[String]) -> String {
    let (status, lines) = run(args);
    assert!(!status.success(), "expected a failure: {lines:#?}");
    assert_eq!(status.code(), Some(1), "{lines:#?}");
    let errors: Vec<&String> = lines.iter().filter(|l| l.contains("error:")).collect();
    assert_eq!(errors.len(), 1, "one error line: {lines:#?}");
    assert!(
        !lines.iter().any(|l| l.contains(" iteration 1")),
        "the run must fail before training: {lines:#?}"
    );
    errors[0].clone()
}

/// The newest checkpoint in `dir`.
pub fn latest_checkpoint(dir: &Path) -> Checkpoint {
    let path = checkpoint::latest(dir)
        .unwrap()
        .expect("a checkpoint was written");
    checkpoint::load(&path).unwrap()
}

/// Asserts two parameter sets are bit-identical.
pub fn assert_bit_identical(a: &Params, b: &Params, what: &str) {
    for (i, (x, y)) in a.tensors().iter().zip(b.tensors()).enumerate() {
        let same = x.len() == y.len()
            && x.iter()
                .zip(y.iter())
                .all(|(p, q)| p.to_bits() == q.to_bits());
        assert!(same, "{what}: tensor {i} differs");
    }
}
