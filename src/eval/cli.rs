//! `deeptrack eval`: the command line around [`super::evaluate`].

use std::ops::Range;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use clap::Args;
use common::geometry::GridSpec;

use super::{EvalConfig, Protocol, evaluate, plot, report};
use crate::picture::write_file;
use crate::scenario::ScenarioArgs;
use crate::weights_source;

/// Flags of `deeptrack eval`.
#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    /// Weight file (safetensors) to evaluate [default: the shipped
    /// weights/default.safetensors]. The scenario runs on the grid the
    /// weights were trained for.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Held-out simulator seeds, one sequence each, as START..END (END
    /// excluded). Training uses seeds below 10000; START must be at least
    /// 1000000000.
    #[arg(long, default_value = "1000000000..1000000032", value_parser = parse_seeds)]
    pub seeds: Range<u64>,
    #[command(flatten)]
    pub run: RunArgs,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write a PNG of F1 against prediction horizon to this path.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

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

pub fn run(args: EvalArgs) -> Result<()> {
    let (params, source) = weights_source::load(args.weights.as_deref())?;
    // The scenario runs on the grid the weights were trained for.
    let config = args.run.config(args.seeds.clone(), source.meta.grid)?;
    let started = Instant::now();
    let report = evaluate(&config, &params)?;
    runtime::log_line!(
        "eval: {} sequences x {} steps in {:.1} s",
        report.sequences,
        config.steps,
        started.elapsed().as_secs_f64()
    );
    if args.json {
        runtime::out_line!("{}", report::to_json(&report, &config, &source))?;
    } else {
        runtime::log::write_stdout(format_args!(
            "{}",
            report::to_table(&report, &config, &source)
        ))?;
    }
    if let Some(path) = &args.plot {
        let title = format!(
            "F1 vs prediction horizon, {} held-out sequences ({})",
            report.sequences,
            source
                .path
                .as_ref()
                .and_then(|p| p.file_name())
                .map_or_else(
                    || "shipped default weights".to_string(),
                    |n| n.to_string_lossy().into_owned()
                )
        );
        let png = plot::horizon_plot_png(&report, &title)?;
        write_file(path, &png).with_context(|| "Unable to write the --plot file")?;
        runtime::log_line!("eval: plot written to {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        eval: EvalArgs,
    }

    #[test]
    fn the_default_seeds_are_the_held_out_default() {
        let cli = Cli::try_parse_from(["eval"]).unwrap();
        assert_eq!(cli.eval.seeds, super::super::DEFAULT_SEEDS);
        assert_eq!(
            cli.eval
                .run
                .config(cli.eval.seeds.clone(), Default::default())
                .unwrap(),
            EvalConfig::default()
        );
    }

    #[test]
    fn seed_ranges_parse_and_bad_ones_say_why() {
        assert_eq!(parse_seeds("5..9"), Ok(5..9));
        assert!(parse_seeds("9..5").unwrap_err().contains("ends before"));
        assert!(parse_seeds("5-9").unwrap_err().contains("START..END"));
        assert!(parse_seeds("a..9").unwrap_err().contains("not a seed"));
    }
}
