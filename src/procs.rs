//! Starting, watching and stopping the pipeline's processes: the launcher,
//! the load test and the integration tests all supervise children the same
//! way.
//!
//! * Binaries are found next to the running executable (or, for test and
//!   bench executables in `target/<profile>/deps/`, one level up).
//! * Each child's stderr is read line by line on a thread of its own; lines
//!   go to a callback (prefixed printing, a log, a status panel) and the
//!   last one is kept for the "why did it die" report.
//! * Stopping sends SIGTERM, waits, then SIGKILLs: a child that ignores the
//!   request cannot keep the launcher (or a test) alive.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

/// The path of a sibling binary of the workspace (e.g. `"sim_process"`).
pub fn binary(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("Unable to locate the running executable")?;
    let mut dir = exe.parent().map(PathBuf::from).unwrap_or_default();
    for _ in 0..2 {
        let candidate = dir.join(name);
        if candidate.is_file() {
            return Ok(candidate);
        }
        if !dir.pop() {
            break;
        }
    }
    bail!(
        "Unable to find the {name} binary next to {} since it was not built: run `cargo build --release --workspace`",
        exe.display()
    )
}

/// Where a child's stderr lines go.
pub type LineSink = Arc<dyn Fn(&str, &str) + Send + Sync>;

/// One supervised child process.
pub struct Managed {
    pub name: String,
    child: std::process::Child,
    last_line: Arc<Mutex<String>>,
    reader: Option<std::thread::JoinHandle<()>>,
    exit: Option<ExitStatus>,
}

impl Managed {
    /// Starts `binary args…` with stdout inherited and stderr piped to `sink`.
    pub fn spawn(
        name: &str,
        binary: &std::path::Path,
        args: &[String],
        sink: LineSink,
    ) -> Result<Self> {
        let mut child = Command::new(binary)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("Unable to start {name} ({})", binary.display()))?;
        let stderr = child.stderr.take().expect("stderr was piped");
        let last_line = Arc::new(Mutex::new(String::new()));
        let reader = {
            let last_line = Arc::clone(&last_line);
            let name = name.to_string();
            std::thread::spawn(move || {
                for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                    sink(&name, &line);
                    *last_line.lock().expect("no panics while holding") = line;
                }
            })
        };
        Ok(Self {
            name: name.into(),
            child,
            last_line,
            reader: Some(reader),
            exit: None,
        })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The exit status if the child has exited (non-blocking).
    pub fn try_exit(&mut self) -> Result<Option<ExitStatus>> {
        if self.exit.is_none() {
            self.exit = self
                .child
                .try_wait()
                .with_context(|| format!("Unable to poll {}", self.name))?;
        }
        Ok(self.exit)
    }

    /// Waits for the child to exit by itself, at most `timeout`.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Result<Option<ExitStatus>> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.try_exit()? {
                self.join_reader();
                return Ok(Some(s));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The last line the child wrote to stderr.
    pub fn last_line(&self) -> String {
        self.last_line
            .lock()
            .expect("no panics while holding")
            .clone()
    }

    /// SIGTERM, wait up to `grace`, then SIGKILL. Returns the exit status.
    pub fn stop(&mut self, grace: Duration) -> Result<ExitStatus> {
        if self.try_exit()?.is_none() {
            // SAFETY: signalling our own child by pid; it has not been reaped yet.
            unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
            if self.wait_timeout(grace)?.is_none() {
                self.child.kill().ok();
                self.exit = Some(
                    self.child
                        .wait()
                        .with_context(|| format!("Unable to reap {}", self.name))?,
                );
            }
        }
        self.join_reader();
        Ok(self.exit.expect("exited"))
    }

    fn join_reader(&mut self) {
        if let Some(r) = self.reader.take() {
            r.join().ok();
        }
    }
}

impl Drop for Managed {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(2)).ok();
    }
}

/// Why a child ended, in words: "exited with code 3" / "killed by signal 9 (SIGKILL)".
pub fn describe_exit(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    if let Some(code) = status.code() {
        return format!("exited with code {code}");
    }
    match status.signal() {
        Some(sig) => {
            let name = match sig {
                libc::SIGKILL => "SIGKILL",
                libc::SIGTERM => "SIGTERM",
                libc::SIGINT => "SIGINT",
                libc::SIGSEGV => "SIGSEGV",
                libc::SIGABRT => "SIGABRT",
                _ => "signal",
            };
            format!("killed by signal {sig} ({name})")
        }
        None => "ended".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> LineSink {
        Arc::new(|_, _| {})
    }

    #[test]
    fn a_child_that_dies_is_reported_with_its_last_words() {
        let mut c = Managed::spawn(
            "sh",
            std::path::Path::new("/bin/sh"),
            &["-c".into(), "echo going down >&2; exit 3".into()],
            quiet(),
        )
        .unwrap();
        let status = c
            .wait_timeout(Duration::from_secs(10))
            .unwrap()
            .expect("exits");
        assert_eq!(describe_exit(status), "exited with code 3");
        assert_eq!(c.last_line(), "going down");
    }

    #[test]
    fn stop_escalates_to_sigkill_for_a_child_that_ignores_sigterm() {
        let mut c = Managed::spawn(
            "stubborn",
            std::path::Path::new("/bin/sh"),
            &[
                "-c".into(),
                "trap '' TERM; echo ready >&2; while :; do sleep 0.05; done".into(),
            ],
            quiet(),
        )
        .unwrap();
        while c.last_line() != "ready" {
            std::thread::yield_now();
        }
        let status = c.stop(Duration::from_millis(200)).unwrap();
        assert_eq!(describe_exit(status), "killed by signal 9 (SIGKILL)");
    }

    #[test]
    fn a_missing_binary_is_named() {
        let e = binary("no_such_binary_xyz").unwrap_err().to_string();
        assert!(e.contains("no_such_binary_xyz"), "{e}");
    }
}
