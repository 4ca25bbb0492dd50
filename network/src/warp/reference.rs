//! The plain reference of the warp on `[C, H, W]` tensors, in `f64`,
//! computed from the transform alone (no plan, no snapping, no cell kinds):
//! the oracle the plan and every path are tested against.

use glam::DVec2;
use ndarray::{Array3, ArrayView3};

use super::SensorMotion;

/// The bilinear corners of the source of output cell `(row, col)` on an
/// `h × w` grid: `(Some((row, col)), weight)` for a corner on the grid,
/// `(None, weight)` for one outside it (which reads the initial belief).
fn corners(
    motion: &SensorMotion,
    (h, w): (usize, usize),
    row: usize,
    col: usize,
) -> [(Option<(usize, usize)>, f64); 4] {
    let p = motion
        .cell_prev_from_cell_now()
        .transform_point2(DVec2::new(row as f64, col as f64));
    let (r0, c0) = (p.x.floor(), p.y.floor());
    let (fr, fc) = (p.x - r0, p.y - c0);
    let corner = |dr: f64, dc: f64, weight: f64| {
        let (r, c) = (r0 + dr, c0 + dc);
        let on_grid = r >= 0.0 && c >= 0.0 && r < h as f64 && c < w as f64;
        (on_grid.then_some((r as usize, c as usize)), weight)
    };
    [
        corner(0.0, 0.0, (1.0 - fr) * (1.0 - fc)),
        corner(0.0, 1.0, (1.0 - fr) * fc),
        corner(1.0, 0.0, fr * (1.0 - fc)),
        corner(1.0, 1.0, fr * fc),
    ]
}

/// The previous belief `src` resampled into the current frame, `initial`
/// (`b_0`, same shape) where a corner falls outside the grid.
///
/// # Panics
/// If the shapes differ.
pub fn warp(motion: &SensorMotion, src: ArrayView3<f32>, initial: ArrayView3<f32>) -> Array3<f32> {
    assert_eq!(src.dim(), initial.dim(), "warp: src and initial shapes");
    let (channels, h, w) = src.dim();
    Array3::from_shape_fn((channels, h, w), |(ch, row, col)| {
        corners(motion, (h, w), row, col)
            .into_iter()
            .map(|(corner, weight)| {
                let v = match corner {
                    Some((r, c)) => src[[ch, r, c]],
                    None => initial[[ch, row, col]],
                };
                weight * f64::from(v)
            })
            .sum::<f64>() as f32
    })
}

/// The transpose of [`warp`]: from the gradient of the warped belief, the
/// gradients of the previous belief and of the initial belief.
#[cfg(feature = "backward")]
pub fn warp_adjoint(motion: &SensorMotion, grad: ArrayView3<f32>) -> (Array3<f32>, Array3<f32>) {
    let (channels, h, w) = grad.dim();
    let mut grad_src = Array3::<f64>::zeros((channels, h, w));
    let mut grad_initial = Array3::<f64>::zeros((channels, h, w));
    for row in 0..h {
        for col in 0..w {
            for (corner, weight) in corners(motion, (h, w), row, col) {
                for ch in 0..channels {
                    let g = weight * f64::from(grad[[ch, row, col]]);
                    match corner {
                        Some((r, c)) => grad_src[[ch, r, c]] += g,
                        None => grad_initial[[ch, row, col]] += g,
                    }
                }
            }
        }
    }
    (grad_src.mapv(|v| v as f32), grad_initial.mapv(|v| v as f32))
}
