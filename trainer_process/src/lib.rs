//! The trainer: learns the network's weights asynchronously, beside the
//! filter, from raw observation sequences.
//!
//! * [`dropout`] — the unsupervised training signal: which frames and cells
//!   of a sequence the network is shown.
//! * [`optim`] — SGD, Adagrad, Adam over every parameter tensor, with
//!   optional global gradient-norm clipping.
//! * [`schedule`] — the learning rate by iteration (constant, or a linear
//!   or cosine decay).
//! * [`train`] — [`train::Trainer`]: one iteration = dropout, forward and
//!   back-propagation through time over a batch, one optimiser step.
//! * [`mod@bench`] — the training-speed benchmark of the `bench` subcommand.
//!
//! The process around them:
//!
//! * [`main_from`] — the binary's `main`: parses the command line and runs
//!   the training, `bench` ([`bench::run`]) or `export` ([`run::export`]);
//! * [`cli`] — the command line and its validation into a [`cli::Plan`];
//! * [`source`] — training sequences from the simulator or the live stream;
//! * [`mod@run`] — the iteration loop, exact resumption, the outputs;
//! * [`checkpoint`] — checkpoint files; [`publish`] — weight snapshots;
//! * [`gate`] — which snapshots may reach the filter: no worse than the
//!   weights it runs on held-back recent data;
//! * [`progress`] — the progress bar or log lines.
pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod dropout;
pub mod gate;
pub mod optim;
pub mod progress;
pub mod publish;
pub mod run;
pub mod schedule;
pub mod source;
pub mod train;

use std::process::ExitCode;

use runtime::report::one_line;

use crate::cli::{Cli, Command, command_line};
use crate::progress::Log;

/// Runs `trainer_process` with `args` (the first is the program name): the
/// binary's `main`, also run by the launcher from its own executable when
/// the `trainer_process` binary is not installed beside it.
pub fn main_from(args: impl IntoIterator<Item = String>) -> ExitCode {
    let args: Vec<String> = args.into_iter().collect();
    let cli = common::config::parse::<Cli>(&args, common::config::Role::Trainer);
    let result = cli
        .map_err(anyhow::Error::from)
        .and_then(|cli| match &cli.command {
            Some(Command::Bench(bench_args)) => bench::run(bench_args),
            Some(Command::Export(export_args)) => run::export(export_args),
            None => run::train(&cli.train, command_line(args)),
        });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            Log::plain().line(format_args!("error: {}", one_line(&*e)));
            ExitCode::FAILURE
        }
    }
}
