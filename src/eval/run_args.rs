//! The flags `eval` and `validate` share: how each sequence is run and
//! scored, and seed ranges. Apart from both commands' modules so that
//! neither imports the other.

use std::ops::Range;

use anyhow::{Result, anyhow};
use clap::Args;
use common::geometry::GridSpec;

use super::{EvalConfig, Protocol};
use crate::scenario::ScenarioArgs;

/// How each sequence is run and scored: the flags `eval` and `validate`
/// share (their seeds differ: held-out test seeds vs validation seeds).
#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    /// Simulator steps per sequence.
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
    /// Steps at the start of each sequence that are run but not scored.
    #[arg(long, default_value_t = 20)]
    pub warmup: usize,
    /// Longest prediction horizon scored, steps.
    #[arg(long, default_value_t = 10)]
    pub horizon: usize,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Threads to spread the sequences over (the result does not depend on it).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
}

impl RunArgs {
    /// The evaluation of `seeds` on the grid of the loaded weights.
    pub fn config(&self, seeds: Range<u64>, grid: GridSpec) -> Result<EvalConfig> {
        Ok(EvalConfig {
            sim: self
                .scenario
                .sim_config(grid)
                .map_err(|e| anyhow!("Unable to set up the scenario since {e}"))?,
            seeds,
            steps: self.steps,
            protocol: Protocol {
                warmup: self.warmup,
                schedule: self.scenario.schedule()?,
                horizon: self.horizon,
            },
            jobs: self.jobs,
        })
    }
}

/// `START..END` with `START <= END`.
pub fn parse_seeds(s: &str) -> Result<Range<u64>, String> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| format!("{s:?} is not of the form START..END"))?;
    let parse = |x: &str| {
        x.trim()
            .parse::<u64>()
            .map_err(|e| format!("{x:?} is not a seed: {e}"))
    };
    let (start, end) = (parse(a)?, parse(b)?);
    if start > end {
        return Err(format!("{s:?} ends before it starts"));
    }
    Ok(start..end)
}
