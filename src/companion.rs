//! `deeptrack ros2 ARGS…` and `deeptrack bridge ARGS…`: the ROS 2 bridge
//! (`docs/ROS2.md`) and the Zenoh bridge (`docs/BRIDGE.md`), each run as
//! its own process. They are the `deeptrack-ros2` and `deeptrack-bridge`
//! binaries of the `ros2_bridge` and `zenoh_bridge` crates: the DDS and
//! Zenoh stacks they need stay out of this launcher's build, and these
//! subcommands only find the binary beside the running executable and
//! become it (`exec`), so its signals, stdout summary and exit status are
//! the companion's own.

use std::os::unix::process::CommandExt as _;

use anyhow::{Context, Result};

/// The ROS 2 bridge's binary, looked for beside this one.
pub const ROS2_BINARY: &str = "deeptrack-ros2";
/// The Zenoh bridge's binary, looked for beside this one.
pub const BRIDGE_BINARY: &str = "deeptrack-bridge";

/// Every argument after the subcommand, handed to the companion untouched
/// (its own `--help` included).
#[derive(Debug, Clone, clap::Args)]
#[command(disable_help_flag = true)]
pub struct CompanionArgs {
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        value_name = "ARGS"
    )]
    pub args: Vec<String>,
}

/// Replaces this process with the companion `binary`; returns only on failure.
pub fn exec(binary: &str, args: CompanionArgs) -> Result<()> {
    let program = crate::procs::binary(binary)?;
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
