//! The `deeptrack loadtest` command line: rows over rates × trainer on/off,
//! a table or `--json`, and `--plot`.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Args;
use common::ipc::{IpcConfig, remove_shm_files};
use common::summary::{LoadtestReport, sorted_keys_json};
use filter_process::cli::WaitMode;

use super::{Row, RowConfig, run_row};
use crate::picture::write_file;
use crate::procs::LineSink;

/// One scan rate of the load test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rate {
    Hz(f64),
    /// As fast as the pipeline goes.
    Max,
}

impl std::str::FromStr for Rate {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "max" {
            return Ok(Rate::Max);
        }
        match s.parse::<f64>() {
            Ok(hz) if hz.is_finite() && hz > 0.0 => Ok(Rate::Hz(hz)),
            _ => Err(format!(
                "{s:?} is not a rate: give a positive number of Hz or `max`"
            )),
        }
    }
}

common::named_values! {
    /// Which trainer settings to run each rate with.
    pub enum TrainerRows {
        /// Each rate with the trainer loading the other core, then without.
        Both => "both",
        On => "on",
        Off => "off",
    }
}

/// Flags of `deeptrack loadtest`.
#[derive(Debug, Clone, Args)]
pub struct LoadtestArgs {
    /// Scan rates, Hz, comma-separated; `max` = as fast as possible.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "10,50,100,200,500,1000,2000,max"
    )]
    pub rates: Vec<Rate>,
    /// Scans per row (fewer at low rates, see --max-seconds).
    #[arg(long, default_value_t = 2000)]
    pub steps: u64,
    /// Longest a row's publishing may take: a row publishes
    /// min(--steps, rate × this) scans (at least 100).
    #[arg(long, default_value_t = 15.0)]
    pub max_seconds: f64,
    /// Rows with the live trainer on core 1, without, or both.
    #[arg(long, value_enum, default_value_t = TrainerRows::Both)]
    pub trainer: TrainerRows,
    /// How the filter waits for scans.
    #[arg(long, value_enum, default_value_t = WaitMode::Block)]
    pub wait: WaitMode,
    /// SCHED_FIFO priority of the filter's step thread (0 = normal
    /// scheduling), as `filter_process --fifo-priority`.
    #[arg(long, default_value_t = 50)]
    pub fifo_priority: i32,
    /// The filter's deadline after a scan's stamp, ms (default: the scan
    /// period, capped at the paper's 10 ms per pass).
    #[arg(long)]
    pub budget_ms: Option<f64>,
    /// Filter weights: a built-in name or a safetensors file (default: the
    /// shipped ones).
    #[arg(long, value_name = "default|people-indoor|PATH")]
    pub weights: Option<PathBuf>,
    /// Print one JSON object `{"rows": […]}` instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write a PNG of the end-to-end percentiles against rate here.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Show the children's log lines.
    #[arg(long)]
    pub verbose: bool,
    /// Also record every topic of each row with `deeptrack record`, into
    /// DIR/row-N.mcap (what recording costs the filter).
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
}

/// The paper's per-pass time, the budget when the scan period is longer.
const PAPER_BUDGET_MS: f64 = 10.0;

impl LoadtestArgs {
    fn validate(&self) -> Result<()> {
        anyhow::ensure!(
            self.steps >= 2,
            "Unable to load-test with --steps {} since a row needs at least 2",
            self.steps
        );
        anyhow::ensure!(
            self.max_seconds.is_finite() && self.max_seconds > 0.0,
            "Unable to load-test with --max-seconds {} since it must be a positive number",
            self.max_seconds
        );
        if let Some(b) = self.budget_ms {
            anyhow::ensure!(
                b.is_finite() && b > 0.0,
                "Unable to load-test with --budget-ms {b} since it must be a positive number"
            );
        }
        Ok(())
    }

    /// Scans a row at `rate` publishes.
    fn steps_at(&self, rate: Rate) -> u64 {
        match rate {
            Rate::Max => self.steps,
            Rate::Hz(hz) => self
                .steps
                .min(((hz * self.max_seconds).ceil() as u64).max(100)),
        }
    }

    fn budget_at(&self, rate: Rate) -> f64 {
        self.budget_ms.unwrap_or(match rate {
            Rate::Hz(hz) => (1e3 / hz).min(PAPER_BUDGET_MS),
            Rate::Max => PAPER_BUDGET_MS,
        })
    }
}

