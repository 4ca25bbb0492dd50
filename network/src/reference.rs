//! The plain reference implementation of the forward step: obviously correct
//! loops, no layout tricks. Every fast kernel is tested against it, and the
//! NumPy script beside the golden fixtures implements the same thing
//! independently.

use ndarray::{Array2, Array3, ArrayView1, ArrayView3, ArrayView4, Axis, concatenate};

use super::model::Params;
use common::grid::{Observation, Occupancy};

/// Logistic sigmoid.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `out[o, y, x] = bias[o] + Σ_{i, ky, kx} w[o, i, ky, kx] · in[i, y + ky − k/2, x + kx − k/2]`,
/// zero padding, stride 1, output the size of the input (odd square kernels).
pub fn conv2d_same(
    input: ArrayView3<f32>,
    weight: ArrayView4<f32>,
    bias: ArrayView1<f32>,
) -> Array3<f32> {
    let (cin, h, w) = input.dim();
    let (cout, wcin, kh, kw) = weight.dim();
    assert_eq!(cin, wcin, "conv input channels");
    assert_eq!(bias.len(), cout, "conv bias length");
    assert!(kh % 2 == 1 && kw % 2 == 1, "odd kernels only");
    let (ph, pw) = (kh as isize / 2, kw as isize / 2);
    let mut out = Array3::<f32>::zeros((cout, h, w));
    for o in 0..cout {
        for y in 0..h {
            for x in 0..w {
                let mut acc = bias[o];
                for i in 0..cin {
                    for ky in 0..kh {
                        let iy = y as isize + ky as isize - ph;
                        if iy < 0 || iy >= h as isize {
                            continue;
                        }
                        for kx in 0..kw {
                            let ix = x as isize + kx as isize - pw;
                            if ix < 0 || ix >= w as isize {
                                continue;
                            }
                            acc += weight[[o, i, ky, kx]] * input[[i, iy as usize, ix as usize]];
                        }
                    }
                }
                out[[o, y, x]] = acc;
            }
        }
    }
    out
}

/// All activations of one step, for tests and for the reference backward pass.
#[derive(Debug, Clone)]
pub struct StepActivations {
    /// `e = σ(conv(x))`, `[8, H, W]`.
    pub encoded: Array3<f32>,
    /// `b_t`, `[16, H, W]`.
    pub belief: Array3<f32>,
    /// `p_t`, `[H, W]`.
    pub occupancy: Array2<f32>,
}

/// One forward step: `(b_{t−1}, x_t) → (e, b_t, p_t)`.
pub fn step(
    params: &Params,
    belief: ArrayView3<f32>,
    observation: &Observation,
) -> StepActivations {
    let mut encoded = conv2d_same(
        observation.data.view(),
        params.encoder_weight.view(),
        params.encoder_bias.view(),
    );
    encoded.mapv_inplace(sigmoid);
    let tracker_input = concatenate(Axis(0), &[encoded.view(), belief]).expect("same grid");
    let mut new_belief = conv2d_same(
        tracker_input.view(),
        params.tracker_weight.view(),
        params.tracker_bias.view(),
    );
    new_belief.mapv_inplace(sigmoid);
    let mut occupancy = conv2d_same(
        new_belief.view(),
        params.decoder_weight.view(),
        params.decoder_bias.view(),
    );
    occupancy.mapv_inplace(sigmoid);
    StepActivations {
        encoded,
        belief: new_belief,
        occupancy: occupancy.index_axis_move(Axis(0), 0),
    }
}

/// Runs a whole sequence from the initial belief; returns `p_t` for each step.
pub fn run_sequence(params: &Params, observations: &[Observation]) -> Vec<Occupancy> {
    let mut belief = params.initial_belief.clone();
    observations
        .iter()
        .map(|x| {
            let a = step(params, belief.view(), x);
            belief = a.belief;
            Occupancy { data: a.occupancy }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array1, Array4};

    #[test]
    fn conv_matches_a_hand_computed_case() {
        // 1 channel 3x3 input, 3x3 kernel of ones: each output is the sum of
        // its in-bounds neighbourhood.
        let input = Array3::from_shape_vec((1, 3, 3), (1..=9).map(|v| v as f32).collect()).unwrap();
        let weight = Array4::<f32>::ones((1, 1, 3, 3));
        let bias = Array1::from_vec(vec![0.5]);
        let out = conv2d_same(input.view(), weight.view(), bias.view());
        assert_eq!(out[[0, 0, 0]], 1.0 + 2.0 + 4.0 + 5.0 + 0.5);
        assert_eq!(out[[0, 1, 1]], 45.0 + 0.5);
        assert_eq!(out[[0, 2, 2]], 5.0 + 6.0 + 8.0 + 9.0 + 0.5);
    }

    #[test]
    fn conv_is_cross_correlation() {
        // An off-centre tap at (ky, kx) = (0, 1) reads the row above.
        let mut input = Array3::<f32>::zeros((1, 3, 3));
        input[[0, 0, 1]] = 1.0;
        let mut weight = Array4::<f32>::zeros((1, 1, 3, 3));
        weight[[0, 0, 0, 1]] = 2.0;
        let out = conv2d_same(input.view(), weight.view(), Array1::zeros(1).view());
        assert_eq!(out[[0, 1, 1]], 2.0);
        assert_eq!(out.sum(), 2.0);
    }
}
