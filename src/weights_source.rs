//! The weight file a tool runs: `--weights default|people-indoor|PATH`, or
//! the shipped default weights when none is given. The built-in files are
//! compiled into every binary ([`network::weight_file::BUILT_IN`]), so the
//! tools need no file beside them; a built-in name always means the
//! built-in ([`network::weight_file::resolve`], the rule every tool shares).

use std::path::{Path, PathBuf};

use network::model::Params;
use network::weight_file::{self, BuiltIn, WeightFileError, WeightFileMeta, WeightsArg};

/// Where weights came from: a file (`path`) or a built-in (`built_in`),
/// exactly one of them.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsSource {
    /// The file; `None` for a built-in.
    pub path: Option<PathBuf>,
    /// The built-in; `None` for a file.
    pub built_in: Option<BuiltIn>,
    pub meta: WeightFileMeta,
}

impl WeightsSource {
    /// The file's path, or the built-in's description.
    pub fn name(&self) -> String {
        self.arg().describe()
    }

    /// A short name for titles: the file's name, or `built-in NAME weights`.
    pub fn short_name(&self) -> String {
        match self.arg() {
            WeightsArg::File(p) => p.file_name().map_or_else(
                || p.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            ),
            WeightsArg::BuiltIn(b) => format!("built-in {} weights", b.name),
        }
    }

    fn arg(&self) -> WeightsArg<'_> {
        match &self.path {
            Some(p) => WeightsArg::File(p),
            None => WeightsArg::BuiltIn(self.built_in.unwrap_or(BuiltIn::DEFAULT)),
        }
    }
}

/// Loads the weights `arg` names, or the shipped default weights if `None`.
pub fn load(arg: Option<&Path>) -> Result<(Params, WeightsSource), WeightFileError> {
    let named = arg.map_or(WeightsArg::BuiltIn(BuiltIn::DEFAULT), weight_file::resolve);
    let (params, meta) = named.load()?;
    let (path, built_in) = match named {
        WeightsArg::BuiltIn(b) => (None, Some(b)),
        WeightsArg::File(p) => (Some(p.to_path_buf()), None),
    };
    Ok((
        params,
        WeightsSource {
            path,
            built_in,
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
        assert_eq!(source.name(), BuiltIn::DEFAULT.describe());
        assert_eq!(load(Some(Path::new("default"))).unwrap().1, source);
    }

    #[test]
    fn a_built_in_name_loads_the_built_in() {
        let (params, source) = load(Some(Path::new("people-indoor"))).unwrap();
        let (embedded, meta) = BuiltIn::PEOPLE_INDOOR.load().unwrap();
        assert_eq!((params, &source.meta), (embedded, &meta));
        assert_eq!(source.path, None);
        assert!(source.name().contains("people-indoor"), "{}", source.name());
        assert_eq!(source.short_name(), "built-in people-indoor weights");
    }

    #[test]
    fn a_missing_file_is_a_read_error_naming_it() {
        let e = load(Some(Path::new("/nonexistent/w.safetensors")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/w.safetensors"), "{e}");
    }
}
