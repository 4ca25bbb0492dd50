//! What the test suites share, in one place: allocator-call counting
//! ([`count_allocations!`], [`allocations_during`]), heap allocation of
//! large zeroed messages ([`boxed_filled`]), the small grid the fast tests
//! run on ([`tiny_grid`], [`tiny_trainer_args`]), private pipelines ([`Pipeline`]: a unique
//! iceoryx2 prefix and instance, its `/dev/shm` files removed on drop),
//! scratch directories ([`ScratchDir`]), the stderr lines of a child
//! process ([`LineLog`], [`spawn_logged`]) and the workspace's own processes
//! ([`Proc`], [`workspace_binary`]).
//!
//! The counting allocator is installed by the test binaries that count
//! ([`count_allocations!`]), not by linking this crate, so that a test with
//! an allocator of its own (the hostile weight files' largest-allocation
//! tracker) can use the rest.

mod alloc;
mod lines;
mod pipeline;
mod process;

pub use alloc::{allocations_during, boxed_filled};
pub use lines::{LineLog, spawn_logged};
pub use pipeline::{Pipeline, ScratchDir, unique_name};
pub use process::{Proc, workspace_binary};

#[doc(hidden)]
pub use assert_no_alloc::AllocDisabler as __AllocDisabler;

use common::geometry::GridSpec;

/// The small grid the fast tests run on: 16×16 cells of 1 m, the robot at
/// row 13, column 8.
pub fn tiny_grid() -> GridSpec {
    GridSpec {
        width: 16,
        height: 16,
        resolution: 1.0,
        robot_row: 13,
        robot_col: 8,
    }
}

/// The command-line flags of [`tiny_grid`] (`--grid-width 16 ...`), as every
/// process spells them.
pub fn tiny_grid_args() -> Vec<String> {
    let g = tiny_grid();
    [
        ("--grid-width", g.width.to_string()),
        ("--grid-height", g.height.to_string()),
        ("--robot-row", g.robot_row.to_string()),
        ("--robot-col", g.robot_col.to_string()),
    ]
    .into_iter()
    .flat_map(|(flag, value)| [flag.to_string(), value])
    .collect()
}

/// Steps per training sequence of the fast trainer runs ([`tiny_trainer_args`]).
pub const TINY_SEQ_LEN: usize = 10;

/// The snapshot gate of a live trainer set so that every snapshot passes
/// (its held-back scoring still runs): for tests about where snapshots go,
/// not whether a few iterations from random weights earned them.
pub const GATE_PASSES_ALL: [&str; 8] = [
    "--gate-window",
    "20",
    "--gate-tolerance",
    "1",
    "--gate-moved-in-tolerance",
    "1",
    "--gate-max-occupied",
    "1",
];

/// A filter on untrained weights with a step budget of `budget_ms` and
/// status lines every 0.2 s (the flags after the pipeline's).
pub fn untrained_filter_args(budget_ms: u32) -> Vec<String> {
    [
        "--untrained",
        "--budget-ms",
        &budget_ms.to_string(),
        "--status-interval",
        "0.2",
    ]
    .map(String::from)
    .to_vec()
}

/// A small, fast training setup for the real `trainer_process`: the
/// [`tiny_grid`], [`TINY_SEQ_LEN`]-step sequences, a snapshot every
/// `publish_every` iterations (0 = none) and progress lines every 50 ms.
pub fn tiny_trainer_args(publish_every: u64) -> Vec<String> {
    let mut args = tiny_grid_args();
    args.extend(
        [
            ("--seq-len", TINY_SEQ_LEN.to_string()),
            ("--publish-every", publish_every.to_string()),
            ("--status-interval", "0.05".to_string()),
        ]
        .into_iter()
        .flat_map(|(flag, value)| [flag.to_string(), value]),
    );
    args
}

/// Installs the counting allocator ([`allocations_during`] needs it) as the
/// test binary's global allocator: `assert_no_alloc`'s, in warn mode, which
/// counts allocator calls on a thread instead of aborting. Once per test
/// binary, at its top level.
#[macro_export]
macro_rules! count_allocations {
    () => {
        #[global_allocator]
        static COUNTING_ALLOCATOR: $crate::__AllocDisabler = $crate::__AllocDisabler;
    };
}
