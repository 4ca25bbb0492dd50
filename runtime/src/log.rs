//! Output that never takes a process down.
//!
//! `eprintln!` and `println!` panic when their stream cannot be written
//! ("failed printing to stderr: Broken pipe"), so a journald restart, a
//! `2>&1 | head` or a `| head` would kill a process that is otherwise fine.
//!
//! * Log and status lines go through [`log_line!`](crate::log_line): a line
//!   stderr will not take is dropped and counted ([`dropped_lines`]), and the
//!   process goes on.
//! * A role's result on stdout (its summary) goes through [`result_line`]:
//!   the same, because a perception process never fails over its output.
//! * A tool's output goes through [`out_line!`](crate::out_line), which
//!   returns the failure ([`StdoutError`]): the tool stops, and its `main`
//!   hands the error to [`tool_exit`], which ends it quietly with status 0
//!   when the reader went away (`| head` has what it wanted), as Unix tools
//!   do. Returning instead of exiting on the spot drops the tool's iceoryx2
//!   ports on the way, so it leaves no shared memory behind.
//!
//! Rust ignores SIGPIPE, so writes to a pipe without a reader fail with
//! `EPIPE` ([`io::ErrorKind::BrokenPipe`]) instead of killing the process.

use std::error::Error;
use std::fmt;
use std::io::{self, Write as _};
use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// Lines this process could not write (log lines to stderr, result lines
/// to stdout).
static DROPPED: AtomicU64 = AtomicU64::new(0);

/// Writes one line to stderr; on failure counts it instead of panicking.
pub fn write_line(args: fmt::Arguments<'_>) {
    let mut stderr = io::stderr().lock();
    if writeln!(stderr, "{args}").is_err() {
        DROPPED.fetch_add(1, Relaxed);
    }
}

/// How many log or result lines this process has dropped because stderr or
/// stdout was closed or failed.
pub fn dropped_lines() -> u64 {
    DROPPED.load(Relaxed)
}

/// `eprintln!` that drops (and counts) a line stderr will not take instead
/// of panicking; see [`crate::log`].
#[macro_export]
macro_rules! log_line {
    ($($arg:tt)*) => {
        $crate::log::write_line(format_args!($($arg)*))
    };
}

/// Output a tool could not write to stdout.
#[derive(Debug, thiserror::Error)]
#[error("Unable to write to stdout since {0}")]
pub struct StdoutError(#[source] io::Error);

impl StdoutError {
    /// Whether the reader of stdout went away (a closed pipe): the tool's
    /// job is done, not failed.
    pub fn reader_gone(&self) -> bool {
        self.0.kind() == io::ErrorKind::BrokenPipe
    }
}

/// Writes `args` to stdout and flushes it, so that a reader that went away
/// is noticed at this write, not at exit.
pub fn write_stdout(args: fmt::Arguments<'_>) -> Result<(), StdoutError> {
    let mut stdout = io::stdout().lock();
    stdout
        .write_fmt(args)
        .and_then(|()| stdout.flush())
        .map_err(StdoutError)
}

/// `println!` that returns a [`StdoutError`] instead of panicking; see
/// [`crate::log`].
#[macro_export]
macro_rules! out_line {
    ($($arg:tt)*) => {
        $crate::log::write_stdout(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// Writes a role's result line to stdout; if stdout will not take it, the
/// line is dropped and counted like a log line (the summary is also in the
/// role's log), and the role exits as it would have.
pub fn result_line(args: fmt::Arguments<'_>) {
    if write_stdout(format_args!("{args}\n")).is_err() {
        DROPPED.fetch_add(1, Relaxed);
    }
}

/// The exit of the tool `tool` after `error`: quietly success when the error
/// is that stdout's reader went away (anywhere in its chain of causes),
/// otherwise one line on stderr (never a backtrace) and failure.
pub fn tool_exit(tool: &str, error: &(dyn Error + 'static)) -> ExitCode {
    if reader_gone(error) {
        return ExitCode::SUCCESS;
    }
    crate::log_line!("{tool}: error: {}", crate::report::one_line(error));
    ExitCode::FAILURE
}

/// Whether `error` or one of its causes is a [`StdoutError`] whose reader
/// went away.
fn reader_gone(error: &(dyn Error + 'static)) -> bool {
    let mut cause = Some(error);
    while let Some(e) = cause {
        if e.downcast_ref::<StdoutError>()
            .is_some_and(StdoutError::reader_gone)
        {
            return true;
        }
        cause = e.source();
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tool's error around a failed write, as `anyhow::Context` makes it.
    #[derive(Debug, thiserror::Error)]
    #[error("Unable to print the report since {0}")]
    struct Wrapped(#[source] StdoutError);

    fn stdout_error(kind: io::ErrorKind) -> StdoutError {
        StdoutError(io::Error::from(kind))
    }

    #[test]
    fn a_gone_reader_is_found_under_any_number_of_causes() {
        let direct = stdout_error(io::ErrorKind::BrokenPipe);
        assert!(reader_gone(&direct));
        let wrapped = Wrapped(stdout_error(io::ErrorKind::BrokenPipe));
        assert!(reader_gone(&wrapped));
        assert_eq!(tool_exit("test", &wrapped), ExitCode::SUCCESS);
    }

    #[test]
    fn other_failures_and_other_broken_pipes_are_errors() {
        let full = Wrapped(stdout_error(io::ErrorKind::StorageFull));
        assert!(!reader_gone(&full));
        assert_eq!(tool_exit("test", &full), ExitCode::FAILURE);
        // EPIPE from some other pipe (a child's stdin, a socket) is not the
        // reader of stdout going away.
        let other_pipe = io::Error::from(io::ErrorKind::BrokenPipe);
        assert!(!reader_gone(&other_pipe));
    }
}
