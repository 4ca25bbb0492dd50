//! Weight files: the model's tensors and what they were trained with, as
//! safetensors (snapshots on the `weights` topic are [`crate::snapshot`]'s).
//!
//! f32 little-endian tensors with PyTorch's names and shapes, so that
//! `module.load_state_dict(safetensors.torch.load_file(path))` works on the
//! obvious 3-conv module ([`crate::model`]):
//!
//! | tensor | shape |
//! |---|---|
//! | `encoder.weight` | `[8, 2, 7, 7]` (input channels visible, occupied) |
//! | `encoder.bias` | `[8]` |
//! | `tracker.weight` | `[16, 24, 5, 5]` (input channels 8 encoder, then 16 belief) |
//! | `tracker.bias` | `[16]` |
//! | `decoder.weight` | `[1, 16, 7, 7]` |
//! | `decoder.bias` | `[1]` |
//! | `initial_belief` | `[16, height, width]` |
//!
//! and these `__metadata__` strings (safetensors metadata is string → string):
//!
//! | key | value |
//! |---|---|
//! | `format` | [`FORMAT_VERSION`] |
//! | `channels` | [`CHANNEL_ORDER`], the observation channel order |
//! | `grid.width`, `grid.height`, `grid.robot_row`, `grid.robot_col` | decimal integers |
//! | `grid.resolution` | metres, decimal (Rust's shortest round-trip form) |
//! | `iteration`, `seed` | decimal integers |
//! | `loss` | decimal |
//! | `loss.positive_weight` | decimal, > 0: the weight of occupied targets the file was trained with (optional on load: 1, the paper's loss) |
//! | `loss.target_occupied` | `official` or `behind`: the occupied rule of the unsupervised loss's target (optional on load: `official`) |
//! | `note` | free text, e.g. the command that reproduces the run (optional on load) |
//!
//! Loading is strict, like PyTorch's `load_state_dict(strict=True)`: a
//! missing tensor, an *extra* tensor (most likely a file of another model,
//! or optimiser state saved by mistake), a dtype other than F32, a wrong
//! shape, a NaN/inf value, missing or unparsable metadata, another format
//! version or channel order, and an initial belief that does not match the
//! metadata grid are all rejected, each with its own [`WeightFileError`].
//! Saving checks the same things first, so it never writes a file that
//! loading would reject.
//!
//! A path given as a weight file may name anything: [`load`] refuses a
//! FIFO, a directory, a device or a file larger than [`MAX_FILE_BYTES`]
//! before reading it, and no header field (a declared length, a shape, the
//! metadata grid) makes loading allocate more than the file's own size:
//! every tensor is checked against the bytes actually present before the
//! parameters are allocated.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensorError, SafeTensors, TensorView};
use thiserror::Error;

use crate::loss::TargetOccupied;
use crate::metadata::{self, MetadataError};
use crate::model::{
    BELIEF_CHANNELS, PARAMETER_COUNT, Params, ParamsError, TENSOR_NAMES, check_shape,
    first_non_finite_tensor, validate_params,
};
use common::geometry::{GridSpec, MAX_CELLS};
use runtime::atomic_file::{ReadError, read_bounded, write_atomically};

/// The `format` metadata value this module writes and accepts.
pub const FORMAT_VERSION: &str = "deeptrack-weights/1";
/// The `channels` metadata value: the order of the observation channels the
/// encoder weights expect.
pub const CHANNEL_ORDER: &str = "visible,occupied";

/// Bytes of the model's tensors on the largest grid ([`MAX_CELLS`]), as f32.
pub const MAX_MODEL_BYTES: usize = 4 * (PARAMETER_COUNT + BELIEF_CHANNELS * MAX_CELLS);
/// Allowance for a file's header (tensor table and metadata, the note
/// included) on top of its tensors: a real header is a few kilobytes.
pub const MAX_HEADER_BYTES: usize = 1 << 20;
/// The largest weight file [`load`] reads: the model on the largest grid
/// plus [`MAX_HEADER_BYTES`]. [`save`] refuses to write a larger one.
pub const MAX_FILE_BYTES: usize = MAX_MODEL_BYTES + MAX_HEADER_BYTES;

/// Metadata keys.
mod key {
    pub const FORMAT: &str = "format";
    pub const CHANNELS: &str = "channels";
    pub const ITERATION: &str = "iteration";
    pub const LOSS: &str = "loss";
    pub const SEED: &str = "seed";
    pub const NOTE: &str = "note";
    pub const POSITIVE_WEIGHT: &str = "loss.positive_weight";
    pub const TARGET_OCCUPIED: &str = "loss.target_occupied";
}

