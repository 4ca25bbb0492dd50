//! `filter_process`: the real-time Deep Tracking filter.
//!
//! Two threads:
//! * the **step thread**, pinned to `--core`, owns the `scan` subscriber and
//!   the `occupancy` publisher and runs [`filter::Filter`] once per scan. It
//!   never allocates, locks or does I/O inside its loop; between two steps it
//!   swaps in a new weight snapshot if one is waiting in the [`mailbox`].
//! * the **monitor thread** (the main thread) subscribes to `weights`,
//!   validates each snapshot off the critical path, posts good ones to the
//!   mailbox, rejects bad ones with one log line and a counter, and prints
//!   the status line.
//!
//! [`main_from`] parses the command line ([`cli`], into a [`cli::Plan`]) and
//! [`run::run`] runs it.

pub mod bench;
pub mod cli;
pub mod deadline;
pub mod ego;
pub mod filter;
pub mod gaps;
pub mod mailbox;
pub mod run;
pub mod status;
mod step_loop;
pub mod wake;

pub use step_loop::READY_LINE;

use runtime::report::one_line;

/// Runs `filter_process` with `args` (the first is the program name): the
/// binary's `main`, also run by the launcher from its own executable when
/// the `filter_process` binary is not installed beside it.
pub fn main_from(args: impl IntoIterator<Item = String>) -> std::process::ExitCode {
    let result = common::config::parse::<cli::Cli>(args, common::config::Role::Filter)
        .map_err(anyhow::Error::from)
        .and_then(|cli| match cli.command {
            Some(cli::Command::Bench(args)) => bench::run(args),
            None => cli.run.plan().and_then(run::run),
        });
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            runtime::log_line!("filter_process: error: {}", one_line(&*e));
            std::process::ExitCode::FAILURE
        }
    }
}
