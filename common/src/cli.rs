//! The grid flags every process spells the same way (the world's flags
//! live with the simulator: `simulator::cli`), and [`named_values!`](crate::named_values), the
//! one way a choice is spelled on command lines, in metadata and in messages.

use thiserror::Error;

use crate::geometry::{GridSpec, GridSpecError};

/// Grid geometry flags (defaults: the paper's 50×50 grid of 1 m cells, robot
/// at row 45, column 25).
#[derive(Debug, Clone, clap::Args)]
pub struct GridArgs {
    /// Grid width in cells.
    #[arg(long, allow_negative_numbers = true, default_value_t = 50)]
    pub grid_width: usize,
    /// Grid height in cells.
    #[arg(long, allow_negative_numbers = true, default_value_t = 50)]
    pub grid_height: usize,
    /// Cell side in metres.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1.0)]
    pub resolution: f32,
    /// Row of the robot's cell (rows count from the top; forward is up).
    #[arg(long, allow_negative_numbers = true, default_value_t = 45)]
    pub robot_row: usize,
    /// Column of the robot's cell.
    #[arg(long, allow_negative_numbers = true, default_value_t = 25)]
    pub robot_col: usize,
}

impl GridArgs {
    /// The validated grid.
    pub fn spec(&self) -> Result<GridSpec, GridSpecError> {
        let g = GridSpec {
            width: self.grid_width,
            height: self.grid_height,
            resolution: self.resolution,
            robot_row: self.robot_row,
            robot_col: self.robot_col,
        };
        g.validate()?;
        Ok(g)
    }
}

/// The same grid flags without defaults, for a process whose grid comes
/// from its weight file (the filter): each flag given replaces that value
/// of the file's grid, and a grid without flags is the file's.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct GridOverrideArgs {
    /// Grid width in cells [default: the weights' grid].
    #[arg(long, allow_negative_numbers = true)]
    pub grid_width: Option<usize>,
    /// Grid height in cells [default: the weights' grid].
    #[arg(long, allow_negative_numbers = true)]
    pub grid_height: Option<usize>,
    /// Cell side in metres [default: the weights' grid].
    #[arg(long, allow_negative_numbers = true)]
    pub resolution: Option<f32>,
    /// Row of the robot's cell (rows count from the top; forward is up)
    /// [default: the weights' grid].
    #[arg(long, allow_negative_numbers = true)]
    pub robot_row: Option<usize>,
    /// Column of the robot's cell [default: the weights' grid].
    #[arg(long, allow_negative_numbers = true)]
    pub robot_col: Option<usize>,
}

impl GridOverrideArgs {
    /// `base` with every given flag applied, validated.
    pub fn spec(&self, base: GridSpec) -> Result<GridSpec, GridSpecError> {
        let g = GridSpec {
            width: self.grid_width.unwrap_or(base.width),
            height: self.grid_height.unwrap_or(base.height),
            resolution: self.resolution.unwrap_or(base.resolution),
            robot_row: self.robot_row.unwrap_or(base.robot_row),
            robot_col: self.robot_col.unwrap_or(base.robot_col),
        };
        g.validate()?;
        Ok(g)
    }
}

/// The core a process's hot thread is pinned to. A real-time process asked
/// for a core it cannot have refuses to start: running unpinned, it would
/// share a core with whatever else runs and miss deadlines it was deployed
/// to meet, and a warning in a log is easily missed. `--core-optional` is
/// the explicit "unpinned is fine" (a laptop, a test machine).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CoreArgs {
    /// Core to pin the hot thread to; a core this machine lacks is an
    /// error unless --core-optional.
    #[arg(long, allow_negative_numbers = true)]
    pub core: Option<usize>,
    /// Run unpinned, with a warning, when --core names a core this process
    /// cannot have.
    #[arg(long)]
    pub core_optional: bool,
}

/// Why a `--core` is refused ([`CoreArgs::check`]).
#[derive(Debug, Error)]
pub enum CoreError {
    /// The core is not one this process may run on.
    #[error(
        "Unable to pin to --core {core} since this machine has cores {available:?}; pass --core-optional to run unpinned"
    )]
    Missing { core: usize, available: Vec<usize> },
}

