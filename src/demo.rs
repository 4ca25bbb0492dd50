//! `deeptrack demo`: the whole live pipeline as one command.
//!
//! Starts, as separate OS processes on a fresh instance (its own service
//! names and iceoryx2 prefix), `filter_process` pinned to core 0 on the
//! default weights, `trainer_process` learning from the live scan stream on
//! core 1 and publishing weight snapshots the filter swaps in, and
//! `sim_process` publishing scans. Shows the children's status lines until
//! Ctrl-C or `--seconds`, then stops them all (SIGTERM, then SIGKILL) and
//! removes the instance's shared-memory files.
//!
//! **A child that dies** is reported with its name, how it ended and its
//! last words, and the launcher then stops the others and exits non-zero:
//! a pipeline with a dead stage is not a pipeline, and restarting blindly
//! would hide the cause (a supervisor such as systemd can restart the whole
//! launcher if that is wanted).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use common::ipc::{remove_shm_files, shm_files};
use common::shutdown::Shutdown;
use deeptrack::procs::{LineSink, Managed, binary, describe_exit};

#[derive(Debug, Parser)]
pub struct DemoArgs {
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Scanner rate, Hz.
    #[arg(long, default_value_t = 10.0)]
    pub rate_hz: f64,
    /// Weight file for the filter and the trainer's starting point
    /// (default: the shipped default weights).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Don't start the live trainer.
    #[arg(long)]
    pub no_trainer: bool,
    /// Simulator seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Instance name (default: a fresh `demo-<pid>`).
    #[arg(long)]
    pub instance: Option<String>,
}

/// The children, in the order they are started (and stopped in reverse).
struct Stage {
    name: &'static str,
    args: Vec<String>,
    /// A stderr line that says the stage is ready for the next one.
    ready: Option<&'static str>,
}

pub fn run(args: DemoArgs) -> Result<()> {
    anyhow::ensure!(
        args.rate_hz.is_finite() && args.rate_hz > 0.0,
        "Unable to run the demo at --rate-hz {} since it must be a positive number",
        args.rate_hz
    );
    if let Some(s) = args.seconds {
        anyhow::ensure!(
            s.is_finite() && s > 0.0,
            "Unable to run the demo for --seconds {s} since it must be a positive number"
        );
    }
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    let pid = std::process::id();
    let instance = args
        .instance
        .clone()
        .unwrap_or_else(|| format!("demo-{pid}"));
    let prefix = format!("dt_demo_{pid}_");
    let pipeline = vec![
        "--instance".to_string(),
        instance.clone(),
        "--iox2-prefix".into(),
        prefix.clone(),
    ];
    let weights: Vec<String> = args
        .weights
        .iter()
        .flat_map(|w| ["--weights".to_string(), w.display().to_string()])
        .collect();
    let multi_core = common::rt::core_count() >= 2;

    let mut stages = vec![Stage {
        name: "filter_process",
        args: [
            pipeline.clone(),
            weights.clone(),
            vec!["--core".into(), "0".into()],
        ]
        .concat(),
        ready: Some("filter: ready"),
    }];
    if !args.no_trainer {
        let mut trainer = [
            pipeline.clone(),
            [
                "--source",
                "live",
                "--publish-every",
                "20",
                "--batch",
                "1",
                "--seq-len",
                "40",
                "--status-interval",
                "5",
            ]
            .map(String::from)
            .to_vec(),
        ]
        .concat();
        // The live trainer fine-tunes the filter's own weights, so its
        // snapshots improve on what the filter runs rather than replace it
        // with an untrained network.
        let init = args
            .weights
            .as_ref()
            .map_or("default".to_string(), |w| w.display().to_string());
        trainer.extend(["--init-weights".into(), init]);
        if multi_core {
            trainer.extend(["--core".into(), "1".into()]);
        }
        stages.push(Stage {
            name: "trainer_process",
            args: trainer,
            ready: None,
        });
    }
    stages.push(Stage {
        name: "sim_process",
        args: [
            pipeline.clone(),
            vec![
                "--rate-hz".into(),
                args.rate_hz.to_string(),
                "--seed".into(),
                args.seed.to_string(),
            ],
        ]
        .concat(),
        ready: None,
    });

    eprintln!(
        "deeptrack demo: instance {instance}; watch it with `deeptrack topic hz occupancy --instance {instance} --iox2-prefix {prefix}`"
    );
    let sink: LineSink = Arc::new(|who: &str, line: &str| eprintln!("[{who}] {line}"));
    let mut running: Vec<Managed> = Vec::new();
    let outcome = supervise(&stages, &sink, &mut running, &shutdown, args.seconds);
    // Stop in reverse order: the publisher first, so nobody waits for data.
    for child in running.iter_mut().rev() {
        match child.stop(Duration::from_secs(5)) {
            Ok(status) => eprintln!("deeptrack demo: {} {}", child.name, describe_exit(status)),
            Err(e) => eprintln!("deeptrack demo: {e:#}"),
        }
    }
    drop(running);
    let removed = remove_shm_files(&prefix).context("Unable to clean /dev/shm")?;
    let left = shm_files(&prefix).context("Unable to list /dev/shm")?;
    anyhow::ensure!(
        left.is_empty(),
        "Unable to remove the demo's shared memory: {left:?} remain"
    );
    eprintln!("deeptrack demo: stopped; removed {removed} shared-memory files of {prefix}");
    outcome
}

/// Starts the stages and watches them until a stop request, the time limit
/// or a child's death.
fn supervise(
    stages: &[Stage],
    sink: &LineSink,
    running: &mut Vec<Managed>,
    shutdown: &Shutdown,
    seconds: Option<f64>,
) -> Result<()> {
    for stage in stages {
        let path = binary(stage.name)?;
        let child = Managed::spawn(stage.name, &path, &stage.args, Arc::clone(sink))?;
        running.push(child);
        if let Some(needle) = stage.ready {
            let child = running.last_mut().expect("just pushed");
            let deadline = Instant::now() + Duration::from_secs(30);
            while !child.last_line().contains(needle) {
                if let Some(status) = child.try_exit()? {
                    bail!(
                        "{} {} before it was ready: {}",
                        stage.name,
                        describe_exit(status),
                        child.last_line()
                    );
                }
                if shutdown.requested() {
                    return Ok(());
                }
                anyhow::ensure!(
                    Instant::now() < deadline,
                    "Unable to start {} since it was not ready within 30 s",
                    stage.name
                );
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    let deadline = seconds.map(|s| Instant::now() + Duration::from_secs_f64(s));
    loop {
        if shutdown.requested() || deadline.is_some_and(|d| Instant::now() >= d) {
            return Ok(());
        }
        for child in running.iter_mut() {
            if let Some(status) = child.try_exit()? {
                bail!(
                    "{} (pid {}) {}; its last line was: {}",
                    child.name,
                    child.pid(),
                    describe_exit(status),
                    child.last_line()
                );
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
