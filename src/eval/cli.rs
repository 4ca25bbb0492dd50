//! `deeptrack eval` and `deeptrack validate`: the commands around
//! [`super::evaluate`] and [`super::validate::validate`].

use std::ops::Range;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;

use super::run_args::{RunArgs, parse_seeds};
use super::validate::{self, ValidateArgs};
use super::{evaluate, plot, report};
use crate::picture::write_file;
use crate::weights_source;

/// Flags of `deeptrack eval`.
#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    /// Weights to evaluate: a built-in name or a safetensors file [default:
    /// the shipped weights/default.safetensors]. The scenario runs on the
    /// grid the weights were trained for.
    #[arg(long, value_name = "default|people-indoor|PATH")]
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
    #[command(flatten)]
    pub recorded: super::recorded::RecordedArgs,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let (params, source) = weights_source::load(args.weights.as_deref())?;
    if !args.recorded.recording.is_empty() {
        return super::recorded::run(&args.recorded, args.json, &params, &source);
    }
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
            source.short_name()
        );
        let png = plot::horizon_plot_png(&report, &title)?;
        write_file(path, &png).with_context(|| "Unable to write the --plot file")?;
        runtime::log_line!("eval: plot written to {}", path.display());
    }
    Ok(())
}

/// `deeptrack validate`: scores the checkpoints, prints the table or JSON
/// and writes the plot.
pub fn run_validate(args: ValidateArgs) -> Result<()> {
    let paths = validate::find(&args.checkpoints, args.every)?;
    if !args.recorded.recording.is_empty() {
        if args.plot.is_some() {
            bail!(
                "Unable to plot a validation on recordings since --plot draws the simulator's curves"
            );
        }
        let v = super::validate_recorded::validate(&args.recorded, &paths, &mut |line| {
            runtime::log_line!("{line}")
        })?;
        if args.json {
            runtime::out_line!("{}", serde_json::to_string(&v)?)?;
        } else {
            runtime::log::write_stdout(format_args!("{}", super::validate_recorded::to_table(&v)))?;
        }
        return Ok(());
    }
    let v = validate::validate(&args, &paths, &mut |line| runtime::log_line!("{line}"))?;
    if args.json {
        runtime::out_line!("{}", validate::to_json(&v))?;
    } else {
        runtime::log::write_stdout(format_args!("{}", validate::to_table(&v)))?;
    }
    if let Some(path) = &args.plot {
        let title = format!(
            "Validation of {}, {} sequences",
            validate::inputs_name(&args.checkpoints),
            v.sequences
        );
        let png = plot::validation_plot_png(&v, &title)?;
        write_file(path, &png).with_context(|| "Unable to write the --plot file")?;
        runtime::log_line!("validate: plot written to {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::EvalConfig;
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
