//! The safetensors `__metadata__` block (string → string) as weight files
//! and training checkpoints use it: required entries, parsed values, and the
//! grid, which both file kinds store under the same five keys.
//!
//! The file kinds wrap [`MetadataError`] in their own load errors, which
//! add what they know (a checkpoint's error names its path).

use std::collections::HashMap;
use std::str::FromStr;

use thiserror::Error;

use common::geometry::GridSpec;

/// The grid's keys: decimal integers, and the resolution in metres as Rust's
/// shortest round-trip decimal.
pub mod grid_key {
    pub const WIDTH: &str = "grid.width";
    pub const HEIGHT: &str = "grid.height";
    pub const RESOLUTION: &str = "grid.resolution";
    pub const ROBOT_ROW: &str = "grid.robot_row";
    pub const ROBOT_COL: &str = "grid.robot_col";
}

/// Why a metadata entry cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum MetadataError {
    /// A required entry is absent.
    #[error("the metadata entry `{0}` is missing")]
    Missing(&'static str),
    /// An entry does not parse as what it must hold.
    #[error("the metadata entry `{key}` = {value:?} is not a valid {expected}")]
    Bad {
        key: &'static str,
        value: String,
        expected: &'static str,
    },
}

/// Entry `key`, which must be present.
pub fn text<'m>(
    m: &'m HashMap<String, String>,
    key: &'static str,
) -> Result<&'m str, MetadataError> {
    m.get(key)
        .map(String::as_str)
        .ok_or(MetadataError::Missing(key))
}

/// Entry `key` parsed as a `T`.
pub fn value<T: FromStr>(
    m: &HashMap<String, String>,
    key: &'static str,
) -> Result<T, MetadataError> {
    let text = text(m, key)?;
    text.parse().map_err(|_| MetadataError::Bad {
        key,
        value: text.to_string(),
        expected: std::any::type_name::<T>(),
    })
}

/// The grid's entries, to be written beside a file's own.
pub fn grid_entries(grid: &GridSpec) -> [(&'static str, String); 5] {
    [
        (grid_key::WIDTH, grid.width.to_string()),
        (grid_key::HEIGHT, grid.height.to_string()),
        (grid_key::RESOLUTION, grid.resolution.to_string()),
        (grid_key::ROBOT_ROW, grid.robot_row.to_string()),
        (grid_key::ROBOT_COL, grid.robot_col.to_string()),
    ]
}

/// The grid the entries describe. Not validated: the caller reports an
/// invalid grid with its own error.
pub fn grid(m: &HashMap<String, String>) -> Result<GridSpec, MetadataError> {
    Ok(GridSpec {
        width: value(m, grid_key::WIDTH)?,
        height: value(m, grid_key::HEIGHT)?,
        resolution: value(m, grid_key::RESOLUTION)?,
        robot_row: value(m, grid_key::ROBOT_ROW)?,
        robot_col: value(m, grid_key::ROBOT_COL)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_spec() -> GridSpec {
        GridSpec {
            width: 50,
            height: 40,
            resolution: 0.1,
            robot_row: 39,
            robot_col: 25,
        }
    }

    fn entries(grid: &GridSpec) -> HashMap<String, String> {
        grid_entries(grid)
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect()
    }

    #[test]
    fn the_grid_round_trips_exactly() {
        let g = GridSpec {
            resolution: 0.1 + 0.2,
            ..grid_spec()
        };
        assert_eq!(grid(&entries(&g)).unwrap(), g);
    }

    #[test]
    fn each_missing_or_bad_grid_entry_is_named() {
        let g = grid_spec();
        for (key, _) in grid_entries(&g) {
            let mut m = entries(&g);
            m.remove(key);
            assert_eq!(grid(&m), Err(MetadataError::Missing(key)));
            m.insert(key.to_string(), "1.5x".to_string());
            let err = grid(&m).unwrap_err();
            assert!(
                matches!(&err, MetadataError::Bad { key: k, value, .. } if *k == key && value == "1.5x"),
                "{err}"
            );
            assert!(err.to_string().contains(key), "{err}");
        }
    }

    #[test]
    fn values_name_the_type_they_needed() {
        let m: HashMap<String, String> = [("n".to_string(), "-1".to_string())].into();
        let err = value::<u64>(&m, "n").unwrap_err();
        assert_eq!(
            err.to_string(),
            "the metadata entry `n` = \"-1\" is not a valid u64"
        );
        assert_eq!(value::<i64>(&m, "n"), Ok(-1));
        assert_eq!(text(&m, "m"), Err(MetadataError::Missing("m")));
    }
}
