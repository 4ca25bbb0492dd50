//! Helpers shared by the network's integration tests.
#![allow(dead_code)] // each test binary uses a different subset

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, VISIBLE};
use ndarray::{Array3, ArrayView2, ArrayView3, Zip};
use network::model::Params;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// The bound every fast path must meet on every output.
pub const TOLERANCE: f32 = 1e-5;

pub fn grid(height: usize, width: usize) -> GridSpec {
    GridSpec {
        width,
        height,
        resolution: 1.0,
        robot_row: height - 1,
        robot_col: width / 2,
    }
}

/// `Params::init` with every weight and bias multiplied by `scale` (large
/// scales drive the pre-activations far into the sigmoid's tails) and a
/// random initial belief in 0..1.
pub fn params(grid: &GridSpec, seed: u64, scale: f32) -> Params {
    let mut p = Params::init(grid, seed);
    for t in p.tensors_mut().into_iter().take(6) {
        t.iter_mut().for_each(|v| *v *= scale);
    }
    p.initial_belief = random_belief(grid, seed ^ 0xb0);
    p
}

pub fn random_belief(grid: &GridSpec, seed: u64) -> Array3<f32> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    Array3::from_shape_simple_fn((16, grid.height, grid.width), || rng.random_range(0.0..1.0))
}

/// A random binary observation: about 60% of cells visible, a fifth of
/// those occupied (occupied ⊂ visible, as the decoder produces).
pub fn random_observation(grid: &GridSpec, seed: u64) -> Observation {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut obs = Observation::empty(grid);
    for y in 0..grid.height {
        for x in 0..grid.width {
            if rng.random_bool(0.6) {
                obs.data[[VISIBLE, y, x]] = 1.0;
                if rng.random_bool(0.2) {
                    obs.data[[OCCUPIED, y, x]] = 1.0;
                }
            }
        }
    }
    obs
}

pub fn max_abs_diff3(a: ArrayView3<f32>, b: ArrayView3<f32>) -> f32 {
    assert_eq!(a.dim(), b.dim());
    let mut worst = 0.0f32;
    Zip::from(a).and(b).for_each(|&x, &y| {
        let d = (x - y).abs();
        // NaN anywhere must fail the comparison.
        worst = if d.is_nan() {
            f32::INFINITY
        } else {
            worst.max(d)
        };
    });
    worst
}

pub fn max_abs_diff2(a: ArrayView2<f32>, b: ArrayView2<f32>) -> f32 {
    max_abs_diff3(
        a.insert_axis(ndarray::Axis(0)),
        b.insert_axis(ndarray::Axis(0)),
    )
}
