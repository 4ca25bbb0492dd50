//! The weight file a tool runs: `--weights PATH`, or the shipped default
//! weights `weights/default.safetensors` of this repository.
//!
//! The default is read at run time from the source tree the binary was
//! built from ([`DEFAULT_WEIGHTS`]) rather than embedded, so that a
//! checkout without trained weights still builds; a missing file is
//! reported with the command that trains it.

use std::path::{Path, PathBuf};

use common::net::model::Params;
use common::weights::{self, WeightFileError, WeightFileMeta};
use thiserror::Error;

/// The shipped default weights, in the source tree of this build.
pub const DEFAULT_WEIGHTS: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/weights/default.safetensors");

/// The command that trains the default weights (from the repository root).
pub const TRAIN_COMMAND: &str =
    "cargo run --release -p trainer_process -- --out weights/default.safetensors";

/// Where weights came from.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsSource {
    pub path: PathBuf,
    pub meta: WeightFileMeta,
}

/// Why the weights cannot be loaded.
#[derive(Debug, Error)]
pub enum LoadWeightsError {
    /// No `--weights` was given and the default file does not exist.
    #[error(
        "Unable to load the default weights since {} does not exist: train them with `{TRAIN_COMMAND}` or pass --weights PATH",
        path.display()
    )]
    DefaultMissing { path: PathBuf },
    /// The file exists but is not a usable weight file.
    #[error(transparent)]
    File(#[from] WeightFileError),
}

/// Loads `path`, or [`DEFAULT_WEIGHTS`] if `None`.
pub fn load(path: Option<&Path>) -> Result<(Params, WeightsSource), LoadWeightsError> {
    let path = match path {
        Some(p) => p.to_path_buf(),
        None => {
            let default = PathBuf::from(DEFAULT_WEIGHTS);
            if !default.exists() {
                return Err(LoadWeightsError::DefaultMissing { path: default });
            }
            default
        }
    };
    let (params, meta) = weights::load(&path)?;
    Ok((params, WeightsSource { path, meta }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_default_names_the_path_and_the_training_command() {
        let e = LoadWeightsError::DefaultMissing {
            path: PathBuf::from(DEFAULT_WEIGHTS),
        }
        .to_string();
        assert!(e.contains(DEFAULT_WEIGHTS), "{e}");
        assert!(e.contains(TRAIN_COMMAND), "{e}");
        assert!(e.contains("--weights"), "{e}");
        assert!(DEFAULT_WEIGHTS.ends_with("/weights/default.safetensors"));
    }

    #[test]
    fn a_missing_file_is_a_read_error_naming_it() {
        let e = load(Some(Path::new("/nonexistent/w.safetensors")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/w.safetensors"), "{e}");
    }
}
