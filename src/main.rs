//! `deeptrack`: the launcher and the tools around the pipeline.
use anyhow::Result;
use clap::{Parser, Subcommand};
use deeptrack::{eval, render, view};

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
    /// Score a weight file against ground truth on held-out simulator
    /// sequences, beside the observation-only and last-seen baselines:
    /// BCE and F1 on visible and occluded cells, in blind (dropped) frames,
    /// by prediction horizon, and the recall of fully hidden objects.
    Eval(eval::cli::EvalArgs),
    /// Write a simulated sequence filtered by a weight file as PNG frames
    /// and an animated GIF: observation | prediction | truth.
    Render(render::RenderArgs),
    /// Watch a running pipeline live in the terminal (24-bit colour):
    /// observation | prediction | truth, with a status line.
    View(view::ViewArgs),
}

fn main() -> Result<()> {
    let command = Cli::parse()
        .command
        .unwrap_or_else(|| Command::Demo(demo::DemoArgs::parse_from(["demo"])));
    match command {
        Command::Demo(args) => demo::run(args),
        Command::Topic(cmd) => topic::run(cmd),
        Command::Eval(args) => eval::cli::run(args),
        Command::Render(args) => render::run(args),
        Command::View(args) => view::run(args),
    }
}