pub fn run(args: LoadtestArgs) -> Result<()> {
    args.validate()?;
    let log: LineSink = if args.verbose {
        Arc::new(|who: &str, line: &str| runtime::log_line!("[{who}] {line}"))
    } else {
        Arc::new(|_: &str, _: &str| {})
    };
    let trainer_settings: &[bool] = match args.trainer {
        TrainerRows::Both => &[true, false],
        TrainerRows::On => &[true],
        TrainerRows::Off => &[false],
    };
    let pid = std::process::id();
    let mut rows = Vec::new();
    for (n, (&trainer, &rate)) in trainer_settings
        .iter()
        .flat_map(|t| args.rates.iter().map(move |r| (t, r)))
        .enumerate()
    {
        let prefix = format!("dt_loadtest_{pid}_{n}_");
        let cfg = RowConfig {
            ipc: IpcConfig {
                instance: format!("loadtest-{pid}-{n}"),
                prefix: Some(prefix.clone()),
            },
            rate_hz: match rate {
                Rate::Hz(hz) => Some(hz),
                Rate::Max => None,
            },
            steps: args.steps_at(rate),
            trainer,
            wait: args.wait,
            budget_ms: args.budget_at(rate),
            fifo_priority: args.fifo_priority,
            weights: args.weights.clone(),
            seed: 1,
            record: args
                .record
                .as_ref()
                .map(|dir| dir.join(format!("row-{}.mcap", n + 1))),
            log: Arc::clone(&log),
        };
        runtime::log_line!(
            "loadtest: row {}: {} Hz, trainer {}, {} scans, budget {} ms",
            n + 1,
            cfg.rate_hz.map_or("max".into(), |r| r.to_string()),
            if trainer { "on" } else { "off" },
            cfg.steps,
            cfg.budget_ms
        );
        let row = run_row(&cfg);
        remove_shm_files(&prefix).context("Unable to clean /dev/shm after a row")?;
        let row = row.with_context(|| format!("Unable to run load-test row {}", n + 1))?;
        if !args.json {
            runtime::log_line!("{}", table_line(&row));
        }
        rows.push(row);
    }
    if args.json {
        let report = LoadtestReport {
            rows: rows.iter().map(Row::record).collect(),
        };
        runtime::out_line!("{}", sorted_keys_json(&report)?)?;
    } else {
        runtime::out_line!("{}", table(&rows))?;
    }
    if let Some(path) = &args.plot {
        let budget_us = args.budget_at(Rate::Max) * 1e3;
        let png = super::plot::latency_plot_png(&rows, budget_us)?;
        write_file(path, &png).context("Unable to write the --plot file")?;
        runtime::log_line!("loadtest: plot written to {}", path.display());
    }
    Ok(())
}

const HEADER: &str = "  rate  trainer wait  achieved | step us p50   p99  p99.9    max | e2e us p50   p99  p99.9    max | misses gaps dropped | cpu%  rss MB (start..end)";

/// One row of the table; an invalid row ([`Row::invalid_reasons`]) keeps
/// its rate columns and says why in place of figures that would read as
/// the pipeline's.
fn table_line(r: &Row) -> String {
    let reasons = r.invalid_reasons();
    if !reasons.is_empty() {
        return format!(
            "{:>6} {:>7} {:<5} {:>8.1} | INVALID, the machine could not keep the rate: {}",
            r.rate_hz.map_or("max".into(), |x| format!("{x}")),
            if r.trainer { "on" } else { "off" },
            r.wait.name(),
            r.achieved_hz,
            reasons.join("; ")
        );
    }
    format!(
        "{:>6} {:>7} {:<5} {:>8.1} | {:>10.0} {:>5.0} {:>6.0} {:>6.0} | {:>10.0} {:>5.0} {:>6.0} {:>6.0} | {:>6} {:>4} {:>7} | {:>4.0} {:>5.1} ({:.1}..{:.1})",
        r.rate_hz.map_or("max".into(), |x| format!("{x}")),
        if r.trainer { "on" } else { "off" },
        r.wait.name(),
        r.achieved_hz,
        r.step_us.p50,
        r.step_us.p99,
        r.step_us.p999,
        r.step_us.max,
        r.e2e_us.p50,
        r.e2e_us.p99,
        r.e2e_us.p999,
        r.e2e_us.max,
        r.misses,
        r.gaps,
        r.dropped,
        r.filter_cpu_percent,
        r.filter_rss_kb as f64 / 1024.0,
        r.filter_rss_start_kb as f64 / 1024.0,
        r.filter_rss_end_kb as f64 / 1024.0,
    )
}

/// The readable table of all rows.
pub fn table(rows: &[Row]) -> String {
    std::iter::once(HEADER.to_string())
        .chain(rows.iter().map(table_line))
        .collect::<Vec<_>>()
        .join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: LoadtestArgs,
    }

    fn parse(argv: &[&str]) -> Result<LoadtestArgs, clap::Error> {
        Cli::try_parse_from(std::iter::once("loadtest").chain(argv.iter().copied())).map(|c| c.args)
    }

    #[test]
    fn rates_parse_with_max_and_reject_nonsense() {
        let a = parse(&["--rates", "10,100,max"]).unwrap();
        assert_eq!(a.rates, vec![Rate::Hz(10.0), Rate::Hz(100.0), Rate::Max]);
        for bad in ["0", "-5", "fast", "nan"] {
            let Err(e) = parse(&[&format!("--rates={bad}")]) else {
                panic!("--rates={bad} was accepted");
            };
            let e = e.to_string();
            assert!(e.contains("is not a rate"), "{bad}: {e}");
        }
    }

    #[test]
    fn rows_are_capped_in_time_and_budgets_follow_the_period() {
        let a = parse(&["--steps", "3000", "--max-seconds", "10"]).unwrap();
        assert_eq!(a.steps_at(Rate::Hz(10.0)), 100);
        assert_eq!(a.steps_at(Rate::Hz(100.0)), 1000);
        assert_eq!(a.steps_at(Rate::Hz(1000.0)), 3000);
        assert_eq!(a.steps_at(Rate::Max), 3000);
        assert_eq!(a.budget_at(Rate::Hz(10.0)), 10.0);
        assert_eq!(a.budget_at(Rate::Hz(1000.0)), 1.0);
        let fixed = parse(&["--budget-ms", "5"]).unwrap();
        assert_eq!(fixed.budget_at(Rate::Hz(1000.0)), 5.0);
        assert!(parse(&["--steps", "1"]).unwrap().validate().is_err());
        assert!(parse(&["--budget-ms=-1"]).unwrap().validate().is_err());
    }
}
