//! Checkpoints: everything a run needs to continue exactly where it
//! stopped, as one safetensors file per checkpoint, written atomically.
//!
//! # Format
//!
//! `<dir>/checkpoint-<iteration, 10 digits>.safetensors`, f32 tensors:
//!
//! | tensor | what |
//! |---|---|
//! | `params.<name>` | the parameters, one per weight-file tensor name (`params.encoder.weight`, …, `params.initial_belief`) |
//! | `optim.<slot>.<name>` | optimiser state, same shapes, for each slot of the optimiser (`optim.sum_of_squares.*` for Adagrad, `optim.first_moment.*` and `optim.second_moment.*` for Adam, none for plain SGD) |
//!
//! and `__metadata__` strings:
//!
//! | key | value |
//! |---|---|
//! | `format` | [`FORMAT_VERSION`] |
//! | `grid.width`, `grid.height`, `grid.robot_row`, `grid.robot_col`, `grid.resolution` | the grid |
//! | `iteration` | iterations done |
//! | `snapshot_version` | version of the last weights snapshot published (0 = none) |
//! | `running_loss` | the running mean of the loss shown in the progress |
//! | `optimiser.steps` | optimiser updates done (Adam's bias correction needs it) |
//! | `optimiser.slots` | the slot names, comma-separated, in the optimiser's order |
//! | `recipe.<flag>` | every setting that decides the training trajectory, by command-line flag (e.g. `recipe.lr`) |
//! | `note` | the command line of the run that wrote it |
//!
//! No RNG state is stored: every random draw of iteration `i` comes from a
//! fresh RNG seeded by (seed, `i`) (see [`crate::run`]), so the iteration
//! counter is all a resumed run needs to draw what the uninterrupted run
//! would have drawn.
//!
//! The newest [`KEEP`] checkpoints are kept, older ones removed, so that a
//! checkpoint damaged after it was written still leaves an earlier one:
//! [`latest`] skips (and logs) the newest ones that do not load.
//!
//! A writer killed mid-write leaves a temp file
//! (`.checkpoint-….safetensors.tmp-<pid>-<n>`, see
//! [`runtime::atomic_file`]); opening the directory ([`check_writable`]) and
//! writing into it ([`save`]) remove those whose writer is gone.
//!
//! Loading refuses a path that is not a regular file or is larger than
//! [`MAX_FILE_BYTES`] before reading it, and allocates the tensors only once
//! the file's bytes are known to hold them.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::str::FromStr;

use common::geometry::{GridSpec, GridSpecError};
use network::metadata::{self, MetadataError};
use network::model::{Params, ParamsError, TENSOR_NAMES};
use network::model::{model_shapes, validate_params};
use network::weight_file::{MAX_HEADER_BYTES, MAX_MODEL_BYTES};
use runtime::atomic_file::{ReadError, read_bounded, remove_orphans, write_atomically};
use safetensors::tensor::{Dtype, SafeTensorError, SafeTensors, TensorView};
use thiserror::Error;

use crate::optim::Optimizer;
use crate::progress::Log;

/// The `format` metadata value this module writes and accepts.
pub const FORMAT_VERSION: &str = "deeptrack-checkpoint/1";
/// Checkpoints kept in the directory.
pub const KEEP: usize = 3;
/// Tensor sets a checkpoint holds at most: the parameters and Adam's two
/// moments (the most slots an optimiser keeps).
const MAX_SETS: usize = 3;
/// The largest checkpoint [`load`] reads: `MAX_SETS` models on the largest
/// grid plus a header allowance. [`to_bytes`] refuses to make a larger one.
pub const MAX_FILE_BYTES: usize = MAX_SETS * MAX_MODEL_BYTES + MAX_HEADER_BYTES;

const FILE_PREFIX: &str = "checkpoint-";
const FILE_SUFFIX: &str = ".safetensors";
const RECIPE_PREFIX: &str = "recipe.";

mod key {
    pub const FORMAT: &str = "format";
    pub const ITERATION: &str = "iteration";
    pub const SNAPSHOT_VERSION: &str = "snapshot_version";
    pub const RUNNING_LOSS: &str = "running_loss";
    pub const OPTIMIZER_STEPS: &str = "optimiser.steps";
    pub const OPTIMIZER_SLOTS: &str = "optimiser.slots";
    pub const NOTE: &str = "note";
}

