//! Starting, watching and stopping the pipeline's processes: the launcher,
//! the load test and the integration tests all supervise children the same
//! way.
//!
//! * Binaries are found next to the running executable (or, for test and
//!   bench executables in `target/<profile>/deps/`, one level up).
//! * Each child's stderr is read line by line on a thread of its own; lines
//!   go to a callback (prefixed printing, a log, a status panel) and the
//!   last one is kept for the "why did it die" report.
//! * Each child's stdout (where the processes print their final summary as
//!   JSON) is collected whole, for [`Managed::stdout`] after it exits.
//! * Stopping sends SIGTERM, waits, then SIGKILLs: a child that ignores the
//!   request cannot keep the launcher (or a test) alive.
//! * Every child dies with its parent: it is started with a parent-death
//!   signal (SIGKILL), so a launcher or a test that is itself killed — kill
//!   -9 included, where no cleanup code runs — leaves no filter pinned to a
//!   core or scanner publishing on. Linux sends it when the *thread* that
//!   started the child ends, so a child is started from the thread that
//!   owns its [`Managed`] for as long as it runs (the launcher's main
//!   thread, a test's own thread).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, ExitStatus, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

/// The hidden first argument of `deeptrack` that runs a pipeline role
/// (`deeptrack __role sim_process --rate-hz 10 …`).
pub const ROLE_FLAG: &str = "__role";

/// The roles `deeptrack` can run from its own executable.
pub const ROLES: [&str; 3] = ["sim_process", "filter_process", "trainer_process"];

/// A program to start: an executable and the arguments that come before the
/// caller's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Program {
    pub path: PathBuf,
    pub leading_args: Vec<String>,
}

impl Program {
    /// Just an executable.
    pub fn at(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            leading_args: Vec::new(),
        }
    }
}

/// How to start the workspace binary `name` (e.g. `"sim_process"`), looked
/// for next to the running executable (or, for test and bench executables in
/// `target/<profile>/deps/`, one level up). A pipeline role runs from the
/// `deeptrack` executable there with [`ROLE_FLAG`]` name` whenever it is
/// present: the launcher is built from the same sources as the running
/// program (`cargo run` and `cargo test` of this package rebuild it), where a
/// standalone `filter_process` beside it may be left over from an older
/// `cargo build --workspace` — tests once ran such a stale binary. The
/// standalone binary is the fallback (an install with only the role
/// binaries), and the only way for any other name.
pub fn binary(name: &str) -> Result<Program> {
    let exe = std::env::current_exe().context("Unable to locate the running executable")?;
    let mut dirs = Vec::new();
    let mut dir = exe.parent().map(PathBuf::from).unwrap_or_default();
    for _ in 0..2 {
        dirs.push(dir.clone());
        if !dir.pop() {
            break;
        }
    }
    let find = |file: &str| dirs.iter().map(|d| d.join(file)).find(|c| c.is_file());
    if ROLES.contains(&name)
        && let Some(launcher) = find("deeptrack")
    {
        return Ok(Program {
            path: launcher,
            leading_args: vec![ROLE_FLAG.into(), name.into()],
        });
    }
    if let Some(found) = find(name) {
        return Ok(Program::at(found));
    }
    bail!(
        "Unable to find the {name} binary next to {} since it was not built: run `cargo build --release --workspace`",
        exe.display()
    )
}

/// Where a child's stderr lines go.
pub type LineSink = Arc<dyn Fn(&str, &str) + Send + Sync>;

/// What the stderr reader thread has seen, shared with the owner.
#[derive(Default)]
struct Stderr {
    /// The last line.
    last: String,
    /// Whether a line contained the ready marker.
    ready: bool,
    /// Whether stderr reached its end (the child closed it or exited).
    closed: bool,
}

/// [`Stderr`] plus the condition the reader signals on every line.
#[derive(Default)]
struct StderrWatch {
    state: Mutex<Stderr>,
    changed: Condvar,
}

impl StderrWatch {
    fn lock(&self) -> std::sync::MutexGuard<'_, Stderr> {
        self.state.lock().expect("no panics while holding")
    }
}

