//! The ground-truth occupancy raster.
//!
//! **Rule:** a cell is occupied (1) iff its *centre* lies strictly inside at
//! least one object; otherwise it is free (0). A centre exactly on an
//! object's boundary counts as outside. This is the same point-sampling a
//! scanner beam through the cell centre would agree with, and it makes the
//! raster of a shape independent of the other shapes around it.
//!
//! Static structure (walls and boxes) is rasterised by its own rule, once
//! per episode ([`crate::structure::rasterise_structure`]: cells a wall
//! touches, and box interiors), and the movers are drawn on top.
//!
//! Only the cells inside each object's bounding box (in cells) are tested,
//! so the cost is one clear of the grid plus the objects' areas.

use super::BufferTooSmall;
use super::world::Object;
use common::geometry::GridSpec;

/// Writes the `height × width` row-major raster of `objects` on `grid` into
/// the first `grid.cells()` entries of `cells`.
pub fn rasterise_into(
    grid: &GridSpec,
    objects: &[Object],
    cells: &mut [u8],
) -> Result<(), BufferTooSmall> {
    let out = prefix(grid, cells)?;
    out.fill(0);
    draw_objects(grid, objects, out);
    Ok(())
}

/// As [`rasterise_into`], on top of the static structure's raster
/// `structure_cells` (see [`crate::structure::rasterise_structure`]) instead
/// of an empty grid.
pub fn rasterise_onto(
    grid: &GridSpec,
    structure_cells: &[u8],
    objects: &[Object],
    cells: &mut [u8],
) -> Result<(), BufferTooSmall> {
    let out = prefix(grid, cells)?;
    out.copy_from_slice(&structure_cells[..out.len()]);
    draw_objects(grid, objects, out);
    Ok(())
}

fn prefix<'a>(grid: &GridSpec, cells: &'a mut [u8]) -> Result<&'a mut [u8], BufferTooSmall> {
    let (needed, got) = (grid.cells(), cells.len());
    cells
        .get_mut(..needed)
        .ok_or(BufferTooSmall { needed, got })
}

/// Sets the cells whose centre lies inside an object.
fn draw_objects(grid: &GridSpec, objects: &[Object], out: &mut [u8]) {
    for object in objects {
        let reach = object.bounding_radius();
        // Cell (row, col) has its centre at x = (robot_row - row)·res,
        // y = (robot_col - col)·res; widen by one cell against rounding.
        let Some((row_lo, row_hi)) = index_span(
            grid.robot_row,
            object.centre.x,
            reach,
            grid.resolution,
            grid.height,
        ) else {
            continue;
        };
        let Some((col_lo, col_hi)) = index_span(
            grid.robot_col,
            object.centre.y,
            reach,
            grid.resolution,
            grid.width,
        ) else {
            continue;
        };
        for row in row_lo..=row_hi {
            for col in col_lo..=col_hi {
                if object.contains(grid.robot_from_cell(row, col)) {
                    out[grid.index(row, col)] = 1;
                }
            }
        }
    }
}

/// The indices `k` in `0..len` whose coordinate `(robot - k)·res` may lie
/// within `reach` of `centre`, widened by one on each side; `None` if none.
pub(crate) fn index_span(
    robot: usize,
    centre: f32,
    reach: f32,
    res: f32,
    len: usize,
) -> Option<(usize, usize)> {
    let lo = (robot as f32 - (centre + reach) / res).floor() - 1.0;
    let hi = (robot as f32 - (centre - reach) / res).ceil() + 1.0;
    if hi < 0.0 || lo > (len - 1) as f32 {
        return None;
    }
    Some((lo.max(0.0) as usize, hi.min((len - 1) as f32) as usize))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn span_clips_to_the_grid() {
        assert_eq!(index_span(45, 0.0, 1.0, 1.0, 50), Some((43, 47)));
        assert_eq!(index_span(45, -3.0, 1.0, 1.0, 50), Some((46, 49)));
        assert_eq!(index_span(45, -60.0, 2.0, 1.0, 50), None);
        assert_eq!(index_span(45, 60.0, 2.0, 1.0, 50), None);
    }
}
