//! The grids that cross API boundaries, as `ndarray` arrays in C×H×W order.
//!
//! * [`Observation`] — the network's input `x_t`: two channels in the paper's
//!   order {v, r}: channel [`VISIBLE`] is 1 where the scanner sees the cell
//!   (including the cell of a hit), channel [`OCCUPIED`] is 1 where a beam
//!   ends. Unobserved cells are {0, 0}.
//! * [`Occupancy`] — the network's output `p_t`: per-cell probability of
//!   occupancy, 0..1, H×W.
//!
//! Both are row-major with the geometry of [`crate::geometry::GridSpec`], so
//! `array.as_slice()` is the contiguous buffer kernels work on.

use ndarray::{Array2, Array3, ArrayView2, ArrayViewMut2};

use crate::geometry::GridSpec;

/// Index of the visible channel of an observation.
pub const VISIBLE: usize = 0;
/// Index of the occupied channel of an observation.
pub const OCCUPIED: usize = 1;
/// Channels of an observation.
pub const OBSERVATION_CHANNELS: usize = 2;

/// The 2-channel observation grid `x_t`, shape `[2, height, width]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub data: Array3<f32>,
}

impl Observation {
    /// An all-unobserved grid ({0, 0} everywhere): what the network is fed
    /// for a dropped frame or a prediction step.
    pub fn empty(grid: &GridSpec) -> Self {
        Self {
            data: Array3::zeros((OBSERVATION_CHANNELS, grid.height, grid.width)),
        }
    }

    /// Sets every cell back to unobserved without reallocating.
    pub fn clear(&mut self) {
        self.data.fill(0.0);
    }

    pub fn visible(&self) -> ArrayView2<'_, f32> {
        self.data.index_axis(ndarray::Axis(0), VISIBLE)
    }

    pub fn occupied(&self) -> ArrayView2<'_, f32> {
        self.data.index_axis(ndarray::Axis(0), OCCUPIED)
    }

    pub fn visible_mut(&mut self) -> ArrayViewMut2<'_, f32> {
        self.data.index_axis_mut(ndarray::Axis(0), VISIBLE)
    }

    pub fn occupied_mut(&mut self) -> ArrayViewMut2<'_, f32> {
        self.data.index_axis_mut(ndarray::Axis(0), OCCUPIED)
    }

    /// The contiguous `[2 * H * W]` buffer, channel-major.
    pub fn as_slice(&self) -> &[f32] {
        self.data
            .as_slice()
            .expect("Observation is always contiguous")
    }

    pub fn as_slice_mut(&mut self) -> &mut [f32] {
        self.data
            .as_slice_mut()
            .expect("Observation is always contiguous")
    }

    pub fn height(&self) -> usize {
        self.data.shape()[1]
    }

    pub fn width(&self) -> usize {
        self.data.shape()[2]
    }
}

/// Per-cell occupancy probabilities `p_t`, shape `[height, width]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Occupancy {
    pub data: Array2<f32>,
}

impl Occupancy {
    pub fn zeros(grid: &GridSpec) -> Self {
        Self {
            data: Array2::zeros((grid.height, grid.width)),
        }
    }

    pub fn as_slice(&self) -> &[f32] {
        self.data
            .as_slice()
            .expect("Occupancy is always contiguous")
    }

    pub fn as_slice_mut(&mut self) -> &mut [f32] {
        self.data
            .as_slice_mut()
            .expect("Occupancy is always contiguous")
    }
}