/// What a weight file says about itself besides the tensors.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightFileMeta {
    /// Training iteration the weights were taken at.
    pub iteration: u64,
    /// Training loss at that iteration.
    pub loss: f32,
    /// Seed of the training run.
    pub seed: u64,
    /// The weight of occupied targets in the loss the weights were trained
    /// with (1 = the paper's loss; see `StepTarget::with_positive_weight`).
    /// It sets what the output's 0.5 level means, so whoever fine-tunes the
    /// file should train with the same weight.
    pub positive_weight: f32,
    /// The occupied rule of the unsupervised loss's targets; like the
    /// positive weight, it sets what the output means, so a fine-tune should
    /// match it.
    pub target_occupied: TargetOccupied,
    /// The grid the initial belief (and the training data) belongs to.
    pub grid: GridSpec,
    /// Free text, e.g. the command that reproduces the run.
    pub note: String,
}

/// Why a weight file cannot be saved or loaded.
#[derive(Debug, Error)]
pub enum WeightFileError {
    /// The file cannot be read, or is refused before reading: not a
    /// regular file (a FIFO, a directory, a device) or larger than
    /// [`MAX_FILE_BYTES`].
    #[error("Unable to read the weight file {} since {source}", path.display())]
    Read { path: PathBuf, source: ReadError },
    /// The contents of the file at `path` are refused ([`load`]; `refused`
    /// is the reason [`load_bytes`] gives). The message is one sentence
    /// naming the file once: "Unable to load the weights from PATH since
    /// REASON", REASON being `refused`'s own "since" clause. `refused` is
    /// deliberately not the error's source: a reporter that prints the
    /// chain would repeat the reason.
    #[error("Unable to load the weights from {} since {}", path.display(), reason(refused))]
    InFile {
        path: PathBuf,
        refused: Box<WeightFileError>,
    },
    /// The file would be larger than [`MAX_FILE_BYTES`], which loading refuses
    /// (a note of about a megabyte).
    #[error(
        "Unable to save the weights since the file would hold {0} bytes, more than the {MAX_FILE_BYTES} a weight file may"
    )]
    TooLarge(usize),
    /// The file cannot be written (it is left as it was).
    #[error("Unable to write the weight file {} since {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The bytes are not a complete safetensors file (including truncation).
    #[error("Unable to load the weights since the bytes are not a valid safetensors file: {0}")]
    Format(#[source] SafeTensorError),
    /// A model tensor is absent.
    #[error("Unable to load the weights since tensor `{0}` is missing")]
    MissingTensor(&'static str),
    /// The file holds a tensor the model does not have.
    #[error(
        "Unable to load the weights since the file holds tensor `{0}`, which the model does not have"
    )]
    UnexpectedTensor(String),
    /// A tensor is not f32.
    #[error("Unable to load the weights since tensor `{name}` is {found:?}, not F32")]
    WrongDtype { name: &'static str, found: Dtype },
    /// The file has no `__metadata__` at all (e.g. a bare PyTorch state dict).
    #[error(
        "Unable to load the weights since the file has no metadata (expected format {FORMAT_VERSION})"
    )]
    NoMetadata,
    /// A required metadata entry is absent or does not parse.
    #[error("Unable to load the weights since {0}")]
    Metadata(#[from] MetadataError),
    /// The file is of another format or format version.
    #[error("Unable to load the weights since the format is {0:?}, expected {FORMAT_VERSION:?}")]
    WrongFormat(String),
    /// The encoder expects another observation channel order.
    #[error(
        "Unable to load the weights since the channel order is {0:?}, expected {CHANNEL_ORDER:?}"
    )]
    WrongChannelOrder(String),
    /// The tensors do not fit the model on the metadata's grid.
    #[error(transparent)]
    Params(#[from] ParamsError),
}

/// What `e` says after its "Unable to … since", for a message that names
/// the file ([`WeightFileError::InFile`]). Every reason [`load_bytes`] gives
/// reads "Unable to load (or use) the weights since REASON" on its own
/// (the [`ParamsError`] ones are shared with snapshots), so the file's
/// message takes only REASON instead of nesting a second sentence.
fn reason(e: &WeightFileError) -> String {
    let text = e.to_string();
    [
        "Unable to load the weights since ",
        "Unable to use the weights since ",
    ]
    .iter()
    .find_map(|lead| text.strip_prefix(lead))
    .map_or_else(|| text.clone(), str::to_string)
}

