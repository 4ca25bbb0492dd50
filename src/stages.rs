//! The pipeline's processes as the launcher, the load test and the
//! integration tests start them: one place that says which flags make a
//! stage, so the demo, the load test and the latency tests run the same
//! pipeline.

use std::path::Path;

use anyhow::Context;
use common::geometry::GridSpec;
use common::ipc::IpcConfig;
use network::loss::TargetOccupied;
use network::weight_file::{self, WeightFileMeta};
use simulator::cli::WorldPreset;

/// The core the filter's step thread is pinned to.
pub const FILTER_CORE: usize = 0;
/// The core the trainer is pinned to (when the machine has two).
pub const TRAINER_CORE: usize = 1;

/// The stderr line `filter_process` prints once it subscribes and is ready
/// for scans (spelled by the filter).
pub const FILTER_READY: &str = filter_process::READY_LINE;
/// The stderr line `trainer_process` prints once its sources are open
/// (spelled by the trainer).
pub const TRAINER_READY: &str = trainer_process::run::READY_LINE;

/// `--instance I [--iox2-prefix P]`: the flags that put a process into the
/// pipeline `ipc`.
pub fn pipeline_args(ipc: &IpcConfig) -> Vec<String> {
    let mut args = vec!["--instance".to_string(), ipc.instance.clone()];
    if let Some(prefix) = &ipc.prefix {
        args.extend(["--iox2-prefix".to_string(), prefix.clone()]);
    }
    args
}

/// `--grid-width W --grid-height H --resolution R --robot-row R --robot-col C`:
/// the flags that give a process `grid`.
pub fn grid_args(grid: &GridSpec) -> Vec<String> {
    [
        ("--grid-width", grid.width.to_string()),
        ("--grid-height", grid.height.to_string()),
        ("--resolution", grid.resolution.to_string()),
        ("--robot-row", grid.robot_row.to_string()),
        ("--robot-col", grid.robot_col.to_string()),
    ]
    .into_iter()
    .flat_map(|(flag, value)| [flag.to_string(), value])
    .collect()
}

/// [`grid_args`] for a process whose grid flags default to the paper's
/// grid (the simulator, the trainer): none on that grid, so the paper's
/// pipeline keeps the command lines it always had.
fn grid_args_unless_default(grid: &GridSpec) -> Vec<String> {
    if *grid == GridSpec::default() {
        Vec::new()
    } else {
        grid_args(grid)
    }
}

