//! Grid geometry and the frames it relates.
//!
//! Frames, named the way the transforms between them are named (`a_from_b`
//! maps coordinates in frame `b` to frame `a`):
//!
//! * **robot** — metres, ROS convention (REP 103): origin at the scanner,
//!   `+x` forward, `+y` left, angles counter-clockwise from `+x`. The robot is
//!   static in the paper's scenario, so the simulator's world frame *is* the
//!   robot frame.
//! * **cell** — integer `(row, col)` indices into a `height × width` grid.
//!   Rows count from the top; `+x` (forward) points up the grid (towards row
//!   0) and `+y` (left) points towards column 0. The robot sits at the centre
//!   of cell `(robot_row, robot_col)`, by default `(45, 25)` of a 50×50 grid:
//!   rows 0–44 lie ahead of it, rows 46–49 behind.

use glam::Vec2;
use thiserror::Error;

/// `angle` (radians) in `(−π, π]`: the rotation between two headings, the
/// short way round.
pub fn wrap_angle(angle: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    PI - (PI - angle).rem_euclid(TAU)
}

/// Largest grid side any message can carry (see [`crate::msg`]).
pub const MAX_GRID_SIDE: usize = 128;
/// Largest number of cells any message can carry.
pub const MAX_CELLS: usize = MAX_GRID_SIDE * MAX_GRID_SIDE;

/// The size, resolution and robot placement of the grid.
///
/// The network is fully convolutional, so any size up to [`MAX_GRID_SIDE`]
/// works; the defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridSpec {
    /// Number of columns (cells along `-y`).
    pub width: usize,
    /// Number of rows (cells along `-x`).
    pub height: usize,
    /// Side of one square cell, metres.
    pub resolution: f32,
    /// Row of the cell whose centre is the robot.
    pub robot_row: usize,
    /// Column of the cell whose centre is the robot.
    pub robot_col: usize,
}

impl Default for GridSpec {
    fn default() -> Self {
        Self {
            width: 50,
            height: 50,
            resolution: 1.0,
            robot_row: 45,
            robot_col: 25,
        }
    }
}

/// Why a [`GridSpec`] is unusable.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GridSpecError {
    /// Width or height is zero or larger than [`MAX_GRID_SIDE`].
    #[error(
        "Unable to use a {width}x{height} grid since each side must be within 1..={MAX_GRID_SIDE}"
    )]
    BadSize { width: usize, height: usize },
    /// The resolution is not a positive finite number.
    #[error("Unable to use a grid resolution of {0} m since it must be positive and finite")]
    BadResolution(f32),
    /// The robot cell lies outside the grid.
    #[error(
        "Unable to place the robot at cell (row {row}, col {col}) since the grid is {width}x{height}"
    )]
    RobotOutside {
        row: usize,
        col: usize,
        width: usize,
        height: usize,
    },
}

impl GridSpec {
    /// Checks the invariants every consumer relies on.
    pub fn validate(&self) -> Result<(), GridSpecError> {
        if self.width == 0
            || self.height == 0
            || self.width > MAX_GRID_SIDE
            || self.height > MAX_GRID_SIDE
        {
            return Err(GridSpecError::BadSize {
                width: self.width,
                height: self.height,
            });
        }
        if !(self.resolution.is_finite() && self.resolution > 0.0) {
            return Err(GridSpecError::BadResolution(self.resolution));
        }
        if self.robot_row >= self.height || self.robot_col >= self.width {
            return Err(GridSpecError::RobotOutside {
                row: self.robot_row,
                col: self.robot_col,
                width: self.width,
                height: self.height,
            });
        }
        Ok(())
    }

    /// Number of cells, `width * height`.
    pub fn cells(&self) -> usize {
        self.width * self.height
    }

    /// Row-major index of a cell.
    #[inline]
    pub fn index(&self, row: usize, col: usize) -> usize {
        row * self.width + col
    }

    /// The centre of cell `(row, col)` in the robot frame, metres.
    #[inline]
    pub fn robot_from_cell(&self, row: usize, col: usize) -> Vec2 {
        Vec2::new(
            (self.robot_row as f32 - row as f32) * self.resolution,
            (self.robot_col as f32 - col as f32) * self.resolution,
        )
    }

    /// The cell containing a point given in the robot frame, if it is on the grid.
    #[inline]
    pub fn cell_from_robot(&self, point_in_robot: Vec2) -> Option<(usize, usize)> {
        let row = (self.robot_row as f32 + 0.5 - point_in_robot.x / self.resolution).floor();
        let col = (self.robot_col as f32 + 0.5 - point_in_robot.y / self.resolution).floor();
        if row < 0.0 || col < 0.0 || row >= self.height as f32 || col >= self.width as f32 {
            return None;
        }
        Some((row as usize, col as usize))
    }

    /// Distance from the robot to the farthest cell corner, metres: a scanner
    /// whose `range_max` reaches this sees every cell of the grid.
    pub fn max_corner_distance(&self) -> f32 {
        let res = self.resolution;
        let ahead = (self.robot_row as f32 + 0.5) * res;
        let behind = (self.height as f32 - self.robot_row as f32 - 0.5) * res;
        let right = (self.width as f32 - self.robot_col as f32 - 0.5) * res;
        let left = (self.robot_col as f32 + 0.5) * res;
        let dx = ahead.max(behind);
        let dy = right.max(left);
        (dx * dx + dy * dy).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_cell_is_the_origin() {
        let g = GridSpec::default();
        assert_eq!(g.robot_from_cell(45, 25), Vec2::ZERO);
        assert_eq!(g.cell_from_robot(Vec2::ZERO), Some((45, 25)));
    }

    #[test]
    fn forward_is_up_and_left_is_towards_column_zero() {
        let g = GridSpec::default();
        assert_eq!(g.cell_from_robot(Vec2::new(10.0, 0.0)), Some((35, 25)));
        assert_eq!(g.cell_from_robot(Vec2::new(0.0, 3.0)), Some((45, 22)));
        assert_eq!(g.cell_from_robot(Vec2::new(-6.0, 0.0)), None);
    }

    #[test]
    fn cell_round_trip_over_the_whole_grid() {
        let g = GridSpec {
            width: 31,
            height: 17,
            resolution: 0.25,
            robot_row: 9,
            robot_col: 3,
        };
        g.validate().unwrap();
        for row in 0..g.height {
            for col in 0..g.width {
                assert_eq!(
                    g.cell_from_robot(g.robot_from_cell(row, col)),
                    Some((row, col))
                );
            }
        }
    }

    #[test]
    fn invalid_specs_are_named() {
        let mut g = GridSpec {
            robot_row: 50,
            ..GridSpec::default()
        };
        assert!(g.validate().unwrap_err().to_string().contains("robot"));
        g = GridSpec {
            width: 0,
            ..GridSpec::default()
        };
        assert!(matches!(g.validate(), Err(GridSpecError::BadSize { .. })));
        g = GridSpec {
            resolution: f32::NAN,
            ..GridSpec::default()
        };
        assert!(matches!(g.validate(), Err(GridSpecError::BadResolution(_))));
    }
}
