//! Log lines that never take a process down.
//!
//! `eprintln!` panics when stderr cannot be written ("failed printing to
//! stderr: Broken pipe"), so a journald restart or a `2>&1 | head` would kill
//! a perception process that is otherwise fine. Every process writes its log
//! and status lines through [`log_line!`](crate::log_line) instead: a line
//! that cannot be written is dropped and counted ([`dropped_lines`]), and the
//! process goes on.

use std::fmt;
use std::io::Write as _;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// Lines this process could not write to stderr.
static DROPPED: AtomicU64 = AtomicU64::new(0);

/// Writes one line to stderr; on failure counts it instead of panicking.
pub fn write_line(args: fmt::Arguments<'_>) {
    let mut stderr = std::io::stderr().lock();
    if writeln!(stderr, "{args}").is_err() {
        DROPPED.fetch_add(1, Relaxed);
    }
}

/// How many log lines this process has dropped because stderr was closed
/// or failed.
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
