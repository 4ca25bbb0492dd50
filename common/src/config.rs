//! One configuration file for a deployment: `--config FILE` on every role
//! (`filter_process`, `trainer_process`, `sim_process`) and on `deeptrack
//! demo`, which hands it on to the roles it starts.
//!
//! The file is TOML with a section per concern (docs/deploy/real-scanner.toml
//! is the example for a real scanner):
//!
//! | section | keys | flags they stand for |
//! |---|---|---|
//! | `[pipeline]` | `instance`, `iox2-prefix`, `weights` | `--instance` (the scan topic is `deeptrack/<instance>/scan`), `--iox2-prefix`, the filter's and the demo's `--weights`, the trainer's `--init-weights` |
//! | `[grid]` | `width`, `height`, `resolution`, `robot-row`, `robot-col` | `--grid-width`, `--grid-height`, `--resolution`, `--robot-row`, `--robot-col` |
//! | `[scanner]` | `rate-hz` | `sim_process --rate-hz`, `deeptrack demo --rate-hz` |
//! | `[filter]` | `core`, `core-optional`, `budget-ms`, `wait`, `fifo-priority`, `predict-ahead` | the filter's flags of those names |
//! | `[trainer]` | `core`, `core-optional` | the trainer's flags of those names |
//!
//! Precedence: a flag given wins over the file (an environment variable a
//! flag reads, `DEEPTRACK_INSTANCE`, counts as the flag), the file over the
//! built-in default. That is done by making the file's values the command's
//! defaults before clap parses ([`parse`]), so every value still goes
//! through the flag's own parser and validation, and `--help` shows the
//! file's values as the defaults. An unknown section or key, or a value of
//! the wrong type, is an error naming the file, the key and its line: a
//! misspelt `budget-ms` silently ignored would run a deployment on the
//! default budget.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use thiserror::Error;

/// The `--config FILE` flag, flattened into each role's command line (its
/// value is read before parsing, see [`parse`]).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ConfigArgs {
    /// Deployment configuration file (TOML, e.g. docs/deploy/real-scanner.toml):
    /// its values replace the defaults, flags given replace its values.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// A deployment's configuration file ([module docs](self)).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct DeploymentConfig {
    #[serde(default)]
    pub pipeline: PipelineSection,
    #[serde(default)]
    pub grid: GridSection,
    #[serde(default)]
    pub scanner: ScannerSection,
    #[serde(default)]
    pub filter: FilterSection,
    #[serde(default)]
    pub trainer: TrainerSection,
}

/// `[pipeline]`: which pipeline the processes join and the weights it runs.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct PipelineSection {
    pub instance: Option<String>,
    pub iox2_prefix: Option<String>,
    /// A built-in name or a weight file (relative to the working directory,
    /// as on the command line).
    pub weights: Option<String>,
}

/// `[grid]`: the grid geometry.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct GridSection {
    pub width: Option<usize>,
    pub height: Option<usize>,
    pub resolution: Option<f32>,
    pub robot_row: Option<usize>,
    pub robot_col: Option<usize>,
}

/// `[scanner]`: the scan stream.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ScannerSection {
    pub rate_hz: Option<f64>,
}

/// `[filter]`: the real-time filter.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct FilterSection {
    pub core: Option<usize>,
    pub core_optional: Option<bool>,
    pub budget_ms: Option<f64>,
    pub wait: Option<String>,
    pub fifo_priority: Option<i32>,
    pub predict_ahead: Option<u32>,
}

/// `[trainer]`: the trainer.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct TrainerSection {
    pub core: Option<usize>,
    pub core_optional: Option<bool>,
}

/// The command lines a configuration file applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Filter,
    Trainer,
    Sim,
    /// `deeptrack demo` (the `demo` subcommand of the launcher).
    Demo,
}

/// Why a configuration file cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("Unable to read the configuration file {} since {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file is not TOML, or holds an unknown section or key, or a value
    /// of the wrong type; `key` and `line` say where.
    #[error("Unable to use the configuration file {} since {key} (line {line}) is invalid: {message}", path.display())]
    Invalid {
        path: PathBuf,
        key: String,
        line: usize,
        message: String,
    },
}

