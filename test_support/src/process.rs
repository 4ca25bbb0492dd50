//! The real processes a test starts: a workspace binary found beside the
//! test's executable, run with its stderr kept line by line, and killed
//! when the test lets go of it.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::time::Duration;

use crate::{LineLog, spawn_logged};

/// A process killed (SIGKILL) when dropped, its stderr lines kept.
pub struct Proc {
    child: std::process::Child,
    pub log: LineLog,
}

impl Proc {
    /// Starts `path` with `args`; its stderr lines are echoed as `[name] …`.
    pub fn spawn(name: &str, path: &Path, args: &[String]) -> Self {
        let (child, log) = spawn_logged(name, Command::new(path).args(args));
        Self { child, log }
    }

    /// SIGTERM, then waits for the exit: stderr closes when the process
    /// ends (panics after `timeout`).
    pub fn terminate(&mut self, timeout: Duration) -> ExitStatus {
        let pid = libc::pid_t::try_from(self.child.id()).expect("a pid fits pid_t");
        // SAFETY: signalling our own child, which has not been reaped.
        unsafe { libc::kill(pid, libc::SIGTERM) };
        self.log.wait_closed(timeout);
        self.child.wait().expect("the child can be waited on")
    }

    /// SIGKILL, then waits for the exit: a crash or a power cut, as the
    /// process's peers see it.
    pub fn kill(&mut self) -> ExitStatus {
        let _ = self.child.kill();
        self.child.wait().expect("the child can be waited on")
    }

    /// Waits for the exit, which must come within `timeout` (its stderr closes first).
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        self.log.wait_closed(timeout);
        self.child.wait().expect("the child can be waited on")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A workspace binary next to this test's executable (`target/<profile>`),
/// built by `cargo test --workspace`.
pub fn workspace_binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing (for this test: cargo build --release -p {name}, then rerun it)",
        path.display()
    );
    path
}
