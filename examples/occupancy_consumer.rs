//! A consumer of the filter's answers: what a planner or a safety monitor
//! downstream of `filter_process` does with the `occupancy` topic.
//!
//! It blocks on the `occupancy` event (no polling), then reads every new
//! answer in place — the ~130 KB sample stays in shared memory, nothing is
//! copied — checks its grid geometry, and turns cells into points in the
//! robot frame with [`GridSpec::robot_from_cell`]. Per answer it prints the
//! scan's `seq`, how old the scan is now, the weights version, the number of
//! cells at `p ≥ --threshold` and the nearest such cell (distance and
//! bearing, robot frame: `+x` forward, bearings counter-clockwise from it).
//! One line per answer goes to stdout; readiness, "no publisher on … yet"
//! (nothing answers a second after the start), a jump in `seq` (the
//! subscriber's buffer overflowed because this process fell behind: reported,
//! not hidden) go to stderr, and so does a change of the answers' `run_id`:
//! the filter restarted, and a gap around it is the answers lost meanwhile.
//!
//! ```sh
//! cargo build --release --workspace --examples
//! target/release/filter_process --core 0 &
//! target/release/examples/scanner_publisher --rate-hz 10 &   # or sim_process
//! target/release/examples/occupancy_consumer --count 20
//! ```

use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use common::geometry::GridSpec;
use common::ipc::{IpcArgs, IpcConfig, PublisherWatch, Topic, wait_for_notification};
use common::msg::OccupancyMsg;
use glam::Vec2;
use runtime::clock::now_ns;
use runtime::shutdown::Shutdown;

/// A consumer of the filter's answers: reads each occupancy answer in place
/// and prints its seq, age, weights version, occupied cells and the nearest.
#[derive(Debug, Parser)]
struct Args {
    #[command(flatten)]
    ipc: IpcArgs,
    /// Probability at which a cell counts as occupied.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.5)]
    threshold: f32,
    /// Stop after this many answers (0 = until Ctrl-C).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    count: u64,
}

/// The nearest cell at or above the threshold, robot frame.
struct Nearest {
    point_in_robot: Vec2,
    probability: f32,
}

/// Cells at `p ≥ threshold`, and the nearest of them to the robot.
fn occupied_cells(
    grid: &GridSpec,
    probabilities: &[f32],
    threshold: f32,
) -> (usize, Option<Nearest>) {
    let mut count = 0;
    let mut nearest: Option<Nearest> = None;
    for row in 0..grid.height {
        for col in 0..grid.width {
            let probability = probabilities[grid.index(row, col)];
            if probability < threshold {
                continue;
            }
            count += 1;
            let point_in_robot = grid.robot_from_cell(row, col);
            if nearest
                .as_ref()
                .is_none_or(|n| point_in_robot.length() < n.point_in_robot.length())
            {
                nearest = Some(Nearest {
                    point_in_robot,
                    probability,
                });
            }
        }
    }
    (count, nearest)
}

fn main() -> ExitCode {
    // A reader of stdout that went away (`| head`) is a quiet success.
    match consume(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => runtime::log::tool_exit("occupancy_consumer", &*e),
    }
}

fn consume(args: &Args) -> Result<()> {
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.threshold),
        "Unable to use --threshold {} since a probability lies in [0, 1]",
        args.threshold
    );
    let ipc = IpcConfig::from(&args.ipc);
    let node = ipc.node("occupancy_consumer")?;
    let answers = ipc.subscriber::<OccupancyMsg>(&node)?;
    let wake = ipc.listener(&node, Topic::Occupancy)?;
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    runtime::log_line!(
        "occupancy_consumer: ready on {}",
        ipc.service_path(Topic::Occupancy)
    );

    let mut received = 0;
    let mut watch = PublisherWatch::<OccupancyMsg>::new(&ipc);
    // (seq, filter run id) of the last answer: a new run id is a restarted
    // filter, so the answers missing around it were lost to the restart.
    let mut last: Option<(u64, u64)> = None;
    while !shutdown.requested() && (args.count == 0 || received < args.count) {
        watch.check(&node, received > 0)?;
        wait_for_notification(&wake, Duration::from_millis(100))
            .context("Unable to wait for the occupancy event")?;
        while let Some(answer) = answers.receive().context("Unable to receive an answer")? {
            let age_ms = now_ns().saturating_sub(answer.scan_stamp_ns) as f64 * 1e-6;
            if let Some((last_seq, last_run)) = last {
                let restarted = answer.run_id != last_run;
                if restarted {
                    runtime::log_line!(
                        "filter restarted: run id {last_run:016x} -> {:016x}",
                        answer.run_id
                    );
                }
                if answer.seq > last_seq.saturating_add(1) {
                    runtime::log_line!(
                        "gap: {} answers after seq {last_seq} were dropped{}",
                        answer.seq - last_seq - 1,
                        if restarted {
                            " (during the restart)"
                        } else {
                            ""
                        }
                    );
                }
            }
            last = Some((answer.seq, answer.run_id));
            received += 1;
            // A bad geometry is one bad message, not the end of the stream.
            let grid = match answer.geometry.spec() {
                Ok(grid) => grid,
                Err(e) => {
                    runtime::log_line!(
                        "seq {}: skipped, its grid geometry is unusable: {e}",
                        answer.seq
                    );
                    continue;
                }
            };
            let (count, nearest) =
                occupied_cells(&grid, &answer.probabilities[..grid.cells()], args.threshold);
            let nearest = nearest.map_or("none".to_string(), |n| {
                format!(
                    "{:.1} m at {:.0}° (p {:.2})",
                    n.point_in_robot.length(),
                    n.point_in_robot.y.atan2(n.point_in_robot.x).to_degrees(),
                    n.probability
                )
            });
            runtime::out_line!(
                "seq {} age {age_ms:.2} ms weights v{} occupied {count} cells nearest {nearest}",
                answer.seq,
                answer.weights_version
            )?;
            if args.count != 0 && received >= args.count {
                break;
            }
        }
    }
    Ok(())
}
