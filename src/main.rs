//! `deeptrack`: the launcher and the tools around the pipeline.
use anyhow::Result;
use clap::{Parser, Subcommand};

mod topic;

/// Deep Tracking: a recurrent network that filters raw 2D laser scans into a
/// full, un-occluded occupancy grid.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Inspect the pipeline's topics (list, echo, hz).
    #[command(subcommand)]
    Topic(topic::TopicCommand),
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Topic(cmd) => topic::run(cmd),
    }
}
