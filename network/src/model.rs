//! The Deep Tracking network's shapes and parameters (paper + official code
//! v1.0, 11,193 weights plus the learned initial belief):
//!
//! ```text
//! e   = σ(conv7x7(x_t, 2→8, pad 3))                    encoder
//! b_t = σ(conv5x5(concat[e, b_{t−1}], 24→16, pad 2))   belief tracker
//! p_t = σ(conv7x7(b_t, 16→1, pad 3))                   decoder
//! ```
//!
//! Stride 1, zero padding, cross-correlation (PyTorch `conv2d`). Tensors use
//! PyTorch's layout and names (`[out, in, kh, kw]` weights), so a weight file
//! loads into the obvious 3-conv PyTorch module. Kernels repack internally.

use ndarray::{Array1, Array3, Array4};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use common::geometry::{GridSpec, GridSpecError};
use thiserror::Error;

/// Channels of the observation `x_t` ({visible, occupied}).
pub const INPUT_CHANNELS: usize = 2;
/// Channels of the encoder's output `e`.
pub const ENCODER_CHANNELS: usize = 8;
/// Channels of the belief `b_t`.
pub const BELIEF_CHANNELS: usize = 16;
/// Input channels of the tracker: encoder first, then the previous belief.
pub const TRACKER_INPUT_CHANNELS: usize = ENCODER_CHANNELS + BELIEF_CHANNELS;
/// Kernel sides.
pub const ENCODER_KERNEL: usize = 7;
pub const TRACKER_KERNEL: usize = 5;
pub const DECODER_KERNEL: usize = 7;

pub const ENCODER_WEIGHT_SHAPE: [usize; 4] = [
    ENCODER_CHANNELS,
    INPUT_CHANNELS,
    ENCODER_KERNEL,
    ENCODER_KERNEL,
];
pub const TRACKER_WEIGHT_SHAPE: [usize; 4] = [
    BELIEF_CHANNELS,
    TRACKER_INPUT_CHANNELS,
    TRACKER_KERNEL,
    TRACKER_KERNEL,
];
pub const DECODER_WEIGHT_SHAPE: [usize; 4] = [1, BELIEF_CHANNELS, DECODER_KERNEL, DECODER_KERNEL];

/// Number of convolution parameters (weights and biases), without the initial belief.
pub const PARAMETER_COUNT: usize =
    ENCODER_CHANNELS * INPUT_CHANNELS * ENCODER_KERNEL * ENCODER_KERNEL
        + ENCODER_CHANNELS
        + BELIEF_CHANNELS * TRACKER_INPUT_CHANNELS * TRACKER_KERNEL * TRACKER_KERNEL
        + BELIEF_CHANNELS
        + BELIEF_CHANNELS * DECODER_KERNEL * DECODER_KERNEL
        + 1;

// The weights message is sized by the contract (`common::msg`); the model
// must be exactly what it carries.
const _: () = assert!(
    PARAMETER_COUNT == common::msg::PARAMETER_COUNT
        && BELIEF_CHANNELS == common::msg::BELIEF_CHANNELS
);

/// Tensor names, in the canonical order used for flattening
/// ([`Params::flat_parameters`]), weight files and `WeightsMsg`.
pub const TENSOR_NAMES: [&str; 7] = [
    "encoder.weight",
    "encoder.bias",
    "tracker.weight",
    "tracker.bias",
    "decoder.weight",
    "decoder.bias",
    "initial_belief",
];

