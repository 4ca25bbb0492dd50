//! `deeptrack demo`: the whole live pipeline as one command.
//!
//! Starts, as separate OS processes on a fresh instance (its own service
//! names and iceoryx2 prefix), `filter_process` pinned to core 0 on the
//! default weights, `trainer_process` learning from the live scan stream on
//! core 1 and publishing weight snapshots the filter swaps in, and
//! `sim_process` publishing scans. On a terminal it shows the live view
//! (observation | prediction | truth, see [`crate::view`]) with the
//! children's log lines (and the launcher's own) going to a file; otherwise
//! (or with `--plain`) it prints them, and the view's status line (with the
//! live occluded-cell F1) on stdout every `--status-interval`. The instance is
//! registered by name ([`common::instances`]) so that `deeptrack view
//! --instance NAME`, `topic list --instance NAME` and `deeptrack list` find
//! it from another terminal, and a second demo on a running instance is
//! refused, naming the process that runs it. `--world people-indoor` runs the
//! simulator's rooms-and-people world instead of the paper's, at its own
//! scan rate, on the built-in people-indoor weights and their 80x80 grid
//! (the filter, the trainer and the simulator all on the weights' grid). On Ctrl-C or `--seconds` it stops
//! them all (SIGTERM, then SIGKILL) and removes the instance's shared-memory
//! files and the trainer's checkpoints.
//!
//! **The launcher keeps the pipeline answering** ([`crate::supervise`]):
//! a perception process is only as good as its answers, so the filter is
//! watched on them — scans arriving with no answer for `--answer-timeout`
//! means it is frozen, and it is killed and restarted. Any child that ends
//! is restarted with a doubling backoff (`--restart-backoff`), reported with
//! its name, how it ended and its last line. The trainer is optional: while
//! it is down the filter runs on its last weights, and a restarted trainer
//! resumes its fine-tune from its own checkpoints (in a per-demo directory),
//! so its snapshot versions keep increasing. The launcher exits non-zero
//! only when it gives up on the filter or the scanner (`--max-restarts` in a
//! row), naming it and why. Every child gets a parent-death signal
//! ([`crate::procs`]), so even `kill -9` of the launcher leaves no
//! orphans.

use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::procs::{LineSink, binary};
use crate::stages;
use crate::supervise::{RestartPolicy, RoleSpec, Say, Supervisor};
use crate::view::ViewArgs;
use anyhow::{Context, Result};
use clap::Parser;
use common::geometry::GridSpec;
use common::ipc::{IpcConfig, remove_shm_files, shm_files};
use network::weight_file::BuiltIn;
use runtime::shutdown::Shutdown;
use simulator::SimConfig;
use simulator::cli::WorldPreset;

use crate::weights_source;

#[derive(Debug, Parser)]
pub struct DemoArgs {
    #[command(flatten)]
    pub config: common::config::ConfigArgs,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long, allow_negative_numbers = true)]
    pub seconds: Option<f64>,
    /// The simulated world: `paper` (the paper's scenario) or
    /// `people-indoor` (rooms, boxes and people seen by the legtracker
    /// scanner, on its 80x80 grid of 0.2 m cells).
    #[arg(long, value_enum, default_value_t = WorldPreset::Paper)]
    pub world: WorldPreset,
    /// Scanner rate, Hz [default: the world's: 10 for paper, 7.5 (its scan
    /// rate) for people-indoor].
    #[arg(long, allow_negative_numbers = true)]
    pub rate_hz: Option<f64>,
    /// Weights for the filter and the trainer's starting point: a built-in
    /// name or a safetensors file, on whose grid the whole pipeline runs
    /// [default: the world's: default for paper, people-indoor for
    /// people-indoor].
    #[arg(long, value_name = "default|people-indoor|PATH")]
    pub weights: Option<PathBuf>,
    /// Don't start the live trainer.
    #[arg(long)]
    pub no_trainer: bool,
    /// Simulator seed.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    pub seed: u64,
    /// Instance name (default: a fresh `demo-<pid>`): other terminals find
    /// the demo by it (`deeptrack view --instance NAME`); refused while
    /// another demo runs it.
    #[arg(long)]
    pub instance: Option<String>,
    /// Print the children's status lines even on a terminal (default: the
    /// live view there, the children's lines going to a log file).
    #[arg(long)]
    pub plain: bool,
    /// Seconds scans may go unanswered before the filter counts as frozen
    /// and is killed and restarted.
    #[arg(long, allow_negative_numbers = true, default_value_t = 2.0)]
    pub answer_timeout: f64,
    /// Restarts of one child in a row (without a stable 30 s between) after
    /// which it is given up: the demo then fails for the filter or the
    /// scanner and runs on without the trainer.
    #[arg(long, allow_negative_numbers = true, default_value_t = 5)]
    pub max_restarts: u32,
    /// Seconds before the first restart of a child; each further restart in
    /// a row waits twice as long, at most 10 s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.5)]
    pub restart_backoff: f64,
    /// Seconds between the launcher's own status lines (answers per scan,
    /// restarts, and each role's health from the `status` topic).
    // `--status-every`: the old spelling, still accepted (hidden).
    #[arg(long, alias = "status-every", default_value_t = 10.0)]
    pub status_interval: f64,
}

