//! `deeptrack`: the launcher and the tools around the pipeline.
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use deeptrack::{eval, loadtest, procs, render, view};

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
    /// Inspect the pipeline's topics like `ros2 topic`: list, info, echo, hz, bw.
    #[command(subcommand)]
    Topic(topic::TopicCommand),
    /// Score a weight file against ground truth on held-out simulator
    /// sequences, beside the observation-only and last-seen baselines:
    /// BCE and F1 on visible and occluded cells, in blind (dropped) frames,
    /// by prediction horizon, and the recall of fully hidden objects.
    Eval(eval::cli::EvalArgs),
    /// Score every checkpoint of a training run on validation seeds (apart
    /// from eval's test seeds): the validation curves as a table, JSON and
    /// a plot, and the checkpoint to ship by the rule (the best blind k=5
    /// F1 among those whose occluded F1 beats last seen by a margin).
    Validate(eval::validate::ValidateArgs),
    /// Write a simulated sequence filtered by a weight file as PNG frames
    /// and an animated GIF: observation | prediction | truth.
    Render(render::RenderArgs),
    /// Drive the real processes at a list of scan rates, with and without
    /// the trainer on the other core, and report step and end-to-end
    /// latency percentiles, misses, drops, filter CPU and RSS.
    Loadtest(loadtest::cli::LoadtestArgs),
    /// Watch a running pipeline live in the terminal (24-bit colour):
    /// observation | prediction | truth, with a status line.
    View(view::ViewArgs),
}

fn main() -> ExitCode {
    match launch() {
        Ok(code) => code,
        // A reader of stdout that went away (`| head`) is a quiet success.
        Err(e) => common::log::tool_exit("deeptrack", &*e),
    }
}

fn launch() -> Result<ExitCode> {
    let mut args = std::env::args();
    if args.nth(1).as_deref() == Some(procs::ROLE_FLAG) {
        return run_role(args);
    }
    let command = Cli::parse()
        .command
        .unwrap_or_else(|| Command::Demo(demo::DemoArgs::parse_from(["demo"])));
    match command {
        Command::Demo(args) => demo::run(args),
        Command::Topic(cmd) => topic::run(cmd),
        Command::Eval(args) => eval::cli::run(args),
        Command::Validate(args) => eval::validate::run(args),
        Command::Render(args) => render::run(args),
        Command::View(args) => view::run(args),
        Command::Loadtest(args) => loadtest::cli::run(args),
    }?;
    Ok(ExitCode::SUCCESS)
}

/// `deeptrack __role NAME ARGS…`: runs a pipeline role from this
/// executable, for when its own binary is not installed (see
/// [`procs::binary`]).
fn run_role(mut args: impl Iterator<Item = String>) -> Result<ExitCode> {
    let role = args.next().unwrap_or_default();
    let argv = std::iter::once(role.clone()).chain(args);
    Ok(match role.as_str() {
        "sim_process" => sim_process::main_from(argv),
        "filter_process" => filter_process::main_from(argv),
        "trainer_process" => trainer_process::entry::main_from(argv),
        _ => anyhow::bail!(
            "Unable to run the role {role:?} since the roles are {:?}",
            procs::ROLES
        ),
    })
}
