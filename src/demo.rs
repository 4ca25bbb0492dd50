//! `deeptrack demo`: the whole live pipeline as one command.
//!
//! Starts, as separate OS processes on a fresh instance (its own service
//! names and iceoryx2 prefix), `filter_process` pinned to core 0 on the
//! default weights, `trainer_process` learning from the live scan stream on
//! core 1 and publishing weight snapshots the filter swaps in, and
//! `sim_process` publishing scans. On a terminal it shows the live view
//! (observation | prediction | truth, see [`deeptrack::view`]) with the
//! children's log lines going to a file; otherwise (or with `--plain`) it
//! prints the children's status lines. On Ctrl-C or `--seconds` it stops them
//! all (SIGTERM, then SIGKILL) and removes the instance's shared-memory files.
//!
//! **A child that dies** is reported with its name, how it ended and its
//! last words, and the launcher then stops the others and exits non-zero:
//! a pipeline with a dead stage is not a pipeline, and restarting blindly
//! would hide the cause (a supervisor such as systemd can restart the whole
//! launcher if that is wanted).

use std::io::{IsTerminal, Write as _};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use common::ipc::{IpcConfig, remove_shm_files, shm_files};
use common::shutdown::Shutdown;
use deeptrack::procs::{LineSink, Managed, binary, describe_exit};
use deeptrack::stages;
use deeptrack::view::ViewArgs;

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
    /// Print the children's status lines even on a terminal (default: the
    /// live view there, the children's lines going to a log file).
    #[arg(long)]
    pub plain: bool,
}

/// One child, in the order they are started (and stopped in reverse).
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
    let prefix = format!("dt_demo_{pid}_");
    let ipc = IpcConfig {
        instance: args
            .instance
            .clone()
            .unwrap_or_else(|| format!("demo-{pid}")),
        prefix: Some(prefix.clone()),
    };
    let weights = args.weights.as_deref();
    let mut stages = vec![Stage {
        name: "filter_process",
        args: stages::filter_args(&ipc, weights, &[]),
        ready: Some(stages::FILTER_READY),
    }];
    if !args.no_trainer {
        stages.push(Stage {
            name: "trainer_process",
            args: stages::live_trainer_args(&ipc, weights)
                .context("Unable to set up the live trainer")?,
            ready: None,
        });
    }
    stages.push(Stage {
        name: "sim_process",
        args: stages::sim_args(&ipc, args.rate_hz, args.seed, 0),
        ready: None,
    });

    let view = !args.plain && std::io::stdout().is_terminal();
    let log_path = std::env::temp_dir().join(format!("deeptrack-demo-{pid}.log"));
    let sink: LineSink = if view {
        let file = std::fs::File::create(&log_path)
            .with_context(|| format!("Unable to create the log file {}", log_path.display()))?;
        let file = Mutex::new(file);
        Arc::new(move |who: &str, line: &str| {
            let _ = writeln!(
                file.lock().expect("no panics while holding"),
                "[{who}] {line}"
            );
        })
    } else {
        Arc::new(|who: &str, line: &str| common::log_line!("[{who}] {line}"))
    };
    common::log_line!(
        "deeptrack demo: instance {}; watch it with `deeptrack view --instance {} --iox2-prefix {prefix}`",
        ipc.instance,
        ipc.instance
    );
    let mut running: Vec<Managed> = Vec::new();
    let deadline = args
        .seconds
        .map(|s| Instant::now() + Duration::from_secs_f64(s));
    let mut started = start(&stages, &sink, &mut running, &shutdown);
    if started.is_ok() {
        let mut keep_going = || check(&mut running, &shutdown, deadline);
        started = if view {
            deeptrack::view::watch(&ViewArgs::for_pipeline(&ipc), &mut keep_going)
        } else {
            loop {
                match keep_going() {
                    Ok(true) => std::thread::sleep(Duration::from_millis(50)),
                    Ok(false) => break Ok(()),
                    Err(e) => break Err(e),
                }
            }
        };
    }
    // Stop in reverse order: the publisher first, so nobody waits for data.
    for child in running.iter_mut().rev() {
        match child.stop(Duration::from_secs(5)) {
            Ok(status) => {
                common::log_line!("deeptrack demo: {} {}", child.name, describe_exit(status))
            }
            Err(e) => common::log_line!("deeptrack demo: {}", common::report::one_line(&*e)),
        }
        let summary = child.stdout();
        if !summary.trim().is_empty() {
            common::log_line!("deeptrack demo: {} summary: {}", child.name, summary.trim());
        }
    }
    drop(running);
    if view {
        common::log_line!(
            "deeptrack demo: the children's log is {}",
            log_path.display()
        );
    }
    let removed = remove_shm_files(&prefix).context("Unable to clean /dev/shm")?;
    let left = shm_files(&prefix).context("Unable to list /dev/shm")?;
    anyhow::ensure!(
        left.is_empty(),
        "Unable to remove the demo's shared memory: {left:?} remain"
    );
    common::log_line!("deeptrack demo: stopped; removed {removed} shared-memory files of {prefix}");
    started
}

/// Starts the stages in order, each after the previous one is ready.
fn start(
    stages: &[Stage],
    sink: &LineSink,
    running: &mut Vec<Managed>,
    shutdown: &Shutdown,
) -> Result<()> {
    for stage in stages {
        let program = binary(stage.name)?;
        let child = Managed::spawn_with_ready(
            stage.name,
            &program,
            &stage.args,
            Arc::clone(sink),
            stage.ready,
        )?;
        common::log_line!(
            "deeptrack demo: started {} (pid {})",
            stage.name,
            child.pid()
        );
        running.push(child);
        if stage.ready.is_some() {
            let child = running.last_mut().expect("just pushed");
            let deadline = Instant::now() + Duration::from_secs(30);
            while !child.wait_ready(Duration::from_millis(100))? {
                if shutdown.requested() {
                    return Ok(());
                }
                anyhow::ensure!(
                    Instant::now() < deadline,
                    "Unable to start {} since it was not ready within 30 s",
                    stage.name
                );
            }
        }
    }
    Ok(())
}

/// One look at the pipeline: `Ok(false)` on a stop request or the time
/// limit, an error naming the child if one died.
fn check(running: &mut [Managed], shutdown: &Shutdown, deadline: Option<Instant>) -> Result<bool> {
    if shutdown.requested() || deadline.is_some_and(|d| Instant::now() >= d) {
        return Ok(false);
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
    Ok(true)
}
