//! Running the real `trainer_process` binary in tests: tiny, fast runs
//! (16×16 grid, 10-step sequences), stderr collected line by line, scratch
//! directories removed afterwards.
#![allow(dead_code)] // each test binary uses a different part

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use network::model::Params;
use trainer_process::checkpoint::{self, Checkpoint};

/// Bound on every wait for the binary (against hangs, not a synchronisation delay).
pub const TIMEOUT: Duration = Duration::from_secs(120);

/// A small, fast training setup: a 16×16 grid, 10-step sequences, no snapshots.
pub fn tiny() -> Vec<String> {
    [
        "--grid-width",
        "16",
        "--grid-height",
        "16",
        "--robot-row",
        "13",
        "--robot-col",
        "8",
        "--seq-len",
        "10",
        "--publish-every",
        "0",
        "--status-interval",
        "0.05",
    ]
    .map(String::from)
    .to_vec()
}

/// `tiny()` plus `extra`.
pub fn tiny_with(extra: &[&str]) -> Vec<String> {
    let mut args = tiny();
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

/// A scratch directory, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Self {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "dt-trainer-{tag}-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    pub fn arg(&self, name: &str) -> String {
        self.join(name).to_string_lossy().into_owned()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The trainer binary, running, with its stderr lines arriving on a channel.
pub struct Running {
    pub child: Child,
    lines: mpsc::Receiver<String>,
    pub seen: Vec<String>,
}

impl Running {
    pub fn spawn(args: &[String]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_trainer_process"))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the trainer binary starts");
        let stderr = child.stderr.take().expect("piped");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                eprintln!("[trainer] {line}");
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Self {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// Waits for a stderr line containing `needle` and returns it.
    pub fn wait_line(&mut self, needle: &str) -> String {
        let deadline = Instant::now() + TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if line.contains(needle) {
                        return line;
                    }
                }
                Err(e) => panic!("no line with {needle:?} ({e}); got {:#?}", self.seen),
            }
        }
    }

    /// Waits for the exit; returns the status and every stderr line.
    pub fn finish(mut self) -> (ExitStatus, Vec<String>) {
        // The reader thread ends with the pipe, so collecting until the
        // channel closes gets every line.
        while let Ok(line) = self.lines.recv_timeout(TIMEOUT) {
            self.seen.push(line);
        }
        let status = self.child.wait().expect("the trainer exits");
        (status, self.seen)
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
