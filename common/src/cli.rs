//! Command-line pieces every process spells the same way.

use crate::geometry::{GridSpec, GridSpecError};
use crate::sim::{ScannerConfig, ShapeMode, SimConfig};

/// Grid geometry flags (defaults: the paper's 50×50 grid of 1 m cells, robot
/// at row 45, column 25).
#[derive(Debug, Clone, clap::Args)]
pub struct GridArgs {
    /// Grid width in cells.
    #[arg(long, default_value_t = 50)]
    pub grid_width: usize,
    /// Grid height in cells.
    #[arg(long, default_value_t = 50)]
    pub grid_height: usize,
    /// Cell side in metres.
    #[arg(long, default_value_t = 1.0)]
    pub resolution: f32,
    /// Row of the robot's cell (rows count from the top; forward is up).
    #[arg(long, default_value_t = 45)]
    pub robot_row: usize,
    /// Column of the robot's cell.
    #[arg(long, default_value_t = 25)]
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

/// The simulated world's flags, spelled the same by `sim_process`, the
/// trainer's simulator source and the launcher's `eval`/`render`.
#[derive(Debug, Clone, clap::Args)]
pub struct WorldArgs {
    /// Object shapes: circles (the paper), axis-aligned squares, or both.
    #[arg(long, value_enum, default_value_t = ShapeMode::Circle)]
    pub shape: ShapeMode,
    /// Probability in [0, 1] that a beam returns a uniformly random range
    /// (paper: 0.01).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub noise: f32,
    /// Fewest objects in the world; below it, arrivals are forced.
    #[arg(long, default_value_t = 2)]
    pub min_objects: usize,
    /// Most objects in the world (at most 32).
    #[arg(long, default_value_t = 12)]
    pub max_objects: usize,
}

impl WorldArgs {
    /// The simulator configuration on `grid` with `scanner` (its noise set
    /// from `--noise`), not yet validated: each caller names the flag at
    /// fault its own way.
    pub fn sim_config(&self, grid: GridSpec, scanner: ScannerConfig) -> SimConfig {
        SimConfig {
            grid,
            shape: self.shape,
            min_objects: self.min_objects,
            max_objects: self.max_objects,
            scanner: ScannerConfig {
                noise: self.noise,
                ..scanner
            },
            ..SimConfig::default()
        }
    }
}