impl DeploymentConfig {
    /// Reads and checks the file at `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text).map_err(|e| invalid(path, &text, &e))
    }

    /// Parses the text of a configuration file.
    pub fn from_toml(text: &str) -> Result<Self, toml::de::Error> {
        toml::from_str(text)
    }

    /// The file's values for `role`'s command line, as `(argument id,
    /// value)`: the ids are clap's (the field names of the role's flags).
    pub fn defaults_for(&self, role: Role) -> Vec<(&'static str, String)> {
        let (p, g, f, t) = (&self.pipeline, &self.grid, &self.filter, &self.trainer);
        let ipc = [
            ("instance", text(&p.instance)),
            ("iox2_prefix", text(&p.iox2_prefix)),
        ];
        let grid = [
            ("grid_width", text(&g.width)),
            ("grid_height", text(&g.height)),
            ("resolution", text(&g.resolution)),
            ("robot_row", text(&g.robot_row)),
            ("robot_col", text(&g.robot_col)),
        ];
        let weights = text(&p.weights);
        let rate_hz = text(&self.scanner.rate_hz);
        let entries: Vec<(&'static str, Option<String>)> = match role {
            Role::Filter => ipc
                .into_iter()
                .chain(grid)
                .chain([
                    ("weights", weights),
                    ("core", text(&f.core)),
                    ("core_optional", text(&f.core_optional)),
                    ("budget_ms", text(&f.budget_ms)),
                    ("wait", text(&f.wait)),
                    ("fifo_priority", text(&f.fifo_priority)),
                    ("predict_ahead", text(&f.predict_ahead)),
                ])
                .collect(),
            Role::Trainer => ipc
                .into_iter()
                .chain(grid)
                .chain([
                    ("init_weights", weights),
                    ("core", text(&t.core)),
                    ("core_optional", text(&t.core_optional)),
                ])
                .collect(),
            Role::Sim => ipc
                .into_iter()
                .chain(grid)
                .chain([("rate_hz", rate_hz)])
                .collect(),
            // The demo picks its own iceoryx2 prefix and takes its grid
            // from the weights; the roles it starts read the rest.
            Role::Demo => vec![
                ("instance", p.instance.clone()),
                ("weights", weights),
                ("rate_hz", rate_hz),
            ],
        };
        entries
            .into_iter()
            .filter_map(|(id, value)| Some((id, value?)))
            .collect()
    }

    /// `cmd` with the file's values for `role` as its defaults (the `demo`
    /// subcommand's, for [`Role::Demo`]).
    pub fn apply(&self, cmd: clap::Command, role: Role) -> clap::Command {
        let set = |cmd: clap::Command| {
            self.defaults_for(role)
                .into_iter()
                .fold(cmd, |cmd, (id, value)| {
                    cmd.mut_arg(id, |arg| arg.default_value(value))
                })
        };
        match role {
            Role::Demo => cmd.mut_subcommand("demo", set),
            _ => set(cmd),
        }
    }
}

/// An optional value as a command line spells it.
fn text<T: ToString>(value: &Option<T>) -> Option<String> {
    value.as_ref().map(ToString::to_string)
}

/// The `--config` value on a command line, if any (`--config FILE` or
/// `--config=FILE`, before a `--`).
pub fn config_arg(args: &[OsString]) -> Option<PathBuf> {
    let mut args = args.iter().take_while(|a| *a != "--");
    while let Some(arg) = args.next() {
        if arg == "--config" {
            return args.next().map(PathBuf::from);
        }
        if let Some(value) = arg.to_str().and_then(|a| a.strip_prefix("--config=")) {
            return Some(PathBuf::from(value));
        }
    }
    None
}

/// Parses `args` (the first is the program name) as `P`, the values of the
/// `--config` file, if one is given, standing in for the defaults of
/// `role`'s flags. clap's own errors (and `--help`) exit as
/// [`clap::Parser::parse_from`] does; the file's are returned.
pub fn parse<P: clap::Parser>(
    args: impl IntoIterator<Item = impl Into<OsString>>,
    role: Role,
) -> Result<P, ConfigError> {
    let args: Vec<OsString> = args.into_iter().map(Into::into).collect();
    let mut cmd = P::command();
    if let Some(path) = config_arg(&args) {
        cmd = DeploymentConfig::load(&path)?.apply(cmd, role);
    }
    let matches = cmd.get_matches_from(args);
    Ok(P::from_arg_matches(&matches).unwrap_or_else(|e| e.exit()))
}

