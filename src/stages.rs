//! The pipeline's processes as the launcher, the load test and the
//! integration tests start them: one place that says which flags make a
//! stage, so the demo, the load test and the latency tests run the same
//! pipeline.

use std::path::Path;

use anyhow::Context;
use common::ipc::IpcConfig;
use network::loss::TargetOccupied;
use network::weight_file::WeightFileMeta;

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

/// `filter_process` pinned to [`FILTER_CORE`] on `weights` (default: the
/// shipped ones), plus `extra` flags.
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
/// Reads the weight file's metadata for [`fine_tune_args`].
pub fn live_trainer_args(ipc: &IpcConfig, weights: Option<&Path>) -> anyhow::Result<Vec<String>> {
    let (_, meta) = match weights {
        // The error names the file.
        Some(path) => network::weight_file::load(path)?,
        None => {
            network::weight_file::load_default().context("Unable to read the shipped weights")?
        }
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