/// Why a set of tensors is not the model (on a grid): the one answer of
/// every check of a [`Params`] — a weight file's, a snapshot's, a
/// [`crate::forward::Network`]'s.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ParamsError {
    /// The grid is invalid.
    #[error("Unable to use the weights since their grid is invalid: {0}")]
    BadGrid(#[from] GridSpecError),
    /// A convolution tensor has the wrong shape.
    #[error(
        "Unable to use the weights since tensor `{name}` has shape {found:?}, expected {expected:?}"
    )]
    WrongShape {
        name: &'static str,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    /// The initial belief is not `[16, height, width]` of the grid.
    #[error(
        "Unable to use the weights since tensor `initial_belief` has shape {found:?} but the {width}x{height} grid needs [16, {height}, {width}]"
    )]
    BeliefGrid {
        found: Vec<usize>,
        width: usize,
        height: usize,
    },
    /// The initial belief covers no cells.
    #[error("Unable to use the parameters since the initial belief's grid is {height}x{width}")]
    EmptyGrid { height: usize, width: usize },
    /// A value is NaN or infinite.
    #[error("Unable to use the weights since tensor `{name}` holds {value} at index {index}")]
    NonFinite {
        name: &'static str,
        index: usize,
        value: f32,
    },
}

/// All learnable tensors of the network. Also used for their gradients and
/// for optimiser state, which have the same shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// `[8, 2, 7, 7]`, input channels {visible, occupied}.
    pub encoder_weight: Array4<f32>,
    /// `[8]`
    pub encoder_bias: Array1<f32>,
    /// `[16, 24, 5, 5]`, input channels 0..8 encoder, 8..24 previous belief.
    pub tracker_weight: Array4<f32>,
    /// `[16]`
    pub tracker_bias: Array1<f32>,
    /// `[1, 16, 7, 7]`
    pub decoder_weight: Array4<f32>,
    /// `[1]`
    pub decoder_bias: Array1<f32>,
    /// `[16, H, W]`: `b_0`, learned (paper) or fixed to zeros (official code).
    pub initial_belief: Array3<f32>,
}

impl Params {
    /// All zeros, for gradients and optimiser state.
    pub fn zeros(grid: &GridSpec) -> Self {
        Self {
            encoder_weight: Array4::zeros(ENCODER_WEIGHT_SHAPE),
            encoder_bias: Array1::zeros(ENCODER_CHANNELS),
            tracker_weight: Array4::zeros(TRACKER_WEIGHT_SHAPE),
            tracker_bias: Array1::zeros(BELIEF_CHANNELS),
            decoder_weight: Array4::zeros(DECODER_WEIGHT_SHAPE),
            decoder_bias: Array1::zeros(1),
            initial_belief: Array3::zeros((BELIEF_CHANNELS, grid.height, grid.width)),
        }
    }

    /// The deterministic initialisation PyTorch's `Conv2d` uses (weights and
    /// biases uniform in ±1/√fan_in), from a seeded PCG, and a zero initial
    /// belief. Untrained: a filter running on these must say so.
    pub fn init(grid: &GridSpec, seed: u64) -> Self {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut p = Self::zeros(grid);
        let mut fill = |w: &mut [f32], fan_in: usize| {
            let bound = 1.0 / (fan_in as f32).sqrt();
            for v in w {
                *v = rng.random_range(-bound..bound);
            }
        };
        let enc_fan = INPUT_CHANNELS * ENCODER_KERNEL * ENCODER_KERNEL;
        let tr_fan = TRACKER_INPUT_CHANNELS * TRACKER_KERNEL * TRACKER_KERNEL;
        let dec_fan = BELIEF_CHANNELS * DECODER_KERNEL * DECODER_KERNEL;
        fill(p.encoder_weight.as_slice_mut().unwrap(), enc_fan);
        fill(p.encoder_bias.as_slice_mut().unwrap(), enc_fan);
        fill(p.tracker_weight.as_slice_mut().unwrap(), tr_fan);
        fill(p.tracker_bias.as_slice_mut().unwrap(), tr_fan);
        fill(p.decoder_weight.as_slice_mut().unwrap(), dec_fan);
        fill(p.decoder_bias.as_slice_mut().unwrap(), dec_fan);
        p
    }

    /// Height and width of the initial belief, i.e. the grid these parameters are for.
    pub fn grid_size(&self) -> (usize, usize) {
        let s = self.initial_belief.shape();
        (s[1], s[2])
    }

