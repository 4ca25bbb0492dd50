//! What every deeptrack process's main loop shares, below any message or
//! network type: nothing here knows what a scan or a weight is.
//!
//! * [`clock`] — the monotonic clock of every stamp; [`run`] — run ids
//! * [`rt`] — pinning a thread to a core and real-time priority
//! * [`shutdown`] — SIGINT/SIGTERM as a flag the loops poll
//! * [`latency`] — latency histograms and their percentiles
//! * [`atomic_file`] — crash-safe file replacement (temp file, fsync, rename)
//!   and bounded reads
//! * [`log`] — log and output lines that never take a process down;
//!   [`report`] — errors as one line
pub mod atomic_file;
pub mod clock;
pub mod latency;
pub mod log;
pub mod report;
pub mod rt;
pub mod run;
pub mod shutdown;