/// Where a run stands, besides its tensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunState {
    /// Iterations done.
    pub iteration: u64,
    /// Version of the last weights snapshot published (0 = none yet): the
    /// next one is strictly greater, across resumes too.
    pub snapshot_version: u64,
    /// Running mean of the loss.
    pub running_loss: f32,
}

/// What a checkpoint is written from.
#[derive(Debug, Clone, Copy)]
pub struct CheckpointRef<'a> {
    pub grid: &'a GridSpec,
    pub params: &'a Params,
    pub optimizer: &'a Optimizer,
    pub state: RunState,
    /// `(flag, value)` of every setting that decides the trajectory.
    pub recipe: &'a [(String, String)],
    pub note: &'a str,
}

/// A loaded checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    pub path: PathBuf,
    pub grid: GridSpec,
    pub params: Params,
    pub optimizer_steps: u64,
    /// Optimiser slots, in the saved order.
    pub slots: Vec<(String, Params)>,
    pub state: RunState,
    /// Flag (without dashes) → value.
    pub recipe: BTreeMap<String, String>,
    pub note: String,
}

/// Why the checkpoint directory cannot be used.
#[derive(Debug, Error)]
pub enum DirError {
    /// The directory does not exist and cannot be created.
    #[error("Unable to create the checkpoint directory {} since {source}", dir.display())]
    Create {
        dir: PathBuf,
        source: std::io::Error,
    },
    /// A file cannot be written into it.
    #[error("Unable to write into the checkpoint directory {} since {source}", dir.display())]
    NotWritable {
        dir: PathBuf,
        source: std::io::Error,
    },
    /// It cannot be listed.
    #[error("Unable to list the checkpoint directory {} since {source}", dir.display())]
    List {
        dir: PathBuf,
        source: std::io::Error,
    },
}

/// Why no checkpoint to resume from can be picked ([`latest`]).
#[derive(Debug, Error)]
pub enum LatestError {
    /// The directory cannot be listed.
    #[error(transparent)]
    Dir(#[from] DirError),
    /// Checkpoints exist but none of them loads: resuming from none of
    /// them, or starting afresh over them, would both lose the run.
    #[error(
        "Unable to resume from {} since none of its {count} checkpoints loads; the newest: {newest}", dir.display()
    )]
    NoneLoads {
        dir: PathBuf,
        count: usize,
        newest: Box<LoadError>,
    },
}

