//! The grid flags every process spells the same way (the world's flags
//! live with the simulator: `simulator::cli`).

use crate::geometry::{GridSpec, GridSpecError};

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
