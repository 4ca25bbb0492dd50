//! The launcher's command line: `deeptrack [demo|topic|eval|validate|render|
//! loadtest|view] ...`. Defined in the library (not in `main.rs`) so that the
//! README's command lines are parsed by these very definitions in
//! `tests/readme_commands.rs`.

use clap::{Parser, Subcommand};

use crate::{eval, loadtest, record, render, replay, view};

/// Deep Tracking: a recurrent network that filters raw 2D laser scans into a
/// full, un-occluded occupancy grid.
#[derive(Debug, Parser)]
#[command(version, about)]
pub struct Cli {
    /// What to run (default: `demo`, the live pipeline).
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the live pipeline: simulator, filter (core 0) and live trainer (core 1).
    Demo(crate::demo::DemoArgs),
    /// Inspect the pipeline's topics like `ros2 topic`: list, info, echo, hz, bw.
    #[command(subcommand)]
    Topic(crate::topic::TopicCommand),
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
    /// Publish a recording's scans (MCAP, ROS 1 bag or CARMEN log) on an
    /// instance's scan topic: at the recorded timing, --rate-hz N, or --max
    /// (as fast as the filter answers).
    Replay(replay::ReplayArgs),
    /// Record an instance's topics to MCAP in standard ROS 2 encodings
    /// (LaserScan, OccupancyGrid, deeptrack_msgs), until --seconds or
    /// Ctrl-C; a killed recording is readable up to its last flushed chunk.
    Record(record::RecordArgs),
    /// List the running pipelines (instances) and the roles running on each.
    List(crate::list::ListArgs),
    /// The ROS 2 bridge (docs/ROS2.md): sensor_msgs/LaserScan in, the
    /// filter's answers out as nav_msgs/OccupancyGrid; runs the
    /// `deeptrack-ros2` binary built beside this one (`deeptrack ros2
    /// --help` for its flags).
    Ros2(crate::companion::CompanionArgs),
    /// The Zenoh bridge (docs/BRIDGE.md): an instance's topics to and from
    /// other hosts as deeptrack/ROBOT/TOPIC, for remote consumers and
    /// fleets; runs the `deeptrack-bridge` binary built beside this one
    /// (`deeptrack bridge --help` for its flags).
    Bridge(crate::companion::CompanionArgs),
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory as _;

    /// Every subcommand that takes weights lists the built-in names in its
    /// `--help`, spelled as `network::weight_file::resolve` accepts them.
    #[test]
    fn weights_flags_list_the_built_in_names() {
        let mut cli = Cli::command();
        for name in ["demo", "eval", "render", "loadtest"] {
            let help = cli
                .find_subcommand_mut(name)
                .unwrap_or_else(|| panic!("{name}"))
                .render_long_help()
                .to_string();
            assert!(
                help.contains(&format!(
                    "--weights <{}|PATH>",
                    network::weight_file::BUILT_IN_NAMES
                )),
                "{name}: {help}"
            );
        }
    }
}