    /// Every tensor as a contiguous slice, in [`TENSOR_NAMES`] order.
    pub fn tensors(&self) -> [&[f32]; 7] {
        [
            self.encoder_weight.as_slice().expect("contiguous"),
            self.encoder_bias.as_slice().expect("contiguous"),
            self.tracker_weight.as_slice().expect("contiguous"),
            self.tracker_bias.as_slice().expect("contiguous"),
            self.decoder_weight.as_slice().expect("contiguous"),
            self.decoder_bias.as_slice().expect("contiguous"),
            self.initial_belief.as_slice().expect("contiguous"),
        ]
    }

    /// The shape of every tensor, in [`TENSOR_NAMES`] order (what weight
    /// files and checkpoints store beside the values).
    pub fn shapes(&self) -> [&[usize]; 7] {
        [
            self.encoder_weight.shape(),
            self.encoder_bias.shape(),
            self.tracker_weight.shape(),
            self.tracker_bias.shape(),
            self.decoder_weight.shape(),
            self.decoder_bias.shape(),
            self.initial_belief.shape(),
        ]
    }

    /// Every tensor as a mutable contiguous slice, in [`TENSOR_NAMES`] order.
    pub fn tensors_mut(&mut self) -> [&mut [f32]; 7] {
        [
            self.encoder_weight.as_slice_mut().expect("contiguous"),
            self.encoder_bias.as_slice_mut().expect("contiguous"),
            self.tracker_weight.as_slice_mut().expect("contiguous"),
            self.tracker_bias.as_slice_mut().expect("contiguous"),
            self.decoder_weight.as_slice_mut().expect("contiguous"),
            self.decoder_bias.as_slice_mut().expect("contiguous"),
            self.initial_belief.as_slice_mut().expect("contiguous"),
        ]
    }

    /// The [`PARAMETER_COUNT`] convolution parameters (no initial belief),
    /// concatenated in [`TENSOR_NAMES`] order.
    pub fn flat_parameters(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(PARAMETER_COUNT);
        for t in &self.tensors()[..6] {
            out.extend_from_slice(t);
        }
        out
    }

    /// The inverse of [`Params::flat_parameters`]; `flat.len()` must be [`PARAMETER_COUNT`].
    pub fn set_flat_parameters(&mut self, flat: &[f32]) {
        assert_eq!(
            flat.len(),
            PARAMETER_COUNT,
            "flat parameter vector has the wrong length"
        );
        let mut rest = flat;
        for t in self.tensors_mut().into_iter().take(6) {
            let (head, tail) = rest.split_at(t.len());
            t.copy_from_slice(head);
            rest = tail;
        }
    }