/// The built-in weights a world runs on unless `--weights` is given
/// (`None`: the shipped default weights, which the filter runs without
/// `--weights`).
fn world_weights(world: WorldPreset) -> Option<PathBuf> {
    match world {
        WorldPreset::Paper => None,
        WorldPreset::PeopleIndoor => Some(PathBuf::from(BuiltIn::PEOPLE_INDOOR.name)),
    }
}

/// The grid the simulator runs. The paper's world runs as it always has:
/// on the simulator's default grid, the weights left to the filter to load
/// (and to refuse, which the supervisor reports). The people-indoor world
/// runs the weights' grid (the filter runs it without grid flags; the
/// simulator and the trainer get it as flags), refused up front, naming the
/// weights, when the world cannot be simulated on it.
fn pipeline_grid(world: WorldPreset, weights: Option<&Path>) -> Result<GridSpec> {
    if world == WorldPreset::Paper {
        return Ok(GridSpec::default());
    }
    let (_, source) = weights_source::load(weights)?;
    let grid = source.meta.grid;
    SimConfig::people_indoor(grid).validate().with_context(|| {
        format!(
            "Unable to run the demo in --world people-indoor on the {}x{} grid of {} m cells of {}: \
             pass --weights people-indoor or weights trained on its grid",
            grid.width,
            grid.height,
            grid.resolution,
            source.name()
        )
    })?;
    Ok(grid)
}

