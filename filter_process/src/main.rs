use anyhow::Result;
use clap::{Parser, Subcommand};

/// The real-time Deep Tracking filter: subscribes to `scan`, runs one RNN
/// step per scan on a pinned core, publishes `occupancy`, and swaps in live
/// `weights` snapshots between steps.
#[derive(Debug, Parser)]
#[command(version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: filter_process::RunArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Time whole steps (decode + network) on a pinned core with simulator input.
    Bench(filter_process::bench::BenchArgs),
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Bench(args)) => filter_process::bench::run(args),
        None => filter_process::run(cli.run),
    }
}
