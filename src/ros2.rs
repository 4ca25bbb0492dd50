//! `deeptrack ros2 ARGS…`: the ROS 2 bridge (`docs/ROS2.md`), run as its own
//! process. The bridge is the `deeptrack-ros2` binary of the `ros2_bridge`
//! crate: the DDS stack it needs stays out of this launcher's build, and
//! this subcommand only finds that binary beside the running executable and
//! becomes it (`exec`), so its signals, stdout summary and exit status are
//! the bridge's own.

use std::os::unix::process::CommandExt as _;

use anyhow::{Context, Result};

/// The bridge's binary, looked for beside this one.
pub const BRIDGE_BINARY: &str = "deeptrack-ros2";

/// Every argument after `ros2`, handed to the bridge untouched (its own
/// `--help` included).
#[derive(Debug, Clone, clap::Args)]
#[command(disable_help_flag = true)]
pub struct Ros2Args {
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        value_name = "BRIDGE ARGS"
    )]
    pub args: Vec<String>,
}

/// Replaces this process with the bridge; returns only on failure.
pub fn run(args: Ros2Args) -> Result<()> {
    let program = crate::procs::binary(BRIDGE_BINARY)?;
    let err = std::process::Command::new(&program.path)
        .args(&program.leading_args)
        .args(&args.args)
        .exec();
    Err(err).with_context(|| {
        format!(
            "Unable to run {} since it could not be executed",
            program.path.display()
        )
    })
}