/// Serialises `params` and `meta` to the bytes of a weight file.
pub fn to_bytes(params: &Params, meta: &WeightFileMeta) -> Result<Vec<u8>, WeightFileError> {
    validate_params(params, &meta.grid)?;
    check_positive_weight(meta.positive_weight)?;
    let le_bytes: Vec<Vec<u8>> = params
        .tensors()
        .iter()
        .map(|t| t.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let mut views = Vec::with_capacity(TENSOR_NAMES.len());
    for ((name, shape), bytes) in TENSOR_NAMES.iter().zip(params.shapes()).zip(&le_bytes) {
        let view =
            TensorView::new(Dtype::F32, shape.to_vec(), bytes).map_err(WeightFileError::Format)?;
        views.push((*name, view));
    }
    let metadata: HashMap<String, String> = [
        (key::FORMAT, FORMAT_VERSION.to_string()),
        (key::CHANNELS, CHANNEL_ORDER.to_string()),
        (key::ITERATION, meta.iteration.to_string()),
        (key::LOSS, meta.loss.to_string()),
        (key::SEED, meta.seed.to_string()),
        (key::POSITIVE_WEIGHT, meta.positive_weight.to_string()),
        (
            key::TARGET_OCCUPIED,
            meta.target_occupied.name().to_string(),
        ),
        (key::NOTE, meta.note.clone()),
    ]
    .into_iter()
    .chain(metadata::grid_entries(&meta.grid))
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let bytes = safetensors::serialize(views, Some(metadata)).map_err(WeightFileError::Format)?;
    if bytes.len() > MAX_FILE_BYTES {
        return Err(WeightFileError::TooLarge(bytes.len()));
    }
    Ok(bytes)
}

/// Writes a weight file atomically: readers see the old file or the new
/// one, never a mix; on error the old file is untouched.
pub fn save(path: &Path, params: &Params, meta: &WeightFileMeta) -> Result<(), WeightFileError> {
    let bytes = to_bytes(params, meta)?;
    write_atomically(path, &bytes).map_err(|source| WeightFileError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads and validates a weight file; every error names `path`.
pub fn load(path: &Path) -> Result<(Params, WeightFileMeta), WeightFileError> {
    let bytes =
        read_bounded(path, MAX_FILE_BYTES as u64).map_err(|source| WeightFileError::Read {
            path: path.to_path_buf(),
            source,
        })?;
    load_bytes(&bytes).map_err(|refused| WeightFileError::InFile {
        path: path.to_path_buf(),
        refused: Box::new(refused),
    })
}

/// Validates the bytes of a weight file and decodes them.
pub fn load_bytes(bytes: &[u8]) -> Result<(Params, WeightFileMeta), WeightFileError> {
    // `SafeTensors` keeps the metadata block private, so the header is
    // parsed once more for it (it is a few hundred bytes).
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(WeightFileError::Format)?;
    let tensors = SafeTensors::deserialize(bytes).map_err(WeightFileError::Format)?;
    let meta = parse_meta(header.metadata().as_ref())?;
    if let Some(name) = TENSOR_NAMES.iter().find(|n| tensors.tensor(n).is_err()) {
        return Err(WeightFileError::MissingTensor(name));
    }
    let mut extra: Vec<&str> = tensors
        .names()
        .into_iter()
        .filter(|n| !TENSOR_NAMES.contains(n))
        .collect();
    extra.sort_unstable();
    if let Some(name) = extra.first() {
        return Err(WeightFileError::UnexpectedTensor(name.to_string()));
    }
    // Every tensor is checked before the parameters are allocated: the
    // metadata grid alone (up to the largest grid) must not size an
    // allocation that the file's bytes do not back.
    let mut views = Vec::with_capacity(TENSOR_NAMES.len());
    for (index, name) in TENSOR_NAMES.iter().enumerate() {
        let view = tensors
            .tensor(name)
            .map_err(|_| WeightFileError::MissingTensor(name))?;
        if view.dtype() != Dtype::F32 {
            return Err(WeightFileError::WrongDtype {
                name,
                found: view.dtype(),
            });
        }
        check_shape(index, view.shape(), &meta.grid)?;
        views.push(view);
    }
    let mut params = Params::zeros(&meta.grid);
    for (dst, view) in params.tensors_mut().into_iter().zip(&views) {
        // safetensors checked that the byte length matches shape × dtype.
        for (v, b) in dst.iter_mut().zip(view.data().chunks_exact(4)) {
            *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
    }
    if let Some((name, index, value)) = first_non_finite_tensor(params.tensors()) {
        return Err(ParamsError::NonFinite { name, index, value }.into());
    }
    Ok((params, meta))
}

/// Reads and checks the metadata block.
fn parse_meta(
    metadata: Option<&HashMap<String, String>>,
) -> Result<WeightFileMeta, WeightFileError> {
    let m = metadata.ok_or(WeightFileError::NoMetadata)?;
    let format = metadata::text(m, key::FORMAT)?;
    if format != FORMAT_VERSION {
        return Err(WeightFileError::WrongFormat(format.to_string()));
    }
    let channels = metadata::text(m, key::CHANNELS)?;
    if channels != CHANNEL_ORDER {
        return Err(WeightFileError::WrongChannelOrder(channels.to_string()));
    }
    let grid = metadata::grid(m)?;
    grid.validate().map_err(ParamsError::from)?;
    // Files written before the entry existed were trained with the plain loss.
    let positive_weight = match m.contains_key(key::POSITIVE_WEIGHT) {
        true => metadata::value(m, key::POSITIVE_WEIGHT)?,
        false => 1.0,
    };
    check_positive_weight(positive_weight)?;
    // Likewise, files written before this entry used the official rule.
    let target_occupied = match m.get(key::TARGET_OCCUPIED) {
        None => TargetOccupied::Official,
        Some(name) => TargetOccupied::from_name(name).ok_or_else(|| MetadataError::Bad {
            key: key::TARGET_OCCUPIED,
            value: name.to_string(),
            expected: "occupied rule (official or behind)",
        })?,
    };
    Ok(WeightFileMeta {
        target_occupied,
        iteration: metadata::value(m, key::ITERATION)?,
        loss: metadata::value(m, key::LOSS)?,
        seed: metadata::value(m, key::SEED)?,
        positive_weight,
        grid,
        note: m.get(key::NOTE).cloned().unwrap_or_default(),
    })
}

/// A loss weight must be positive and finite; saving checks it as loading does.
fn check_positive_weight(positive_weight: f32) -> Result<(), MetadataError> {
    if crate::loss::is_loss_weight(positive_weight) {
        return Ok(());
    }
    Err(MetadataError::Bad {
        key: key::POSITIVE_WEIGHT,
        value: positive_weight.to_string(),
        expected: "positive, finite weight",
    })
}

/// The shipped default weights (`weights/default.safetensors` at the
/// repository root), compiled into every binary so that a deployed filter
/// needs no file beside it. They are trained unsupervised; how, and with
/// which command, is in their `note` metadata and in docs/TRAINING-LOG.md#the-shipped-recipe.
pub const DEFAULT_WEIGHTS: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../weights/default.safetensors"
));

/// The people-indoor weights (`weights/people-indoor.safetensors`), for the
/// simulator's `--world people-indoor` on its 80x80 grid of 0.2 m cells;
/// compiled in like [`DEFAULT_WEIGHTS`] so `deeptrack demo --world
/// people-indoor` needs no file either. How they were trained is in their
/// `note` metadata.
pub const PEOPLE_INDOOR_WEIGHTS: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../weights/people-indoor.safetensors"
));