/// `filter_process` pinned to [`FILTER_CORE`] on `weights` (a built-in name
/// or a file; default: the shipped ones), plus `extra` flags. No grid flags:
/// the filter runs the grid its weights carry.
pub fn filter_args(ipc: &IpcConfig, weights: Option<&Path>, extra: &[&str]) -> Vec<String> {
    let mut args = pipeline_args(ipc);
    if let Some(w) = weights {
        args.extend(["--weights".to_string(), w.display().to_string()]);
    }
    args.extend(["--core".to_string(), FILTER_CORE.to_string()]);
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

/// How the live trainer fine-tunes the filter's weights: Adam at 1e-5 with
/// the gradient clipped at 0.3 and the paper's random dropout, gentle enough
/// to keep what they learned, plus the weights' own positive weight
/// ([`fine_tune_args`]). (The trainer's defaults — Adagrad 0.01 from a fresh
/// state, the official schedule, the plain loss — undid it within 200
/// iterations: occluded F1 0.51 → 0.27, blind k=5 F1 0.36 → 0.00 on 8
/// validation seeds; and weights whose completion lies outside the loss they
/// are fine-tuned with lose it, docs/DESIGN-DECISIONS.md.)
pub const LIVE_FINE_TUNE: [&str; 12] = [
    "--optimizer",
    "adam",
    "--lr",
    "0.00001",
    "--clip-norm",
    "0.3",
    "--dropout",
    "random",
    "--batch",
    "1",
    "--seq-len",
    "40",
];

/// [`LIVE_FINE_TUNE`] for weights described by `meta`: with the positive
/// weight and the target rule they were trained with, because those set what
/// their output means and fine-tuning with others would move it (files
/// written before the entries existed read as 1 and official).
pub fn fine_tune_args(meta: &WeightFileMeta) -> Vec<String> {
    let mut args: Vec<String> = LIVE_FINE_TUNE.map(String::from).to_vec();
    args.extend([
        "--positive-weight".to_string(),
        meta.positive_weight.to_string(),
    ]);
    if meta.target_occupied != TargetOccupied::Official {
        args.extend([
            "--target-occupied".to_string(),
            meta.target_occupied.name().to_string(),
        ]);
    }
    args
}

/// How often (iterations) the live trainer publishes a weight snapshot.
pub const LIVE_PUBLISH_EVERY: u64 = 20;

/// What a live trainer the launcher restarts needs on top of
/// [`live_trainer_args`]: it runs until stopped, checkpoints into
/// `checkpoint_dir` at every snapshot, and resumes from the newest
/// checkpoint there (its `--init-weights` only when there is none yet). A
/// restarted trainer therefore continues its fine-tune and its snapshot
/// versions, rather than starting again from the shipped file at v1 (the
/// trainer records a snapshot's version in the checkpoint written before it
/// is sent). The same flags on every start: the first one finds no
/// checkpoint.
pub fn resumable_trainer_args(checkpoint_dir: &Path) -> Vec<String> {
    vec![
        "--iterations".to_string(),
        "0".to_string(),
        "--checkpoint-dir".to_string(),
        checkpoint_dir.display().to_string(),
        "--checkpoint-every".to_string(),
        LIVE_PUBLISH_EVERY.to_string(),
        "--resume".to_string(),
    ]
}

/// `trainer_process` learning from the live scan stream, fine-tuning the
/// filter's own weights (`weights`, default: the shipped ones) so its
/// snapshots improve on what the filter runs rather than replace it with an
/// untrained network; pinned to [`TRAINER_CORE`] when there are two cores.
/// Reads the weights' metadata for [`fine_tune_args`] and for the grid the
/// trainer learns on (theirs, which is the filter's and the scans').
pub fn live_trainer_args(ipc: &IpcConfig, weights: Option<&Path>) -> anyhow::Result<Vec<String>> {
    let (_, meta) = match weights {
        // The error names the file.
        Some(path) => weight_file::load_arg(path)?,
        None => weight_file::load_default().context("Unable to read the shipped weights")?,
    };
    let mut args = pipeline_args(ipc);
    args.extend(
        [
            "--source",
            "live",
            "--publish-every",
            &LIVE_PUBLISH_EVERY.to_string(),
            "--status-interval",
            "5",
        ]
        .map(String::from),
    );
    args.extend(fine_tune_args(&meta));
    args.extend(grid_args_unless_default(&meta.grid));
    let init = weights.map_or("default".to_string(), |w| w.display().to_string());
    args.extend(["--init-weights".to_string(), init]);
    if runtime::rt::core_count() > TRAINER_CORE {
        args.extend(["--core".to_string(), TRAINER_CORE.to_string()]);
    }
    Ok(args)
}

/// `sim_process` at `rate_hz` from `seed`, for `steps` scans (0 = until
/// stopped).
pub fn sim_args(ipc: &IpcConfig, rate_hz: f64, seed: u64, steps: u64) -> Vec<String> {
    let mut args = pipeline_args(ipc);
    args.extend([
        "--rate-hz".to_string(),
        rate_hz.to_string(),
        "--seed".to_string(),
        seed.to_string(),
        "--steps".to_string(),
        steps.to_string(),
    ]);
    args
}

/// The scan rate a world is simulated at unless `--rate-hz` says otherwise:
/// the paper's 10 Hz, and the people-indoor world's own scan rate (its
/// walking speeds are per second at that rate, so people walk in real
/// time), as `sim_process` defaults to.
pub fn world_rate_hz(world: WorldPreset) -> f64 {
    match world {
        WorldPreset::Paper => 10.0,
        WorldPreset::PeopleIndoor => f64::from(simulator::PeopleConfig::default().scan_hz),
    }
}

/// [`sim_args`] in `world` on `grid` (the filter's weights' grid): the
/// paper's world on the paper's grid has the flags it always had.
pub fn world_sim_args(
    ipc: &IpcConfig,
    world: WorldPreset,
    grid: &GridSpec,
    rate_hz: f64,
    seed: u64,
    steps: u64,
) -> Vec<String> {
    let mut args = sim_args(ipc, rate_hz, seed, steps);
    if world != WorldPreset::Paper {
        args.extend(["--world".to_string(), world.name().to_string()]);
    }
    args.extend(grid_args_unless_default(grid));
    args
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ipc() -> IpcConfig {
        IpcConfig {
            instance: "i".to_string(),
            prefix: Some("p_".to_string()),
        }
    }

    fn strings(args: &[&str]) -> Vec<String> {
        args.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn the_paper_pipeline_keeps_its_command_lines() {
        let ipc = ipc();
        assert_eq!(
            filter_args(&ipc, None, &[]),
            strings(&["--instance", "i", "--iox2-prefix", "p_", "--core", "0"])
        );
        assert_eq!(
            world_sim_args(&ipc, WorldPreset::Paper, &GridSpec::default(), 10.0, 1, 0),
            strings(&[
                "--instance",
                "i",
                "--iox2-prefix",
                "p_",
                "--rate-hz",
                "10",
                "--seed",
                "1",
                "--steps",
                "0",
            ])
        );
        assert_eq!(world_rate_hz(WorldPreset::Paper), 10.0);
        let (_, meta) = weight_file::load_default().unwrap();
        let mut expected = strings(&[
            "--instance",
            "i",
            "--iox2-prefix",
            "p_",
            "--source",
            "live",
            "--publish-every",
            "20",
            "--status-interval",
            "5",
        ]);
        expected.extend(fine_tune_args(&meta));
        expected.extend(strings(&["--init-weights", "default"]));
        if runtime::rt::core_count() > TRAINER_CORE {
            expected.extend(strings(&["--core", "1"]));
        }
        assert_eq!(live_trainer_args(&ipc, None).unwrap(), expected);
    }

    #[test]
    fn the_people_indoor_pipeline_runs_its_world_on_the_weights_grid() {
        let ipc = ipc();
        let weights = Path::new("people-indoor");
        let grid = weight_file::load_arg(weights).unwrap().1.grid;
        assert_eq!(grid, simulator::PEOPLE_INDOOR_GRID);
        let grid_flags = strings(&[
            "--grid-width",
            "80",
            "--grid-height",
            "80",
            "--resolution",
            "0.2",
            "--robot-row",
            "40",
            "--robot-col",
            "40",
        ]);
        assert_eq!(grid_args(&grid), grid_flags);
        assert_eq!(
            filter_args(&ipc, Some(weights), &[]),
            strings(&[
                "--instance",
                "i",
                "--iox2-prefix",
                "p_",
                "--weights",
                "people-indoor",
                "--core",
                "0",
            ])
        );
        let rate = world_rate_hz(WorldPreset::PeopleIndoor);
        assert_eq!(rate, 7.5);
        let mut expected_sim = strings(&[
            "--instance",
            "i",
            "--iox2-prefix",
            "p_",
            "--rate-hz",
            "7.5",
            "--seed",
            "1",
            "--steps",
            "0",
            "--world",
            "people-indoor",
        ]);
        expected_sim.extend(grid_flags.clone());
        assert_eq!(
            world_sim_args(&ipc, WorldPreset::PeopleIndoor, &grid, rate, 1, 0),
            expected_sim
        );
        let trainer = live_trainer_args(&ipc, Some(weights)).unwrap();
        let after_init = trainer
            .windows(2)
            .position(|w| w == ["--init-weights", "people-indoor"])
            .expect("fine-tunes the people-indoor weights");
        let grid_at = trainer
            .windows(grid_flags.len())
            .position(|w| w == grid_flags.as_slice())
            .expect("on the weights' grid");
        assert!(grid_at < after_init, "{trainer:?}");
        assert_eq!(trainer.iter().filter(|a| *a == "--grid-width").count(), 1);
    }
}