/// A TOML error as [`ConfigError::Invalid`]: the key is the dotted path of
/// the line the error points at (`filter.budget-ms`, or the section of a
/// `[section]` line), its line counted from 1.
fn invalid(path: &Path, text: &str, e: &toml::de::Error) -> ConfigError {
    let at = e.span().map_or(0, |s| s.start).min(text.len());
    let line = text[..at].matches('\n').count() + 1;
    let line_text = text.lines().nth(line - 1).unwrap_or_default().trim();
    let section = text[..at]
        .lines()
        .rev()
        .map(str::trim)
        .find_map(|l| l.strip_prefix('[')?.strip_suffix(']'))
        .map(str::trim);
    let key = match line_text.split_once('=') {
        _ if line_text.starts_with('[') => line_text.trim_matches(['[', ']']).trim().to_string(),
        Some((key, _)) => match section {
            Some(section) => format!("{section}.{}", key.trim()),
            None => key.trim().to_string(),
        },
        None => format!("`{line_text}`"),
    };
    ConfigError::Invalid {
        path: path.to_path_buf(),
        key,
        line,
        message: e.message().trim().to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error_of(text: &str) -> String {
        let e = DeploymentConfig::from_toml(text).unwrap_err();
        invalid(Path::new("d.toml"), text, &e).to_string()
    }

    #[test]
    fn a_file_gives_each_role_its_own_defaults() {
        let c = DeploymentConfig::from_toml(
            "[pipeline]\ninstance = \"robot\"\nweights = \"people-indoor\"\n\
             [grid]\nresolution = 0.2\n[scanner]\nrate-hz = 7.5\n\
             [filter]\ncore = 1\nbudget-ms = 50\n[trainer]\ncore-optional = true\n",
        )
        .unwrap();
        let filter = c.defaults_for(Role::Filter);
        for pair in [
            ("instance", "robot"),
            ("weights", "people-indoor"),
            ("resolution", "0.2"),
            ("core", "1"),
            ("budget_ms", "50"),
        ] {
            assert!(
                filter.contains(&(pair.0, pair.1.to_string())),
                "{pair:?} {filter:?}"
            );
        }
        assert!(!filter.iter().any(|(id, _)| *id == "rate_hz"), "{filter:?}");
        let trainer = c.defaults_for(Role::Trainer);
        assert!(trainer.contains(&("init_weights", "people-indoor".into())));
        assert!(trainer.contains(&("core_optional", "true".into())));
        assert!(
            c.defaults_for(Role::Sim)
                .contains(&("rate_hz", "7.5".into()))
        );
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_the_key_and_line() {
        let e = error_of("[filter]\ncore = 0\nbudget = 5\n");
        assert!(e.starts_with("Unable to use the configuration file d.toml since filter.budget (line 3) is invalid: unknown field `budget`"), "{e}");
        let e = error_of("[pipeline]\ninstance = \"x\"\n\n[filtre]\ncore = 0\n");
        assert!(
            e.contains("since filtre (line 4) is invalid: unknown field `filtre`"),
            "{e}"
        );
        let e = error_of("[filter]\ncore = \"zero\"\n");
        assert!(
            e.contains("since filter.core (line 2) is invalid: invalid type: string"),
            "{e}"
        );
        let e = error_of("[grid]\nwidth = \n");
        assert!(e.contains("(line 2) is invalid"), "{e}");
    }

    #[test]
    fn the_config_flag_is_found_in_both_spellings_and_not_after_a_double_dash() {
        let os = |v: &[&str]| v.iter().map(OsString::from).collect::<Vec<_>>();
        assert_eq!(
            config_arg(&os(&["p", "--config", "a.toml"])),
            Some("a.toml".into())
        );
        assert_eq!(
            config_arg(&os(&["p", "--core", "1", "--config=b.toml"])),
            Some("b.toml".into())
        );
        assert_eq!(config_arg(&os(&["p", "--", "--config", "c.toml"])), None);
        assert_eq!(config_arg(&os(&["p"])), None);
    }
}