/// A weight file compiled into every binary, which every flag that takes a
/// weight file accepts by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BuiltIn {
    /// The name a command line gives it (`--weights NAME`).
    pub name: &'static str,
    /// Its file in the repository, for reports.
    pub file: &'static str,
    /// The file's bytes.
    pub bytes: &'static [u8],
}

impl BuiltIn {
    /// The shipped default weights ([`DEFAULT_WEIGHTS`]).
    pub const DEFAULT: BuiltIn = BuiltIn {
        name: "default",
        file: "weights/default.safetensors",
        bytes: DEFAULT_WEIGHTS,
    };
    /// The people-indoor weights ([`PEOPLE_INDOOR_WEIGHTS`]).
    pub const PEOPLE_INDOOR: BuiltIn = BuiltIn {
        name: "people-indoor",
        file: "weights/people-indoor.safetensors",
        bytes: PEOPLE_INDOOR_WEIGHTS,
    };

    /// Loads the embedded file.
    pub fn load(&self) -> Result<(Params, WeightFileMeta), WeightFileError> {
        load_bytes(self.bytes)
    }

    /// How reports name it.
    pub fn describe(&self) -> String {
        format!(
            "the built-in {} weights ({}, embedded)",
            self.name, self.file
        )
    }
}

/// Every built-in weight file, in the order `--help` lists them.
pub const BUILT_IN: [BuiltIn; 2] = [BuiltIn::DEFAULT, BuiltIn::PEOPLE_INDOOR];

