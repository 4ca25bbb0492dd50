//! The stderr lines of a child process, as they arrive, and waiting for
//! one of them with a bounded deadline (a condition variable, no polling).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

#[derive(Debug, Default)]
struct State {
    lines: Vec<String>,
    /// The stream ended: no line will come after these.
    closed: bool,
}

/// The lines a process wrote so far, shared between the thread that reads
/// them and the test that waits for them.
#[derive(Debug, Clone, Default)]
pub struct LineLog {
    shared: Arc<(Mutex<State>, Condvar)>,
}

impl LineLog {
    fn state(&self) -> MutexGuard<'_, State> {
        self.shared.0.lock().expect("no panics while holding")
    }

    /// Adds a line and wakes the waiters.
    pub fn push(&self, line: &str) {
        self.state().lines.push(line.to_string());
        self.shared.1.notify_all();
    }

    /// Marks the end of the stream and wakes the waiters.
    pub fn close(&self) {
        self.state().closed = true;
        self.shared.1.notify_all();
    }

    /// Every line so far.
    pub fn lines(&self) -> Vec<String> {
        self.state().lines.clone()
    }

    /// Waits until `found` returns something for the log's state; panics
    /// when `timeout` passes first, or the stream ended with nothing
    /// found (a bound against hanging, not a synchronisation delay).
    fn wait_until<T>(
        &self,
        timeout: Duration,
        what: &str,
        mut found: impl FnMut(&State) -> Option<T>,
    ) -> T {
        let deadline = Instant::now() + timeout;
        let mut state = self.state();
        loop {
            if let Some(t) = found(&state) {
                return t;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            assert!(
                !state.closed && !left.is_zero(),
                "{what} within {timeout:?}{}; got {:#?}",
                if state.closed {
                    " (the stream ended)"
                } else {
                    ""
                },
                state.lines
            );
            state = self
                .shared
                .1
                .wait_timeout(state, left)
                .expect("no panics while holding")
                .0;
        }
    }

    /// Waits for a line at index `from` or later that contains `needle` and
    /// returns its index and the line; panics when `timeout` passes or the
    /// stream ends first.
    pub fn wait_for_from(&self, from: usize, needle: &str, timeout: Duration) -> (usize, String) {
        self.wait_until(
            timeout,
            &format!("no line containing {needle:?}"),
            |state| {
                state
                    .lines
                    .iter()
                    .enumerate()
                    .skip(from)
                    .find(|(_, l)| l.contains(needle))
                    .map(|(i, l)| (i, l.clone()))
            },
        )
    }

    /// [`LineLog::wait_for_from`] the first line.
    pub fn wait_for(&self, needle: &str, timeout: Duration) -> String {
        self.wait_for_from(0, needle, timeout).1
    }

    /// Waits until the stream ends and returns every line; panics after
    /// `timeout`.
    pub fn wait_closed(&self, timeout: Duration) -> Vec<String> {
        self.wait_until(timeout, "the stream did not end", |state| {
            state.closed.then(|| state.lines.clone())
        })
    }
}

/// Starts `command` with stdin and stdout closed and its stderr read line by
/// line into the returned log (each line also echoed as `[name] line`, for
/// the test's own output); the log closes when the child's stderr does.
pub fn spawn_logged(name: &str, command: &mut Command) -> (Child, LineLog) {
    let mut child = command
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{name} starts: {e}"));
    let stderr = child.stderr.take().expect("stderr is piped");
    let log = LineLog::default();
    let reader = log.clone();
    let name = name.to_string();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("[{name}] {line}");
            reader.push(&line);
        }
        reader.close();
    });
    (child, log)
}