/// One supervised child process.
pub struct Managed {
    pub name: String,
    child: std::process::Child,
    stderr: Arc<StderrWatch>,
    stdout: Arc<Mutex<String>>,
    readers: Vec<std::thread::JoinHandle<()>>,
    exit: Option<ExitStatus>,
}

impl Managed {
    /// Starts `program args…` with stderr piped line by line to `sink` and
    /// stdout collected.
    pub fn spawn(name: &str, program: &Program, args: &[String], sink: LineSink) -> Result<Self> {
        Self::spawn_with_ready(name, program, args, sink, None)
    }

    /// [`Managed::spawn`], watching stderr for a line that contains `ready`
    /// (see [`Managed::wait_ready`]).
    pub fn spawn_with_ready(
        name: &str,
        program: &Program,
        args: &[String],
        sink: LineSink,
        ready: Option<&str>,
    ) -> Result<Self> {
        let mut command = Command::new(&program.path);
        command
            .args(&program.leading_args)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        die_with_parent(&mut command);
        let mut child = command
            .spawn()
            .with_context(|| format!("Unable to start {name} ({})", program.path.display()))?;
        let stderr = child.stderr.take().expect("stderr was piped");
        let mut out = child.stdout.take().expect("stdout was piped");
        let watch = Arc::new(StderrWatch::default());
        let stdout = Arc::new(Mutex::new(String::new()));
        let stdout_reader = {
            let stdout = Arc::clone(&stdout);
            std::thread::spawn(move || {
                let mut text = String::new();
                let _ = std::io::Read::read_to_string(&mut out, &mut text);
                *stdout.lock().expect("no panics while holding") = text;
            })
        };
        let stderr_reader = {
            let watch = Arc::clone(&watch);
            let name = name.to_string();
            let ready = ready.map(str::to_string);
            std::thread::spawn(move || {
                for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                    sink(&name, &line);
                    let mut state = watch.lock();
                    state.ready |= ready.as_deref().is_some_and(|r| line.contains(r));
                    state.last = line;
                    watch.changed.notify_all();
                }
                watch.lock().closed = true;
                watch.changed.notify_all();
            })
        };
        Ok(Self {
            name: name.into(),
            child,
            stderr: watch,
            stdout,
            readers: vec![stderr_reader, stdout_reader],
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

    /// Whether the ready line given to [`Managed::spawn_with_ready`] has
    /// been written (without waiting; see [`Managed::wait_ready`]).
    pub fn ready(&self) -> bool {
        self.stderr.lock().ready
    }

    /// The last line the child wrote to stderr.
    pub fn last_line(&self) -> String {
        self.stderr.lock().last.clone()
    }

    /// Waits up to `timeout` for the ready line given to
    /// [`Managed::spawn_with_ready`]: `Ok(true)` once it was written,
    /// `Ok(false)` if it has not been yet, an error naming how the child
    /// ended and its last line if it died first.
    pub fn wait_ready(&mut self, timeout: Duration) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        let mut state = self.stderr.lock();
        while !state.ready && !state.closed {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            state = self
                .stderr
                .changed
                .wait_timeout(state, left)
                .expect("no panics while holding")
                .0;
        }
        if state.ready {
            return Ok(true);
        }
        drop(state);
        // stderr closed before the ready line: the child is exiting.
        let status = match self.wait_timeout(Duration::from_secs(5))? {
            Some(s) => describe_exit(s),
            None => "closed its stderr".into(),
        };
        bail!(
            "Unable to start {} since it {status} before it was ready; its last line was: {}",
            self.name,
            self.last_line()
        )
    }

    /// Everything the child wrote to stdout; complete once it has exited
    /// (after [`Managed::stop`] or a `wait_timeout` that saw the exit).
    pub fn stdout(&self) -> String {
        self.stdout.lock().expect("no panics while holding").clone()
    }

    /// Sends `signal` to the child (if it has not been reaped yet).
    pub fn signal(&mut self, signal: i32) -> Result<()> {
        if self.try_exit()?.is_none() {
            // SAFETY: signalling our own child by pid; it has not been reaped
            // yet, so the pid cannot have been reused.
            unsafe { libc::kill(self.child.id() as i32, signal) };
        }
        Ok(())
    }

    /// SIGTERM, wait up to `grace`, then SIGKILL. Returns the exit status.
    pub fn stop(&mut self, grace: Duration) -> Result<ExitStatus> {
        if self.try_exit()?.is_none() {
            self.signal(libc::SIGTERM)?;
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
        for r in self.readers.drain(..) {
            r.join().ok();
        }
    }
}

impl Drop for Managed {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(2)).ok();
    }
}