pub fn run(args: DemoArgs) -> Result<()> {
    let rate_hz = args
        .rate_hz
        .unwrap_or_else(|| stages::world_rate_hz(args.world));
    for (flag, value) in [
        ("--rate-hz", rate_hz),
        ("--answer-timeout", args.answer_timeout),
        ("--restart-backoff", args.restart_backoff),
        ("--status-interval", args.status_interval),
    ]
    .into_iter()
    .chain(args.seconds.map(|s| ("--seconds", s)))
    {
        anyhow::ensure!(
            value.is_finite() && value > 0.0,
            "Unable to run the demo with {flag} {value} since it must be a positive number"
        );
    }
    let shutdown = Shutdown::install().context("Unable to install the signal handlers")?;
    let pid = std::process::id();
    let removed = remove_leftovers_of_dead_demos(Path::new("/dev/shm"), &std::env::temp_dir())
        + common::instances::remove_dead();
    if removed > 0 {
        runtime::log_line!(
            "deeptrack demo: removed {removed} files and directories left by demos that were killed"
        );
    }
    let prefix = demo_prefix(pid);
    let ipc = IpcConfig {
        instance: args
            .instance
            .clone()
            .unwrap_or_else(|| format!("demo-{pid}")),
        prefix: Some(prefix.clone()),
    };
    // Registered before anything starts: refused while another launcher
    // runs the instance; found by its name from other terminals until the
    // claim drops at the end of `run`.
    let _claim = common::instances::claim(&ipc.instance, &prefix)?;
    let weights = args.weights.clone().or_else(|| world_weights(args.world));
    let weights = weights.as_deref();
    let grid = pipeline_grid(args.world, weights)?;
    let checkpoints = std::env::temp_dir().join(checkpoint_dir_name(pid));
    let mut roles = vec![RoleSpec {
        name: "filter_process",
        program: binary("filter_process")?,
        args: stages::filter_args(&ipc, weights, &[]),
        ready: Some(stages::FILTER_READY),
        optional: false,
        answers: true,
    }];
    if !args.no_trainer {
        // The only failure is the weights', which the error names: they are
        // the whole pipeline's, not the trainer's.
        let mut trainer = stages::live_trainer_args(&ipc, weights)?;
        trainer.extend(stages::resumable_trainer_args(&checkpoints));
        roles.push(RoleSpec {
            name: "trainer_process",
            program: binary("trainer_process")?,
            args: trainer,
            ready: None,
            optional: true,
            answers: false,
        });
    }
    roles.push(RoleSpec {
        name: "sim_process",
        program: binary("sim_process")?,
        args: stages::world_sim_args(&ipc, args.world, &grid, rate_hz, args.seed, 0),
        ready: None,
        optional: false,
        answers: false,
    });
    // The deployment file reaches every role; the flags the demo gives
    // them still win over it.
    if let Some(file) = &args.config.config {
        for role in &mut roles {
            let config = ["--config".to_string(), file.display().to_string()];
            role.args.splice(0..0, config);
        }
    }
    let policy = RestartPolicy {
        max_restarts: args.max_restarts,
        first_backoff: Duration::from_secs_f64(args.restart_backoff),
        max_backoff: Duration::from_secs(10),
        stable_after: Duration::from_secs(30),
        start_timeout: Duration::from_secs(30),
    };

    let view = !args.plain && std::io::stdout().is_terminal();
    let log_path = std::env::temp_dir().join(format!("deeptrack-demo-{pid}.log"));
    let (sink, say): (LineSink, Say) = if view {
        let file = std::fs::File::create(&log_path)
            .with_context(|| format!("Unable to create the log file {}", log_path.display()))?;
        let file = Arc::new(Mutex::new(file));
        let write = move |line: std::fmt::Arguments| {
            let _ = writeln!(file.lock().expect("no panics while holding"), "{line}");
        };
        let write = Arc::new(write);
        let say_write = Arc::clone(&write);
        (
            Arc::new(move |who: &str, line: &str| write(format_args!("[{who}] {line}"))),
            Arc::new(move |line: &str| say_write(format_args!("deeptrack demo: {line}"))),
        )
    } else {
        (
            Arc::new(|who: &str, line: &str| runtime::log_line!("[{who}] {line}")),
            Arc::new(|line: &str| runtime::log_line!("deeptrack demo: {line}")),
        )
    };
    let found_as = found_as(&ipc.instance);
    runtime::log_line!("deeptrack demo: {found_as}");
    let deadline = args
        .seconds
        .map(|s| Instant::now() + Duration::from_secs_f64(s));
    let answer_timeout = Duration::from_secs_f64(args.answer_timeout);
    let result = Supervisor::new(
        &ipc,
        roles,
        policy,
        answer_timeout,
        sink,
        say,
        Duration::from_secs_f64(args.status_interval),
    )
    .and_then(|mut supervisor| {
        let mut keep_going = || {
            if shutdown.requested() || deadline.is_some_and(|d| Instant::now() >= d) {
                return Ok(false);
            }
            supervisor.tick(Instant::now()).map(|()| true)
        };
        let mut watch = ViewArgs::for_pipeline(&ipc);
        watch.plain = !view;
        watch.status_interval = args.status_interval;
        watch.header = format!("deeptrack demo: {found_as}");
        let watched = crate::view::watch(&watch, &mut keep_going);
        supervisor.stop();
        watched
    });
    if view {
        runtime::log_line!(
            "deeptrack demo: the children's log is {}",
            log_path.display()
        );
    }
    if let Err(e) = std::fs::remove_dir_all(&checkpoints)
        && e.kind() != std::io::ErrorKind::NotFound
    {
        runtime::log_line!(
            "deeptrack demo: keeping the trainer's checkpoints {} since they could not be removed: {e}",
            checkpoints.display()
        );
    }
    let removed = remove_shm_files(&prefix).context("Unable to clean /dev/shm")?;
    let left = shm_files(&prefix).context("Unable to list /dev/shm")?;
    anyhow::ensure!(
        left.is_empty(),
        "Unable to remove the demo's shared memory: {left:?} remain"
    );
    runtime::log_line!(
        "deeptrack demo: stopped; removed {removed} shared-memory files of {prefix}"
    );
    result
}

/// How another terminal finds the demo's instance: printed before the
/// pipeline starts and in the live view's header.
fn found_as(instance: &str) -> String {
    format!(
        "found as instance {instance}: `deeptrack view --instance {instance}`, `deeptrack topic list --instance {instance}`, `deeptrack list`"
    )
}

/// The iceoryx2 prefix of the demo run by process `pid`: private, so that
/// the demo can remove every shared-memory file of its own (and a killed
/// demo's, by pid) without touching anybody else's; others find it through
/// the instance registry ([`common::instances`]).
fn demo_prefix(pid: u32) -> String {
    format!("dt_demo_{pid}_")
}

