//! `deeptrack`: the launcher and the tools around the pipeline.
use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;
use deeptrack::cli::{Cli, Command};
use deeptrack::{demo, eval, loadtest, procs, record, render, replay, topic, view};

fn main() -> ExitCode {
    match launch() {
        Ok(code) => code,
        // A reader of stdout that went away (`| head`) is a quiet success.
        Err(e) => runtime::log::tool_exit("deeptrack", &*e),
    }
}

fn launch() -> Result<ExitCode> {
    let mut args = std::env::args();
    if args.nth(1).as_deref() == Some(procs::ROLE_FLAG) {
        return run_role(args);
    }
    let command = common::config::parse::<Cli>(std::env::args_os(), common::config::Role::Demo)?
        .command
        .unwrap_or_else(|| Command::Demo(demo::DemoArgs::parse_from(["demo"])));
    match command {
        Command::Demo(args) => demo::run(args),
        Command::Topic(cmd) => topic::run(cmd),
        Command::Eval(args) => eval::cli::run(args),
        Command::Validate(args) => eval::cli::run_validate(args),
        Command::Render(args) => render::run(args),
        Command::View(args) => view::run(args),
        Command::Loadtest(args) => loadtest::cli::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Record(args) => record::run(args),
        Command::List(args) => deeptrack::list::run(args),
        Command::Ros2(args) => deeptrack::companion::exec(deeptrack::companion::ROS2_BINARY, args),
        Command::Bridge(args) => {
            deeptrack::companion::exec(deeptrack::companion::BRIDGE_BINARY, args)
        }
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
        "trainer_process" => trainer_process::main_from(argv),
        _ => anyhow::bail!(
            "Unable to run the role {role:?} since the roles are {:?}",
            procs::ROLES
        ),
    })
}
