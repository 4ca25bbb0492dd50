//! `sim_process`: the simulated world and laser scanner as a process. Each
//! step it takes a scan of the [`simulator::Simulator`], publishes it on
//! `scan` and the matching ground truth (same `seq`) on `truth`, notifies
//! both topics' event services, and advances the world — paced to absolute
//! deadlines ([`pacer`]).
//!
//! [`main_from`] parses the command line ([`cli`], into a [`cli::Plan`]) and
//! [`run`] runs it.
//!
//! Messages are written in place into loaned shared-memory samples (they are
//! 8 and 17 KB; nothing is built on the stack): each sample is zeroed, which
//! makes it a valid message whose unused tails are defined, then filled.
//!
//! Episodes: with `--episode-steps N`, every N steps the world restarts from
//! the next episode's seed ([`run::episode_seed`]); the first scan of every
//! episode — and the first scan of the run — carries
//! [`common::msg::SCAN_FLAG_RESET`].

pub mod cli;
pub mod pacer;
pub mod run;

pub use run::READY_LINE;

/// Runs `sim_process` with `args` (the first is the program name): the
/// binary's `main`, also run by the launcher from its own executable when
/// the `sim_process` binary is not installed beside it.
pub fn main_from(args: impl IntoIterator<Item = String>) -> std::process::ExitCode {
    let cli = common::config::parse::<cli::Cli>(args, common::config::Role::Sim);
    match cli
        .map_err(anyhow::Error::from)
        .and_then(|cli| cli.plan())
        .and_then(|plan| run::run(&plan))
    {
        Ok(_summary) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // One line, the whole cause chain: "Unable to X since Y: Z".
            runtime::log_line!("sim_process: error: {}", runtime::report::one_line(&*e));
            std::process::ExitCode::FAILURE
        }
    }
}