/// The name of the live trainer's checkpoint directory (under the temp
/// dir) of the demo run by process `pid`.
fn checkpoint_dir_name(pid: u32) -> String {
    format!("deeptrack-demo-{pid}-trainer")
}

/// Removes what demos killed with SIGKILL left behind — their shared
/// memory (`<shm>/dt_demo_<pid>_*`) and trainer checkpoints
/// (`<tmp>/deeptrack-demo-<pid>-trainer/`) — for every `pid` that no longer
/// runs; returns how many entries went. Nothing of a running demo is
/// touched: a pid that answers `kill(pid, 0)` (or refuses it) is alive.
/// Best effort: what cannot be read or removed stays.
fn remove_leftovers_of_dead_demos(shm: &Path, tmp: &Path) -> usize {
    let pid_of = |name: &str| -> Option<u32> {
        let rest = name
            .strip_prefix("dt_demo_")
            .map(|r| r.split_once('_').map(|(pid, _)| pid))
            .or_else(|| {
                name.strip_prefix("deeptrack-demo-")
                    .map(|r| r.strip_suffix("-trainer"))
            })??;
        rest.parse().ok()
    };
    let dead = |pid: u32| {
        // SAFETY: signal 0 only checks that the pid exists and may be signalled.
        let r = unsafe { libc::kill(pid as i32, 0) };
        r != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH)
    };
    let mut removed = 0;
    for dir in [shm, tmp] {
        let Ok(entries) = std::fs::read_dir(dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let Some(pid) = pid_of(&name) else { continue };
            if pid == std::process::id() || !dead(pid) {
                continue;
            }
            let path = entry.path();
            let gone = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            removed += usize::from(gone.is_ok());
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_world_runs_its_weights_grid_and_people_indoor_refuses_coarse_cells() {
        assert_eq!(world_weights(WorldPreset::Paper), None);
        let people = world_weights(WorldPreset::PeopleIndoor);
        assert_eq!(
            pipeline_grid(WorldPreset::PeopleIndoor, people.as_deref()).unwrap(),
            simulator::PEOPLE_INDOOR_GRID
        );
        // The paper's world never reads the weights (the filter does).
        let missing = Path::new("/nonexistent/w.safetensors");
        assert_eq!(
            pipeline_grid(WorldPreset::Paper, Some(missing)).unwrap(),
            GridSpec::default()
        );
        let e = pipeline_grid(WorldPreset::PeopleIndoor, None).unwrap_err();
        let e = format!("{e:#}");
        assert!(
            e.contains("--world people-indoor") && e.contains("built-in default weights"),
            "{e}"
        );
    }

    #[test]
    fn leftovers_of_dead_demos_go_and_those_of_running_ones_stay() {
        let root =
            std::env::temp_dir().join(format!("deeptrack-leftovers-test-{}", std::process::id()));
        let (shm, tmp) = (root.join("shm"), root.join("tmp"));
        std::fs::create_dir_all(&shm).unwrap();
        std::fs::create_dir_all(&tmp).unwrap();
        // A pid that ran and has been reaped: dead.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let alive = std::process::id();
        let parent = std::os::unix::process::parent_id();
        for pid in [dead, alive, parent] {
            std::fs::write(shm.join(format!("{}x.data", demo_prefix(pid))), b"").unwrap();
            std::fs::create_dir_all(tmp.join(checkpoint_dir_name(pid)).join("inner")).unwrap();
        }
        std::fs::write(shm.join("iox2_other"), b"").unwrap();
        std::fs::write(tmp.join("deeptrack-demo-notapid-trainer"), b"").unwrap();

        assert_eq!(remove_leftovers_of_dead_demos(&shm, &tmp), 2);
        let mut left: Vec<String> = std::fs::read_dir(&shm)
            .unwrap()
            .chain(std::fs::read_dir(&tmp).unwrap())
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        let mut expected = vec![
            format!("{}x.data", demo_prefix(alive)),
            format!("{}x.data", demo_prefix(parent)),
            checkpoint_dir_name(alive),
            checkpoint_dir_name(parent),
            "iox2_other".to_string(),
            "deeptrack-demo-notapid-trainer".to_string(),
        ];
        expected.sort();
        assert_eq!(left, expected);
        std::fs::remove_dir_all(&root).unwrap();
    }
}
