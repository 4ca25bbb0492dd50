//! The plain reference back-propagation through time: obviously correct
//! loops over `ndarray` tensors, no layout tricks, in the same spirit as
//! [`crate::reference`]. The fast path is tested against it, and it is
//! tested against finite differences (`network/tests/gradcheck.rs`).

use ndarray::{
    Array2, Array3, ArrayView3, ArrayView4, ArrayViewMut1, ArrayViewMut3, ArrayViewMut4, Axis,
    concatenate, s,
};

use super::{BackwardOptions, SequenceGradient, zeros_like};
use crate::loss::{StepTarget, sequence_scale, step_loss_from_logits};
use crate::model::{ENCODER_CHANNELS, Params};
use crate::reference::{conv2d_same, sigmoid};
use crate::warp::{StepMotion, reference as warp_reference};
use common::grid::Observation;

/// The activations of one step that the backward pass needs. Unlike
/// [`crate::reference::StepActivations`] it keeps the decoder's *logits*,
/// from which the loss is computed without clamping.
struct StoredStep {
    /// `e_t = σ(conv(x_t))`, `[8, H, W]`.
    encoded: Array3<f32>,
    /// `b_t`, `[16, H, W]`.
    belief: Array3<f32>,
    /// `z_t`, the decoder's pre-activation, `[H, W]`.
    logits: Array2<f32>,
}

/// The gradient contributions of one `conv2d_same` (zero padding, stride 1,
/// cross-correlation), given the gradient `dout` of its output:
///
/// ```text
/// dweight[o, i, ky, kx] += Σ_{y,x} dout[o, y, x] · in[i, y + ky − k/2, x + kx − k/2]
/// dbias[o]              += Σ_{y,x} dout[o, y, x]
/// dinput[i, y', x']     += Σ_{o,ky,kx} dout[o, y' − ky + k/2, x' − kx + k/2] · w[o, i, ky, kx]
/// ```
///
/// (out-of-bounds terms are the zero padding and drop out). `dinput` is
/// optional because nothing upstream of the encoder needs it.
pub fn conv2d_same_backward(
    input: ArrayView3<f32>,
    weight: ArrayView4<f32>,
    dout: ArrayView3<f32>,
    mut dweight: ArrayViewMut4<f32>,
    mut dbias: ArrayViewMut1<f32>,
    mut dinput: Option<ArrayViewMut3<f32>>,
) {
    let (cin, h, w) = input.dim();
    let (cout, wcin, kh, kw) = weight.dim();
    assert_eq!(cin, wcin, "conv input channels");
    assert_eq!(dout.dim(), (cout, h, w), "conv output gradient shape");
    assert_eq!(dweight.dim(), weight.dim(), "conv weight gradient shape");
    assert_eq!(dbias.len(), cout, "conv bias gradient length");
    if let Some(d) = &dinput {
        assert_eq!(d.dim(), input.dim(), "conv input gradient shape");
    }
    let (ph, pw) = (kh as isize / 2, kw as isize / 2);
    for o in 0..cout {
        for y in 0..h {
            for x in 0..w {
                let g = dout[[o, y, x]];
                dbias[o] += g;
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
                            let (iy, ix) = (iy as usize, ix as usize);
                            dweight[[o, i, ky, kx]] += g * input[[i, iy, ix]];
                            if let Some(d) = dinput.as_mut() {
                                d[[i, iy, ix]] += g * weight[[o, i, ky, kx]];
                            }
                        }
                    }
                }
            }
        }
    }
}

/// `d(σ(a))/da = s·(1 − s)` applied in place: turns the gradient with respect
/// to a sigmoid's output `s` into the gradient with respect to its input.
fn through_sigmoid(mut grad: ArrayViewMut3<f32>, output: ArrayView3<f32>) {
    grad.zip_mut_with(&output, |g, &s| *g *= s * (1.0 - s));
}

/// The loss of a whole sequence and its gradient with respect to every
/// parameter, by back-propagation through time.
///
/// `inputs` are the network's inputs `x_1..x_T` (already dropped out);
/// `targets[t]` is what `p_t` is compared with (the un-dropped observation in
/// unsupervised training, see [`crate::loss`]). The loss is normalised
/// by `T·H·W`. With `options.learn_initial_belief == false` the gradient of
/// the initial belief is zero.
///
/// Panics if the lengths or shapes disagree: this is a test oracle, its
/// callers construct the inputs.
pub fn sequence_gradient(
    params: &Params,
    inputs: &[Observation],
    targets: &[StepTarget],
    options: &BackwardOptions,
) -> SequenceGradient {
    moving_sequence_gradient(params, inputs, &[], targets, options)
}

/// The tracker's belief input of a step whose previous belief is
/// `previous`, after `motion` (see [`moving_sequence_gradient`]).
fn moved(motion: &StepMotion, previous: ArrayView3<f32>, initial: ArrayView3<f32>) -> Array3<f32> {
    match motion {
        StepMotion::Still => previous.to_owned(),
        StepMotion::Moved(m) => warp_reference::warp(m, previous, initial),
        StepMotion::Jumped(_) => initial.to_owned(),
    }
}