/// The built-in names as the flags' `--help` spells them
/// (`--weights default|people-indoor|PATH`); a test keeps it equal to
/// [`BUILT_IN`]'s names.
pub const BUILT_IN_NAMES: &str = "default|people-indoor";

/// A weight file as a command line names it: a built-in one or a path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightsArg<'a> {
    /// One of [`BUILT_IN`].
    BuiltIn(BuiltIn),
    /// A file on disk.
    File(&'a Path),
}

impl WeightsArg<'_> {
    /// Loads the weights; a file's errors name it.
    pub fn load(&self) -> Result<(Params, WeightFileMeta), WeightFileError> {
        match self {
            WeightsArg::BuiltIn(b) => b.load(),
            WeightsArg::File(path) => load(path),
        }
    }

    /// How reports name the weights: the built-in's description or the path.
    pub fn describe(&self) -> String {
        match self {
            WeightsArg::BuiltIn(b) => b.describe(),
            WeightsArg::File(path) => path.display().to_string(),
        }
    }
}

/// What a `--weights`/`--init-weights` value names, the one rule every tool
/// uses: **a built-in name always means the built-in file**, even when a file
/// of that name exists in the working directory (write `./default` for
/// that file). So a command means the same weights wherever it is run: a
/// stray file called `default` cannot change what a deployed filter runs,
/// and `trainer_process --init-weights default` keeps meaning the shipped
/// weights, as it always has.
pub fn resolve(arg: &Path) -> WeightsArg<'_> {
    BUILT_IN
        .iter()
        .find(|b| arg.as_os_str() == b.name)
        .map_or(WeightsArg::File(arg), |b| WeightsArg::BuiltIn(*b))
}

/// Loads the weights `arg` names ([`resolve`]).
pub fn load_arg(arg: &Path) -> Result<(Params, WeightFileMeta), WeightFileError> {
    resolve(arg).load()
}

/// Loads [`DEFAULT_WEIGHTS`].
pub fn load_default() -> Result<(Params, WeightFileMeta), WeightFileError> {
    BuiltIn::DEFAULT.load()
}

#[cfg(test)]
mod built_in_tests {
    use super::*;

    #[test]
    fn the_help_spelling_lists_every_built_in_name() {
        let names: Vec<&str> = BUILT_IN.iter().map(|b| b.name).collect();
        assert_eq!(BUILT_IN_NAMES, names.join("|"));
    }

    #[test]
    fn every_built_in_loads_and_is_named_by_itself() {
        for b in BUILT_IN {
            let (params, meta) = b.load().unwrap_or_else(|e| panic!("{}: {e}", b.name));
            assert_eq!(resolve(Path::new(b.name)), WeightsArg::BuiltIn(b));
            let (named, named_meta) = load_arg(Path::new(b.name)).unwrap();
            assert_eq!((named, named_meta), (params, meta));
        }
        assert_ne!(
            BuiltIn::DEFAULT.load().unwrap().1.grid,
            BuiltIn::PEOPLE_INDOOR.load().unwrap().1.grid,
            "two built-ins, two grids"
        );
    }

    #[test]
    fn a_name_wins_over_a_file_of_that_name_and_other_values_are_paths() {
        // A file called `default` (here, in a directory) is reached by a path
        // that is not exactly the name.
        let dir = std::env::temp_dir().join(format!("weights-names-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("default");
        std::fs::write(&file, b"not weights").unwrap();
        let cwd_relative = Path::new("./default");
        assert_eq!(resolve(cwd_relative), WeightsArg::File(cwd_relative));
        assert_eq!(resolve(&file), WeightsArg::File(&file));
        assert!(load_arg(&file).unwrap_err().to_string().contains("default"));
        assert_eq!(
            resolve(Path::new("default")),
            WeightsArg::BuiltIn(BuiltIn::DEFAULT)
        );
        for other in ["Default", "people_indoor", "default.safetensors", ""] {
            assert_eq!(
                resolve(Path::new(other)),
                WeightsArg::File(Path::new(other))
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
