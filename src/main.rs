//! `deeptrack`: the launcher and the tools around the pipeline.
use anyhow::Result;
use clap::{Parser, Subcommand};

mod demo;
mod topic;

/// Deep Tracking: a recurrent network that filters raw 2D laser scans into a
/// full, un-occluded occupancy grid.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    /// What to run (default: `demo`, the live pipeline).
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the live pipeline: simulator, filter (core 0) and live trainer (core 1).
    Demo(demo::DemoArgs),
    /// Inspect the pipeline's topics (list, echo, hz).
    #[command(subcommand)]
    Topic(topic::TopicCommand),
}

fn main() -> Result<()> {
    let command = Cli::parse()
        .command
        .unwrap_or_else(|| Command::Demo(demo::DemoArgs::parse_from(["demo"])));
    match command {
        Command::Demo(args) => demo::run(args),
        Command::Topic(cmd) => topic::run(cmd),
    }
}