/// [`sequence_gradient`] for a moving scanner: before step `t` the belief
/// undergoes `motions[t]` (one per step, or none for a stationary
/// scanner), resampled by the warp's `f64` reference
/// ([`crate::warp::reference`]) or restarted from `b_0` on a jump, as
/// [`super::fast::SequenceWorkspace::accumulate_moving`] defines it.
pub fn moving_sequence_gradient(
    params: &Params,
    inputs: &[Observation],
    motions: &[StepMotion],
    targets: &[StepTarget],
    options: &BackwardOptions,
) -> SequenceGradient {
    assert_eq!(inputs.len(), targets.len(), "one target per input");
    assert!(
        motions.is_empty() || motions.len() == inputs.len(),
        "one motion per input, or none"
    );
    let motion = |t: usize| motions.get(t).unwrap_or(&StepMotion::Still);
    let (h, w) = params.grid_size();
    let scale = sequence_scale(inputs.len(), h * w);

    // Forward, keeping every step's activations.
    let mut steps: Vec<StoredStep> = Vec::with_capacity(inputs.len());
    for (t, x) in inputs.iter().enumerate() {
        assert_eq!((x.height(), x.width()), (h, w), "observation grid size");
        let previous = moved(
            motion(t),
            steps
                .last()
                .map_or(params.initial_belief.view(), |s| s.belief.view()),
            params.initial_belief.view(),
        );
        let previous = previous.view();
        let mut encoded = conv2d_same(
            x.data.view(),
            params.encoder_weight.view(),
            params.encoder_bias.view(),
        );
        encoded.mapv_inplace(sigmoid);
        let tracker_input = concatenate(Axis(0), &[encoded.view(), previous]).expect("same grid");
        let mut belief = conv2d_same(
            tracker_input.view(),
            params.tracker_weight.view(),
            params.tracker_bias.view(),
        );
        belief.mapv_inplace(sigmoid);
        let logits = conv2d_same(
            belief.view(),
            params.decoder_weight.view(),
            params.decoder_bias.view(),
        )
        .index_axis_move(Axis(0), 0);
        steps.push(StoredStep {
            encoded,
            belief,
            logits,
        });
    }

    // Backward through time. `dbelief` carries dL/db_t from step t+1's
    // tracker input back to step t.
    let mut grad = zeros_like(params);
    let mut loss = 0.0f32;
    let mut dbelief = Array3::<f32>::zeros(params.initial_belief.raw_dim());
    // `dL/db_0` through the cells that entered the grid, and the jumps.
    let mut dinitial = Array3::<f32>::zeros(params.initial_belief.raw_dim());
    let mut dlogits = Array3::<f32>::zeros((1, h, w));
    for t in (0..steps.len()).rev() {
        let step = &steps[t];
        let previous = moved(
            motion(t),
            if t == 0 {
                params.initial_belief.view()
            } else {
                steps[t - 1].belief.view()
            },
            params.initial_belief.view(),
        );
        let previous = previous.view();
        loss += step_loss_from_logits(
            step.logits.as_slice().expect("contiguous"),
            &targets[t],
            scale,
            dlogits.as_slice_mut().expect("contiguous"),
        );
        // Decoder: adds dL/db_t from p_t to what came back from step t+1.
        conv2d_same_backward(
            step.belief.view(),
            params.decoder_weight.view(),
            dlogits.view(),
            grad.decoder_weight.view_mut(),
            grad.decoder_bias.view_mut(),
            Some(dbelief.view_mut()),
        );
        // Tracker.
        through_sigmoid(dbelief.view_mut(), step.belief.view());
        let tracker_input =
            concatenate(Axis(0), &[step.encoded.view(), previous]).expect("same grid");
        let mut dtracker_input = Array3::<f32>::zeros(tracker_input.raw_dim());
        conv2d_same_backward(
            tracker_input.view(),
            params.tracker_weight.view(),
            dbelief.view(),
            grad.tracker_weight.view_mut(),
            grad.tracker_bias.view_mut(),
            Some(dtracker_input.view_mut()),
        );
        // Encoder.
        let mut dencoded = dtracker_input
            .slice(s![..ENCODER_CHANNELS, .., ..])
            .to_owned();
        through_sigmoid(dencoded.view_mut(), step.encoded.view());
        conv2d_same_backward(
            inputs[t].data.view(),
            params.encoder_weight.view(),
            dencoded.view(),
            grad.encoder_weight.view_mut(),
            grad.encoder_bias.view_mut(),
            None,
        );
        let dprevious = dtracker_input.slice(s![ENCODER_CHANNELS.., .., ..]);
        match motion(t) {
            StepMotion::Still => dbelief.assign(&dprevious),
            StepMotion::Moved(m) => {
                let (dsrc, dinit) = warp_reference::warp_adjoint(m, dprevious);
                dbelief.assign(&dsrc);
                dinitial += &dinit;
            }
            StepMotion::Jumped(_) => {
                dbelief.fill(0.0);
                dinitial += &dprevious;
            }
        }
    }
    if options.learn_initial_belief {
        grad.initial_belief.assign(&(&dbelief + &dinitial));
    }
    SequenceGradient {
        loss,
        gradient: grad,
    }
}

/// The loss alone (the forward half of [`sequence_gradient`]) through the
/// plain forward step, as the evaluation would compute it from `p_t`.
pub fn sequence_loss(params: &Params, inputs: &[Observation], targets: &[StepTarget]) -> f64 {
    assert_eq!(inputs.len(), targets.len(), "one target per input");
    let (h, w) = params.grid_size();
    let outputs = crate::reference::run_sequence(params, inputs);
    let sum: f64 = outputs
        .iter()
        .zip(targets)
        .map(|(p, t)| crate::loss::step_loss_from_probabilities(p.as_slice(), t))
        .sum();
    sum / (inputs.len() * h * w) as f64
}
