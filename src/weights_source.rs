//! The weight file a tool runs: `--weights PATH`, or the shipped default
//! weights — `weights/default.safetensors`, compiled into every binary
//! ([`network::weight_file::DEFAULT_WEIGHTS`]), so the tools need no file beside
//! them.

use std::path::{Path, PathBuf};

use network::model::Params;
use network::weight_file::{self, WeightFileError, WeightFileMeta};

/// How the shipped weights are named in reports.
pub const DEFAULT_NAME: &str =
    "the shipped default weights (weights/default.safetensors, embedded)";

/// Where weights came from.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsSource {
    /// The file; `None` for the shipped default weights.
    pub path: Option<PathBuf>,
    pub meta: WeightFileMeta,
}

impl WeightsSource {
    /// The file's path, or [`DEFAULT_NAME`].
    pub fn name(&self) -> String {
        self.path
            .as_ref()
            .map_or(DEFAULT_NAME.to_string(), |p| p.display().to_string())
    }
}

/// Loads `path`, or the shipped default weights if `None`.
pub fn load(path: Option<&Path>) -> Result<(Params, WeightsSource), WeightFileError> {
    let (params, meta) = match path {
        Some(p) => weight_file::load(p)?,
        None => weight_file::load_default()?,
    };
    Ok((
        params,
        WeightsSource {
            path: path.map(Path::to_path_buf),
            meta,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_is_the_embedded_file() {
        let (params, source) = load(None).unwrap();
        let (embedded, meta) = weight_file::load_default().unwrap();
        assert_eq!(params, embedded);
        assert_eq!(source.meta, meta);
        assert_eq!(source.name(), DEFAULT_NAME);
    }

    #[test]
    fn a_missing_file_is_a_read_error_naming_it() {
        let e = load(Some(Path::new("/nonexistent/w.safetensors")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/w.safetensors"), "{e}");
    }
}