impl CoreArgs {
    /// The core to pin to, refused up front when this process cannot have
    /// it (unless `--core-optional`: then the pinning itself reports it
    /// and the thread runs unpinned).
    pub fn check(&self) -> Result<Option<usize>, CoreError> {
        let Some(core) = self.core else {
            return Ok(None);
        };
        let available = runtime::rt::core_ids();
        if self.core_optional || available.contains(&core) {
            return Ok(Some(core));
        }
        Err(CoreError::Missing { core, available })
    }
}

/// The flags a grid error is about, as a message names them
/// (`--grid-width/--grid-height`, `--resolution`, `--robot-row/--robot-col`).
pub fn grid_flags(e: &GridSpecError) -> &'static str {
    match e {
        GridSpecError::BadSize { .. } => "--grid-width/--grid-height",
        GridSpecError::BadResolution(_) => "--resolution",
        GridSpecError::RobotOutside { .. } => "--robot-row/--robot-col",
    }
}

/// clap, for [`named_values!`](crate::named_values) in crates that do not depend on it.
#[doc(hidden)]
pub use clap as __clap;

/// Declares a choice (a `Copy` enum of unit variants) whose every spelling
/// comes from one place: each variant's `=> "name"` is its `name()`, the value
/// clap accepts and lists in `--help`, what metadata, recipes and JSON
/// record, and what messages say; `from_name` reads it back. The variants'
/// doc comments are their `--help` text (one paragraph, its final period
/// dropped, as clap's derive does); a variant may carry a discriminant
/// (`Sim = 1 => "sim"`, for a wire value), and further attributes (a
/// `#[repr]`, more derives) pass through. So a concept spelled in a weight file
/// and on a command line can never drift apart.
///
/// ```
/// common::named_values! {
///     /// How a test runs.
///     pub enum Speed {
///         /// As fast as possible.
///         Fast => "fast",
///         /// Slowly.
///         Slow => "slow",
///     }
/// }
/// assert_eq!(Speed::Fast.name(), "fast");
/// assert_eq!(Speed::from_name("slow"), Some(Speed::Slow));
/// assert_eq!(Speed::ALL.len(), 2);
/// ```
#[macro_export]
macro_rules! named_values {
    (
        $(#[$meta:meta])*
        $vis:vis enum $ty:ident {
            $(
                $(#[doc = $doc:literal])*
                $variant:ident $(= $discriminant:literal)? => $name:literal
            ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        $vis enum $ty {
            $( $(#[doc = $doc])* $variant $(= $discriminant)?, )+
        }

        impl $ty {
            /// Every value, in declaration order (clap lists them so).
            pub const ALL: [$ty; [$(stringify!($variant)),+].len()] = [$($ty::$variant),+];

            /// The one spelling of this value: command line, metadata, messages.
            pub fn name(self) -> &'static str {
                match self {
                    $( $ty::$variant => $name, )+
                }
            }

            /// The value spelled `name` ([`Self::name`]), `None` for another spelling.
            pub fn from_name(name: &str) -> Option<$ty> {
                Self::ALL.into_iter().find(|v| v.name() == name)
            }

            /// The value's `--help` text: its doc comment.
            fn help(self) -> &'static str {
                let doc = match self {
                    $( $ty::$variant => concat!($($doc),*), )+
                };
                let doc = doc.trim();
                doc.strip_suffix('.').unwrap_or(doc)
            }
        }

        impl ::std::fmt::Display for $ty {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl $crate::cli::__clap::ValueEnum for $ty {
            fn value_variants<'a>() -> &'a [Self] {
                &Self::ALL
            }

            fn to_possible_value(&self) -> Option<$crate::cli::__clap::builder::PossibleValue> {
                let value = $crate::cli::__clap::builder::PossibleValue::new(self.name());
                Some(match self.help() {
                    "" => value,
                    help => value.help(help),
                })
            }
        }
    };
}

crate::named_values! {
    /// Whether a belief follows the scanner's motion (`--ego-motion`): the
    /// filter's step, the trainer's back-propagation and `render` alike.
    pub enum EgoMotionMode {
        /// Resample the belief into each posed scan's frame (scans without a
        /// pose are taken as not moving, so this changes nothing without
        /// poses).
        On => "on",
        /// Ignore the poses: the belief stays in the sensor frame, as if
        /// the scanner stood still.
        Off => "off",
    }
}