    /// True if every value of every tensor is finite.
    pub fn all_finite(&self) -> bool {
        self.tensors()
            .iter()
            .all(|t| t.iter().all(|v| v.is_finite()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameter_count_is_the_papers() {
        assert_eq!(PARAMETER_COUNT, 11_193);
        let p = Params::init(&GridSpec::default(), 1);
        assert_eq!(p.flat_parameters().len(), PARAMETER_COUNT);
        assert_eq!(p.initial_belief.len(), 16 * 50 * 50);
    }

    #[test]
    fn init_is_deterministic_and_flat_round_trips() {
        let g = GridSpec::default();
        let a = Params::init(&g, 7);
        assert_eq!(a, Params::init(&g, 7));
        assert_ne!(a, Params::init(&g, 8));
        let mut b = Params::zeros(&g);
        b.set_flat_parameters(&a.flat_parameters());
        b.initial_belief.assign(&a.initial_belief);
        assert_eq!(a, b);
    }
}

// ---- shapes and values: the checks every weight file and snapshot runs ----

/// A tensor shape of rank ≤ 4, without allocating.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Shape {
    dims: [usize; 4],
    rank: usize,
}

impl Shape {
    pub(crate) fn new(dims: &[usize]) -> Self {
        let mut all = [0; 4];
        all[..dims.len()].copy_from_slice(dims);
        Self {
            dims: all,
            rank: dims.len(),
        }
    }

    pub(crate) fn dims(&self) -> &[usize] {
        &self.dims[..self.rank]
    }

    pub(crate) fn len(&self) -> usize {
        self.dims().iter().product()
    }
}

/// The shapes of the convolution tensors, in [`TENSOR_NAMES`] order.
pub(crate) fn conv_shapes() -> [Shape; 6] {
    [
        Shape::new(&ENCODER_WEIGHT_SHAPE),
        Shape::new(&[ENCODER_CHANNELS]),
        Shape::new(&TRACKER_WEIGHT_SHAPE),
        Shape::new(&[BELIEF_CHANNELS]),
        Shape::new(&DECODER_WEIGHT_SHAPE),
        Shape::new(&[1]),
    ]
}

/// The shape of every tensor on `grid`, in [`TENSOR_NAMES`] order.
fn tensor_shapes(grid: &GridSpec) -> [Shape; 7] {
    let [a, b, c, d, e, f] = conv_shapes();
    let belief = Shape::new(&[BELIEF_CHANNELS, grid.height, grid.width]);
    [a, b, c, d, e, f, belief]
}

/// The shape of every tensor of the model on `grid`, in [`TENSOR_NAMES`]
/// order: what a file must declare before its tensors are allocated.
pub fn model_shapes(grid: &GridSpec) -> [Vec<usize>; 7] {
    tensor_shapes(grid).map(|s| s.dims().to_vec())
}

/// Index of `initial_belief` in [`TENSOR_NAMES`].
pub(crate) const BELIEF: usize = 6;

/// Checks that tensor `index` (of [`TENSOR_NAMES`]) has the shape the model
/// on `grid` needs.
pub(crate) fn check_shape(
    index: usize,
    found: &[usize],
    grid: &GridSpec,
) -> Result<(), ParamsError> {
    let expected = tensor_shapes(grid)[index];
    if found == expected.dims() {
        return Ok(());
    }
    Err(if index == BELIEF {
        ParamsError::BeliefGrid {
            found: found.to_vec(),
            width: grid.width,
            height: grid.height,
        }
    } else {
        ParamsError::WrongShape {
            name: TENSOR_NAMES[index],
            expected: expected.dims().to_vec(),
            found: found.to_vec(),
        }
    })
}

/// The first NaN or infinite value of `values`, as (index, value).
fn first_non_finite(values: &[f32]) -> Option<(usize, f32)> {
    values
        .iter()
        .position(|v| !v.is_finite())
        .map(|i| (i, values[i]))
}

/// The first NaN or infinite value of named tensors, as (name, index, value).
pub(crate) fn first_non_finite_tensor<'a>(
    tensors: impl IntoIterator<Item = &'a [f32]>,
) -> Option<(&'static str, usize, f32)> {
    tensors
        .into_iter()
        .zip(TENSOR_NAMES)
        .find_map(|(t, name)| first_non_finite(t).map(|(i, v)| (name, i, v)))
}

/// Checks that `params` is the model on `grid`: valid grid, every shape
/// right, every value finite. Saving and snapshot writing run this first.
pub fn validate_params(params: &Params, grid: &GridSpec) -> Result<(), ParamsError> {
    grid.validate()?;
    for (index, found) in params.shapes().into_iter().enumerate() {
        check_shape(index, found, grid)?;
    }
    match first_non_finite_tensor(params.tensors()) {
        Some((name, index, value)) => Err(ParamsError::NonFinite { name, index, value }),
        None => Ok(()),
    }
}

/// True if `params` already has every shape of the model on `grid`.
pub(crate) fn has_shapes(params: &Params, grid: &GridSpec) -> bool {
    params
        .shapes()
        .into_iter()
        .zip(tensor_shapes(grid))
        .all(|(found, expected)| found == expected.dims())
}