/// Why a checkpoint cannot be written.
#[derive(Debug, Error)]
pub enum SaveError {
    /// The parameters or an optimiser slot are not the model on the grid (e.g. NaN).
    #[error("Unable to write a checkpoint since {0}")]
    Params(#[from] ParamsError),
    /// safetensors refused the tensors.
    #[error("Unable to serialise the checkpoint since {0}")]
    Serialize(#[source] SafeTensorError),
    /// The file would be larger than [`MAX_FILE_BYTES`], which loading refuses
    /// (a recipe or note of about a megabyte).
    #[error(
        "Unable to write a checkpoint since it would hold {0} bytes, more than the {MAX_FILE_BYTES} a checkpoint may"
    )]
    TooLarge(usize),
    /// The file cannot be written (an older checkpoint stays as it was).
    #[error("Unable to write the checkpoint {} since {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Why a checkpoint cannot be loaded. Every variant names the file.
#[derive(Debug, Error)]
pub enum LoadError {
    /// The file cannot be read, or is refused before reading: not a
    /// regular file or larger than [`MAX_FILE_BYTES`].
    #[error("Unable to read the checkpoint {} since {source}", path.display())]
    Read { path: PathBuf, source: ReadError },
    /// The bytes are not a complete safetensors file (truncated or corrupt).
    #[error("Unable to load the checkpoint {} since it is not a valid safetensors file: {source}", path.display())]
    Format {
        path: PathBuf,
        source: SafeTensorError,
    },
    /// Another file format (e.g. a weight file) or format version.
    #[error("Unable to load the checkpoint {} since its format is {found:?}, expected {FORMAT_VERSION:?}", path.display())]
    WrongFormat { path: PathBuf, found: String },
    /// A metadata entry is absent or does not parse.
    #[error("Unable to load the checkpoint {} since {source}", path.display())]
    Metadata {
        path: PathBuf,
        source: MetadataError,
    },
    /// The grid in the metadata is invalid.
    #[error("Unable to load the checkpoint {} since its grid is invalid: {source}", path.display())]
    Grid {
        path: PathBuf,
        source: GridSpecError,
    },
    /// A tensor is absent.
    #[error("Unable to load the checkpoint {} since tensor `{name}` is missing", path.display())]
    MissingTensor { path: PathBuf, name: String },
    /// A tensor nobody wrote (another optimiser's state, another model).
    #[error("Unable to load the checkpoint {} since it holds tensor `{name}`, which its optimiser slots and the model do not have", path.display())]
    UnexpectedTensor { path: PathBuf, name: String },
    /// A tensor is not f32.
    #[error("Unable to load the checkpoint {} since tensor `{name}` is {dtype:?}, not F32", path.display())]
    WrongDtype {
        path: PathBuf,
        name: String,
        dtype: Dtype,
    },
    /// A tensor has the wrong shape.
    #[error("Unable to load the checkpoint {} since tensor `{name}` has shape {found:?}, expected {expected:?}", path.display())]
    WrongShape {
        path: PathBuf,
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    /// The parameters are not usable (NaN or infinite values).
    #[error("Unable to load the checkpoint {} since {source}", path.display())]
    Params { path: PathBuf, source: ParamsError },
}

/// The file name of the checkpoint after `iteration` iterations.
pub fn file_name(iteration: u64) -> String {
    format!("{FILE_PREFIX}{iteration:010}{FILE_SUFFIX}")
}

/// The iteration of a checkpoint file name, if it is one.
fn iteration_of(name: &str) -> Option<u64> {
    name.strip_prefix(FILE_PREFIX)?
        .strip_suffix(FILE_SUFFIX)?
        .parse()
        .ok()
}

/// Creates `dir` if needed and checks that files can be written into it,
/// so that a run fails at the start rather than at its first checkpoint;
/// removes (and logs) the temp files of checkpoint writers that were killed.
pub fn check_writable(dir: &Path) -> Result<(), DirError> {
    std::fs::create_dir_all(dir).map_err(|source| DirError::Create {
        dir: dir.to_path_buf(),
        source,
    })?;
    let probe = dir.join(format!(".write-probe-{}", std::process::id()));
    write_atomically(&probe, b"")
        .and_then(|()| std::fs::remove_file(&probe))
        .map_err(|source| DirError::NotWritable {
            dir: dir.to_path_buf(),
            source,
        })?;
    let log = Log::plain();
    for orphan in remove_orphan_checkpoints(dir)? {
        log.line(format_args!(
            "removed {}, left by a checkpoint writer that no longer runs",
            orphan.display()
        ));
    }
    Ok(())
}

/// Removes the temp files of checkpoints whose writer process is gone.
fn remove_orphan_checkpoints(dir: &Path) -> Result<Vec<PathBuf>, DirError> {
    remove_orphans(dir, |target| iteration_of(target).is_some()).map_err(|source| {
        DirError::NotWritable {
            dir: dir.to_path_buf(),
            source,
        }
    })
}

/// The checkpoints in `dir` (by file name), oldest first, as (iteration, path).
pub fn list(dir: &Path) -> Result<Vec<(u64, PathBuf)>, DirError> {
    let list_error = |source| DirError::List {
        dir: dir.to_path_buf(),
        source,
    };
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(list_error)? {
        let entry = entry.map_err(list_error)?;
        if let Some(i) = entry.file_name().to_str().and_then(iteration_of) {
            found.push((i, entry.path()));
        }
    }
    found.sort();
    Ok(found)
}

/// The newest checkpoint in `dir` that loads, if there is any checkpoint.
///
/// A checkpoint can be damaged after it was written (a disk error, a copy
/// cut short, a hand edit); the older ones [`KEEP`] leaves are there for
/// that. Newer checkpoints that do not load are skipped, each with one log
/// line saying why. Only when checkpoints exist and none loads is it an
/// error: starting a new run over them would silently lose the old one.
/// The checkpoint picked is loaded here to be sure; the caller loads it
/// again (it is done once per run).
pub fn latest(dir: &Path) -> Result<Option<PathBuf>, LatestError> {
    let all = list(dir)?;
    let log = Log::plain();
    let mut newest_error = None;
    for (_, path) in all.iter().rev() {
        match load(path) {
            Ok(_) => return Ok(Some(path.clone())),
            Err(e) => {
                log.line(format_args!(
                    "skipping a checkpoint that does not load: {}",
                    runtime::report::one_line(&e)
                ));
                newest_error.get_or_insert(e);
            }
        }
    }
    match newest_error {
        None => Ok(None),
        Some(newest) => Err(LatestError::NoneLoads {
            dir: dir.to_path_buf(),
            count: all.len(),
            newest: Box::new(newest),
        }),
    }
}

/// Removes all but the newest `keep` checkpoints, sparing those at a
/// multiple of `keep_every` (0 = none); returns how many were removed.
pub fn prune(dir: &Path, keep: usize, keep_every: u64) -> Result<usize, DirError> {
    let all = list(dir)?;
    let old = all.len().saturating_sub(keep);
    let mut removed = 0;
    for (iteration, path) in &all[..old] {
        if keep_every != 0 && iteration.is_multiple_of(keep_every) {
            continue;
        }
        std::fs::remove_file(path).map_err(|source| DirError::NotWritable {
            dir: dir.to_path_buf(),
            source,
        })?;
        removed += 1;
    }
    Ok(removed)
}

fn le_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Serialises a checkpoint to the bytes of its file.
pub fn to_bytes(c: &CheckpointRef) -> Result<Vec<u8>, SaveError> {
    validate_params(c.params, c.grid)?;
    let mut sets: Vec<(String, &Params)> = vec![("params".to_string(), c.params)];
    for (name, slot) in c.optimizer.slot_names().iter().zip(c.optimizer.slots()) {
        validate_params(slot, c.grid)?;
        sets.push((format!("optim.{name}"), slot));
    }
    let mut tensors = Vec::new();
    for (prefix, params) in &sets {
        let shapes = params.shapes();
        for ((name, values), shape) in TENSOR_NAMES.iter().zip(params.tensors()).zip(shapes) {
            tensors.push((format!("{prefix}.{name}"), shape.to_vec(), le_bytes(values)));
        }
    }
    let views = tensors
        .iter()
        .map(|(name, shape, bytes)| {
            TensorView::new(Dtype::F32, shape.clone(), bytes).map(|v| (name.as_str(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(SaveError::Serialize)?;
    let mut metadata: HashMap<String, String> = [
        (key::FORMAT, FORMAT_VERSION.to_string()),
        (key::ITERATION, c.state.iteration.to_string()),
        (key::SNAPSHOT_VERSION, c.state.snapshot_version.to_string()),
        (key::RUNNING_LOSS, c.state.running_loss.to_string()),
        (key::OPTIMIZER_STEPS, c.optimizer.steps().to_string()),
        (key::OPTIMIZER_SLOTS, c.optimizer.slot_names().join(",")),
        (key::NOTE, c.note.to_string()),
    ]
    .into_iter()
    .chain(metadata::grid_entries(c.grid))
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    for (flag, value) in c.recipe {
        metadata.insert(format!("{RECIPE_PREFIX}{flag}"), value.clone());
    }
    let bytes = safetensors::serialize(views, Some(metadata)).map_err(SaveError::Serialize)?;
    if bytes.len() > MAX_FILE_BYTES {
        return Err(SaveError::TooLarge(bytes.len()));
    }
    Ok(bytes)
}

/// Writes the checkpoint into `dir` atomically and returns its path. Also
/// removes the temp files of killed writers (best effort: a failure there
/// does not fail the checkpoint, and the next run's start reports it).
pub fn save(dir: &Path, c: &CheckpointRef) -> Result<PathBuf, SaveError> {
    let bytes = to_bytes(c)?;
    let path = dir.join(file_name(c.state.iteration));
    write_atomically(&path, &bytes).map_err(|source| SaveError::Write {
        path: path.clone(),
        source,
    })?;
    let _ = remove_orphan_checkpoints(dir);
    Ok(path)
}

/// Reads and validates a checkpoint.
pub fn load(path: &Path) -> Result<Checkpoint, LoadError> {
    let bytes = read_bounded(path, MAX_FILE_BYTES as u64).map_err(|source| LoadError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    Loader { path }.load(&bytes)
}

/// Decodes one file, naming it in every error.
struct Loader<'a> {
    path: &'a Path,
}

impl Loader<'_> {
    fn path(&self) -> PathBuf {
        self.path.to_path_buf()
    }

    fn load(&self, bytes: &[u8]) -> Result<Checkpoint, LoadError> {
        let format_error = |source| LoadError::Format {
            path: self.path(),
            source,
        };
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(format_error)?;
        let tensors = SafeTensors::deserialize(bytes).map_err(format_error)?;
        let empty = HashMap::new();
        let m = header.metadata().as_ref().unwrap_or(&empty);
        let format = self.text(m, key::FORMAT)?;
        if format != FORMAT_VERSION {
            return Err(LoadError::WrongFormat {
                path: self.path(),
                found: format.to_string(),
            });
        }
        let grid = metadata::grid(m).map_err(|e| self.metadata_error(e))?;
        grid.validate().map_err(|source| LoadError::Grid {
            path: self.path(),
            source,
        })?;
        let slot_list = self.text(m, key::OPTIMIZER_SLOTS)?;
        let slot_names: Vec<&str> = slot_list.split(',').filter(|s| !s.is_empty()).collect();
        let mut expected: Vec<String> = Vec::new();
        let params = self.params(&tensors, "params", &grid, &mut expected)?;
        let mut slots = Vec::new();
        for name in &slot_names {
            let slot = self.params(&tensors, &format!("optim.{name}"), &grid, &mut expected)?;
            slots.push((name.to_string(), slot));
        }
        let mut extra: Vec<&str> = tensors
            .names()
            .into_iter()
            .filter(|n| !expected.iter().any(|e| e == n))
            .collect();
        extra.sort_unstable();
        if let Some(name) = extra.first() {
            return Err(LoadError::UnexpectedTensor {
                path: self.path(),
                name: name.to_string(),
            });
        }
        let recipe = m
            .iter()
            .filter_map(|(k, v)| Some((k.strip_prefix(RECIPE_PREFIX)?.to_string(), v.clone())))
            .collect();
        Ok(Checkpoint {
            path: self.path(),
            grid,
            params,
            optimizer_steps: self.value(m, key::OPTIMIZER_STEPS)?,
            slots,
            state: RunState {
                iteration: self.value(m, key::ITERATION)?,
                snapshot_version: self.value(m, key::SNAPSHOT_VERSION)?,
                running_loss: self.value(m, key::RUNNING_LOSS)?,
            },
            recipe,
            note: m.get(key::NOTE).cloned().unwrap_or_default(),
        })
    }

    fn metadata_error(&self, source: MetadataError) -> LoadError {
        LoadError::Metadata {
            path: self.path(),
            source,
        }
    }

    fn text<'m>(
        &self,
        m: &'m HashMap<String, String>,
        key: &'static str,
    ) -> Result<&'m str, LoadError> {
        metadata::text(m, key).map_err(|e| self.metadata_error(e))
    }

    fn value<T: FromStr>(
        &self,
        m: &HashMap<String, String>,
        key: &'static str,
    ) -> Result<T, LoadError> {
        metadata::value(m, key).map_err(|e| self.metadata_error(e))
    }

    /// The tensor set `<prefix>.<name>`, checked against the model on `grid`;
    /// the names read are added to `expected`.
    fn params(
        &self,
        tensors: &SafeTensors,
        prefix: &str,
        grid: &GridSpec,
        expected: &mut Vec<String>,
    ) -> Result<Params, LoadError> {
        // Every tensor is checked before the set is allocated, so that the
        // metadata grid alone never sizes an allocation the file's bytes do
        // not back.
        let mut views = Vec::with_capacity(TENSOR_NAMES.len());
        for (name, shape) in TENSOR_NAMES.iter().zip(model_shapes(grid)) {
            let full = format!("{prefix}.{name}");
            let view = tensors
                .tensor(&full)
                .map_err(|_| LoadError::MissingTensor {
                    path: self.path(),
                    name: full.clone(),
                })?;
            if view.dtype() != Dtype::F32 {
                return Err(LoadError::WrongDtype {
                    path: self.path(),
                    name: full,
                    dtype: view.dtype(),
                });
            }
            if view.shape() != shape.as_slice() {
                return Err(LoadError::WrongShape {
                    path: self.path(),
                    name: full,
                    expected: shape,
                    found: view.shape().to_vec(),
                });
            }
            views.push(view);
            expected.push(full);
        }
        let mut params = Params::zeros(grid);
        for (dst, view) in params.tensors_mut().into_iter().zip(&views) {
            // safetensors checked that the byte length matches shape × dtype.
            for (v, b) in dst.iter_mut().zip(view.data().chunks_exact(4)) {
                *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            }
        }
        validate_params(&params, grid).map_err(|source| LoadError::Params {
            path: self.path(),
            source,
        })?;
        Ok(params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::OptimizerConfig;

    fn grid() -> GridSpec {
        GridSpec {
            width: 6,
            height: 5,
            resolution: 0.5,
            robot_row: 4,
            robot_col: 3,
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("dt-ckpt-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// An Adam optimiser with non-trivial state.
    fn trained(params: &mut Params) -> Optimizer {
        let mut o = Optimizer::new(OptimizerConfig::adam(1e-2), Some(5.0), params).unwrap();
        for k in 0..3 {
            let mut g = Params::init(&grid(), 100 + k);
            o.step(params, &mut g);
        }
        o
    }

    fn recipe() -> Vec<(String, String)> {
        vec![
            ("lr".into(), "0.01".into()),
            ("optimizer".into(), "adam".into()),
        ]
    }

    fn write(dir: &Path, iteration: u64) -> (PathBuf, Params, Optimizer) {
        let mut params = Params::init(&grid(), 1);
        params.initial_belief.fill(0.25);
        let optimizer = trained(&mut params);
        let r = recipe();
        let path = save(
            dir,
            &CheckpointRef {
                grid: &grid(),
                params: &params,
                optimizer: &optimizer,
                state: RunState {
                    iteration,
                    snapshot_version: 7,
                    running_loss: 0.123_456_79,
                },
                recipe: &r,
                note: "trainer_process --lr 0.01",
            },
        )
        .unwrap();
        (path, params, optimizer)
    }

    #[test]
    fn round_trip_is_exact() {
        let dir = scratch("rt");
        let (path, params, optimizer) = write(&dir, 42);
        assert_eq!(path, dir.join("checkpoint-0000000042.safetensors"));
        let c = load(&path).unwrap();
        assert_eq!(c.grid, grid());
        assert_eq!(c.params, params);
        assert_eq!(c.optimizer_steps, 3);
        let names: Vec<&str> = c.slots.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, optimizer.slot_names());
        for ((_, loaded), saved) in c.slots.iter().zip(optimizer.slots()) {
            assert_eq!(loaded, saved);
        }
        assert_eq!(
            c.state,
            RunState {
                iteration: 42,
                snapshot_version: 7,
                running_loss: 0.123_456_79
            }
        );
        assert_eq!(c.recipe.get("lr").map(String::as_str), Some("0.01"));
        assert_eq!(c.recipe.len(), 2);
        assert_eq!(c.note, "trainer_process --lr 0.01");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn latest_and_prune_go_by_iteration() {
        let dir = scratch("latest");
        assert_eq!(latest(&dir).unwrap(), None);
        for i in [5, 100, 20, 3] {
            write(&dir, i);
        }
        std::fs::write(dir.join("notes.txt"), b"x").unwrap();
        assert_eq!(latest(&dir).unwrap(), Some(dir.join(file_name(100))));
        let left = || -> Vec<u64> { list(&dir).unwrap().into_iter().map(|(i, _)| i).collect() };
        // Of the older ones, multiples of 5 stay.
        assert_eq!(prune(&dir, 2, 5).unwrap(), 1);
        assert_eq!(left(), vec![5, 20, 100]);
        assert_eq!(prune(&dir, 2, 0).unwrap(), 1);
        assert_eq!(left(), vec![20, 100]);
        assert!(dir.join("notes.txt").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_size_limit_holds_every_optimizers_checkpoint() {
        let configs = [
            OptimizerConfig::PAPER_SGD,
            OptimizerConfig::Sgd {
                learning_rate: 0.1,
                momentum: 0.9,
            },
            OptimizerConfig::OFFICIAL_ADAGRAD,
            OptimizerConfig::adam(1e-3),
        ];
        for config in configs {
            // The weights take one set and each optimiser slot one more.
            assert!(config.slot_names().len() < MAX_SETS, "{config:?}");
        }
    }

    #[test]
    fn latest_skips_checkpoints_that_do_not_load_and_fails_only_if_none_does() {
        let dir = scratch("fallback");
        for i in [2, 4, 6] {
            write(&dir, i);
        }
        let damage = |i: u64| std::fs::write(dir.join(file_name(i)), b"damaged").unwrap();
        damage(6);
        assert_eq!(latest(&dir).unwrap(), Some(dir.join(file_name(4))));
        damage(4);
        assert_eq!(latest(&dir).unwrap(), Some(dir.join(file_name(2))));
        damage(2);
        let e = latest(&dir).unwrap_err();
        assert!(
            matches!(&e, LatestError::NoneLoads { count: 3, newest, .. }
                if matches!(**newest, LoadError::Format { ref path, .. } if *path == dir.join(file_name(6)))),
            "{e}"
        );
        assert!(
            e.to_string().contains("none of its 3 checkpoints loads"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn writing_a_checkpoint_removes_orphans_of_dead_writers_only() {
        let dir = scratch("orphans");
        // No process has PID i32::MAX: Linux's pid_max is at most 2^22.
        let orphan = dir.join(format!(".{}.tmp-{}-0", file_name(9), i32::MAX));
        let live = dir.join(format!(".{}.tmp-{}-0", file_name(9), std::process::id()));
        let other = dir.join(format!(".notes.txt.tmp-{}-0", i32::MAX));
        for path in [&orphan, &live, &other] {
            std::fs::write(path, b"partial").unwrap();
        }
        write(&dir, 4);
        assert!(!orphan.exists());
        assert!(live.exists(), "a live writer's temp file stays");
        assert!(other.exists(), "not a checkpoint's temp file");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn damaged_files_are_refused_with_their_name() {
        let dir = scratch("bad");
        let (path, _, _) = write(&dir, 1);
        let bytes = std::fs::read(&path).unwrap();
        let cases: Vec<(&str, Vec<u8>)> = vec![
            ("truncated", bytes[..bytes.len() / 2].to_vec()),
            ("garbage", b"definitely not safetensors".to_vec()),
            ("empty", Vec::new()),
        ];
        for (what, data) in cases {
            let p = dir.join(format!("{what}.safetensors"));
            std::fs::write(&p, data).unwrap();
            let e = load(&p).unwrap_err();
            assert!(matches!(e, LoadError::Format { .. }), "{what}: {e}");
            assert!(e.to_string().contains(&*p.to_string_lossy()), "{e}");
        }
        // A weight file is not a checkpoint.
        let weights = dir.join("w.safetensors");
        network::weight_file::save(
            &weights,
            &Params::init(&grid(), 1),
            &network::weight_file::WeightFileMeta {
                iteration: 0,
                loss: 0.0,
                seed: 0,
                positive_weight: 1.0,
                target_occupied: network::loss::TargetOccupied::Official,
                grid: grid(),
                note: String::new(),
            },
        )
        .unwrap();
        assert!(matches!(
            load(&weights).unwrap_err(),
            LoadError::WrongFormat { .. }
        ));
        assert!(matches!(
            load(&dir.join("missing.safetensors")).unwrap_err(),
            LoadError::Read { .. }
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn non_finite_parameters_are_not_saved() {
        let dir = scratch("nan");
        let mut params = Params::init(&grid(), 1);
        let optimizer = Optimizer::new(OptimizerConfig::OFFICIAL_ADAGRAD, None, &params).unwrap();
        params.decoder_bias[0] = f32::NAN;
        let e = save(
            &dir,
            &CheckpointRef {
                grid: &grid(),
                params: &params,
                optimizer: &optimizer,
                state: RunState {
                    iteration: 1,
                    snapshot_version: 0,
                    running_loss: 0.0,
                },
                recipe: &[],
                note: "",
            },
        )
        .unwrap_err();
        assert!(matches!(e, SaveError::Params(_)), "{e}");
        assert_eq!(latest(&dir).unwrap(), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn unwritable_directories_are_reported() {
        let dir = scratch("ro");
        let file = dir.join("a-file");
        std::fs::write(&file, b"x").unwrap();
        // A directory below a regular file can be neither created nor written.
        let e = check_writable(&file.join("sub")).unwrap_err();
        assert!(matches!(e, DirError::Create { .. }), "{e}");
        check_writable(&dir.join("new/nested")).unwrap();
        assert!(dir.join("new/nested").is_dir());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