/// Makes the child started by `command` get SIGKILL when the thread that
/// starts it ends (the process exiting or being killed included). If the
/// parent died between the fork and the request, the child is already an
/// orphan that no signal will come for, so it refuses to run.
fn die_with_parent(command: &mut Command) {
    use std::os::unix::process::CommandExt as _;
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: the hook runs in the forked child before exec and calls only
    // async-signal-safe functions (prctl, getppid), allocating nothing.
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != parent {
                return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
            }
            Ok(())
        });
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
            &Program::at("/bin/sh"),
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
    fn stdout_is_collected_whole() {
        let mut c = Managed::spawn(
            "sh",
            &Program::at("/bin/sh"),
            &["-c".into(), "echo '{\"steps\":3}'; echo second".into()],
            quiet(),
        )
        .unwrap();
        c.wait_timeout(Duration::from_secs(10))
            .unwrap()
            .expect("exits");
        assert_eq!(c.stdout(), "{\"steps\":3}\nsecond\n");
    }

    #[test]
    fn stop_escalates_to_sigkill_for_a_child_that_ignores_sigterm() {
        let mut c = Managed::spawn(
            "stubborn",
            &Program::at("/bin/sh"),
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
    fn wait_ready_sees_the_ready_line_and_reports_an_early_death() {
        let mut ok = Managed::spawn_with_ready(
            "sh",
            &Program::at("/bin/sh"),
            &[
                "-c".into(),
                "echo starting >&2; echo 'x: ready now' >&2; echo more >&2; sleep 5".into(),
            ],
            quiet(),
            Some("ready"),
        )
        .unwrap();
        assert!(ok.wait_ready(Duration::from_secs(10)).unwrap());
        let mut dead = Managed::spawn_with_ready(
            "doomed",
            &Program::at("/bin/sh"),
            &[
                "-c".into(),
                "echo cannot open the scan topic >&2; exit 2".into(),
            ],
            quiet(),
            Some("ready"),
        )
        .unwrap();
        let e = dead
            .wait_ready(Duration::from_secs(10))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("doomed") && e.contains("exited with code 2"),
            "{e}"
        );
        assert!(e.contains("cannot open the scan topic"), "{e}");
    }

    #[test]
    fn a_child_dies_with_the_thread_that_started_it() {
        // The thread plays a launcher that is killed: it ends without
        // stopping its child (`forget` skips the Drop that would).
        let pid = std::thread::spawn(|| {
            let c = Managed::spawn(
                "orphan",
                &Program::at("/bin/sh"),
                &["-c".into(), "sleep 60".into()],
                quiet(),
            )
            .unwrap();
            let pid = c.pid();
            std::mem::forget(c);
            pid
        })
        .join()
        .unwrap();
        // Reap it (it is still this process's child) with a bounded wait.
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut status = 0;
        loop {
            // SAFETY: waitpid on our own child with a valid status pointer.
            let r = unsafe { libc::waitpid(pid as i32, &mut status, libc::WNOHANG) };
            if r == pid as i32 {
                break;
            }
            assert!(Instant::now() < deadline, "the orphan {pid} is still alive");
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(libc::WIFSIGNALED(status), "{status:#x}");
        assert_eq!(libc::WTERMSIG(status), libc::SIGKILL);
    }

    #[test]
    fn a_missing_binary_is_named() {
        let e = binary("no_such_binary_xyz").unwrap_err().to_string();
        assert!(e.contains("no_such_binary_xyz"), "{e}");
    }
}
