//! What every multi-process integration test needs: the real binaries, a
//! pipeline of its own (unique instance and iceoryx2 prefix, so tests run in
//! parallel), children that die with the test, and no files left behind.
//!
//! Built on the launcher's own supervision ([`deeptrack::procs`]), so the
//! tests start processes exactly the way the launcher does, and on
//! [`test_support`] (pipelines, scratch directories, stderr lines), which
//! the crates' own tests share.

#![allow(dead_code)] // each test binary uses a different part

use std::sync::Arc;
use std::time::Duration;

use deeptrack::procs::Managed;
use test_support::LineLog;
#[allow(unused_imports)] // each test binary uses a different part
pub use test_support::{Pipeline, ScratchDir};

/// How to start a workspace binary built next to the test executable (see
/// [`deeptrack::procs::binary`]); panics with the command that builds it if
/// it is missing.
pub fn binary(name: &str) -> deeptrack::procs::Program {
    deeptrack::procs::binary(name).unwrap_or_else(|e| {
        panic!("{e:#}\n(for this test: cargo build --release -p {name}, then rerun it)")
    })
}

/// A running child whose stderr lines are kept; killed (SIGTERM, then
/// SIGKILL) when dropped.
pub struct Child {
    pub process: Managed,
    lines: LineLog,
}

impl Child {
    /// Starts the workspace binary `name` with `args`.
    pub fn spawn(name: &str, args: &[String]) -> Self {
        let lines = LineLog::default();
        let sink = {
            let lines = lines.clone();
            Arc::new(move |who: &str, line: &str| {
                eprintln!("[{who}] {line}");
                lines.push(line);
            })
        };
        let process =
            Managed::spawn(name, &binary(name), args, sink).unwrap_or_else(|e| panic!("{e:#}"));
        Self { process, lines }
    }

    /// Every stderr line so far.
    pub fn lines(&self) -> Vec<String> {
        self.lines.lines()
    }

    /// Waits until a stderr line contains `needle`; panics after `timeout`
    /// (a bound against hanging, not a synchronisation delay).
    pub fn wait_for_line(&self, needle: &str, timeout: Duration) -> String {
        self.lines.wait_for(needle, timeout)
    }

    /// [`Child::wait_for_line`] from the line at index `from` on; returns
    /// the line's index too, to wait for the next one after it.
    pub fn wait_for_line_from(
        &self,
        from: usize,
        needle: &str,
        timeout: Duration,
    ) -> (usize, String) {
        self.lines.wait_for_from(from, needle, timeout)
    }
}

/// Writes the deterministic untrained weights (`Params::init(grid, seed)`)
/// for `grid` to `path`: a real weight file whose outputs mean nothing.
pub fn write_untrained_weights(
    path: &std::path::Path,
    grid: &common::geometry::GridSpec,
    seed: u64,
) {
    let params = network::model::Params::init(grid, seed);
    let meta = network::weight_file::WeightFileMeta {
        iteration: 0,
        loss: 0.0,
        seed,
        positive_weight: 1.0,
        target_occupied: network::loss::TargetOccupied::Official,
        grid: *grid,
        note: "untrained (Params::init), written by a test".into(),
    };
    network::weight_file::save(path, &params, &meta).expect("the weights save");
}

/// The flags of a tiny, fast, endless training run in `pipeline` (the
/// [`test_support::tiny_trainer_args`] setup) publishing a snapshot every
/// `publish_every` iterations, then `extra`.
pub fn trainer_args(pipeline: &Pipeline, publish_every: u64, extra: &[&str]) -> Vec<String> {
    trainer_args_for(pipeline, &pipeline.ipc.instance, publish_every, extra)
}

/// [`trainer_args`] for `instance` on the pipeline's prefix ([`Pipeline::args_for`]).
pub fn trainer_args_for(
    pipeline: &Pipeline,
    instance: &str,
    publish_every: u64,
    extra: &[&str],
) -> Vec<String> {
    let mut args = pipeline.args_for(instance);
    args.extend(test_support::tiny_trainer_args(publish_every));
    args.extend(["--iterations".to_string(), "0".to_string()]);
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

/// The flags of a filter in `pipeline` on untrained weights, with a budget
/// no test scan misses and status lines every 0.2 s, then `extra`.
pub fn filter_args(pipeline: &Pipeline, extra: &[&str]) -> Vec<String> {
    filter_args_for(pipeline, &pipeline.ipc.instance, extra)
}

/// [`filter_args`] for `instance` on the pipeline's prefix ([`Pipeline::args_for`]).
pub fn filter_args_for(pipeline: &Pipeline, instance: &str, extra: &[&str]) -> Vec<String> {
    let mut args = pipeline.args_for(instance);
    args.extend(test_support::untrained_filter_args(1000));
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

/// A CARMEN log of a robot driving 0.1 m a scan down a static corridor
/// (walls 2 m to either side, an end wall at 12 m; a 180° front laser at
/// 1°), its pose on every line.
pub fn carmen_corridor(scans: usize) -> String {
    use std::fmt::Write as _;
    const BEAMS: usize = 180;
    let mut text = String::from("# written by tests/support\nPARAM robot_front_laser_max 8.0\n");
    for i in 0..scans {
        let x = i as f64 * 0.1;
        let _ = write!(text, "FLASER {BEAMS}");
        for b in 0..BEAMS {
            let bearing = (b as f64 - 90.0).to_radians();
            let (s, c) = bearing.sin_cos();
            let side = if s.abs() > 1e-9 {
                2.0 / s.abs()
            } else {
                f64::INFINITY
            };
            let ahead = if c > 1e-9 {
                (12.0 - x) / c
            } else {
                f64::INFINITY
            };
            let _ = write!(text, " {:.3}", side.min(ahead).min(8.0));
        }
        let t = i as f64 * 0.1;
        let _ = writeln!(text, " {x:.3} 0 0 {x:.3} 0 0 {t:.3} testhost {t:.3}");
    }
    text
}
