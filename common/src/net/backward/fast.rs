//! The fast back-propagation through time, in the kernels' layout
//! ([`PaddedHwc`]) and on their runtime-dispatched paths.
//!
//! # Storing, not recomputing
//! The forward pass keeps every activation the backward pass reads, per
//! step: the packed input `x_t` (2 channels), `e_t` (8), `b_t` (16) and the
//! loss gradient `dL/dz_t` (1), i.e. 27 padded channels, ≈ 342 KB per step
//! at 50×50 (34 MB for the official N = 100, 68 MB for the paper's 200).
//! Recomputing the forward from checkpoints would save that memory at the
//! price of another forward pass (+⅓ of the iteration); on a trainer
//! machine tens of megabytes are cheap and time is not.
//!
//! # One step backward (`t = T … 1`)
//! ```text
//! dz_t               = w·(p_t − y)/(B·T·H·W)                   (forward, with the loss)
//! db_t               = conv(dz_t, flip(W_dec)ᵀ) + carry_t       decoder input gradient, 1→16
//! da_t               = db_t ⊙ b_t ⊙ (1 − b_t)                   tracker pre-activation
//! dW_dec += corr(dz_t, b_t),  dW_tr += corr(da_t, [e_t, b_{t−1}])   (wgrad kernels)
//! de_t, carry_{t−1}  = conv(da_t, flip(W_tr)ᵀ)                  tracker input gradient, 16→8 and 16→16
//! dW_enc += corr(de_t ⊙ e_t ⊙ (1 − e_t), x_t)
//! ```
//! and `dL/db_0 = carry_0`. The transposed convolutions are the kernels'
//! ordinary convolutions with flipped, transposed weights: the decoder's by
//! [`crate::net::kernels::Kernels::conv`], the tracker's — like its forward
//! pass — by Winograd F(4, 5)
//! ([`crate::net::kernels::Kernels::conv5x5_winograd`], 40% of the direct
//! multiplications). The weight gradients are the `wgrad` kernels. The
//! element-wise steps are plain loops over contiguous rows (auto-vectorised;
//! a few percent of the time).
//!
//! Gradients accumulate in the kernels' packed `[ky][kx][ic][oc]` order over
//! every sequence of a batch and are converted to [`Params`] once.

use ndarray::s;
use thiserror::Error;

use super::BackwardOptions;
use super::wgrad::{PixelGrid, weight_gradient};
use crate::grid::Observation;
use crate::net::forward::{Network, ParamsError};
use crate::net::kernels::{
    Activation, ConvWeights, KernelPath, PaddedHwc, WinogradScratch, WinogradWeights,
};
use crate::net::loss::{StepTarget, step_loss_from_logits};
use crate::net::model::{
    BELIEF_CHANNELS, DECODER_KERNEL, ENCODER_CHANNELS, ENCODER_KERNEL, INPUT_CHANNELS, Params,
    TRACKER_KERNEL,
};

/// Why a sequence could not be run forward and backward.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SequenceError {
    /// The parameters do not fit the network (shape, grid, CPU).
    #[error(transparent)]
    Params(#[from] ParamsError),
    /// More steps than the workspace was built to store.
    #[error("Unable to back-propagate {steps} steps since the workspace stores at most {capacity}")]
    TooLong { steps: usize, capacity: usize },
    /// A sequence without steps.
    #[error("Unable to back-propagate an empty sequence")]
    Empty,
    /// An observation or target of another grid than the workspace's.
    #[error(
        "Unable to back-propagate step {step} since its {what} has {found} cells where the grid has {expected}"
    )]
    Grid {
        step: usize,
        what: &'static str,
        found: usize,
        expected: usize,
    },
}

/// The activations of one stored step.
#[derive(Debug, Clone)]
struct Stored {
    /// `x_t` as fed to the network (2 channels).
    input: PaddedHwc,
    /// `e_t` (8 channels).
    encoded: PaddedHwc,
    /// `dL/dz_t` (1 channel).
    dlogits: PaddedHwc,
}

/// The gradient accumulated over sequences, in the kernels' packed orders.
#[derive(Debug, Clone)]
struct Accumulators {
    /// `[7][7][2][8]`
    encoder: Vec<f32>,
    /// `[5][5][8][16]`: the tracker's encoder segment.
    tracker_encoded: Vec<f32>,
    /// `[5][5][16][16]`: the tracker's belief segment.
    tracker_belief: Vec<f32>,
    /// `[7][7][16]`
    decoder: Vec<f32>,
    /// Bias gradients, in f64: each sums `B·T·H·W` terms of both signs.
    encoder_bias: [f64; ENCODER_CHANNELS],
    tracker_bias: [f64; BELIEF_CHANNELS],
    decoder_bias: f64,
    /// `dL/db_0` (16 channels).
    initial_belief: PaddedHwc,
}

impl Accumulators {
    fn new(height: usize, width: usize) -> Self {
        let e = ENCODER_KERNEL * ENCODER_KERNEL;
        let t = TRACKER_KERNEL * TRACKER_KERNEL;
        let d = DECODER_KERNEL * DECODER_KERNEL;
        Self {
            encoder: vec![0.0; e * INPUT_CHANNELS * ENCODER_CHANNELS],
            tracker_encoded: vec![0.0; t * ENCODER_CHANNELS * BELIEF_CHANNELS],
            tracker_belief: vec![0.0; t * BELIEF_CHANNELS * BELIEF_CHANNELS],
            decoder: vec![0.0; d * BELIEF_CHANNELS],
            encoder_bias: [0.0; ENCODER_CHANNELS],
            tracker_bias: [0.0; BELIEF_CHANNELS],
            decoder_bias: 0.0,
            initial_belief: PaddedHwc::zeros(height, width, BELIEF_CHANNELS),
        }
    }

    fn clear(&mut self) {
        self.encoder.fill(0.0);
        self.tracker_encoded.fill(0.0);
        self.tracker_belief.fill(0.0);
        self.decoder.fill(0.0);
        self.encoder_bias = [0.0; ENCODER_CHANNELS];
        self.tracker_bias = [0.0; BELIEF_CHANNELS];
        self.decoder_bias = 0.0;
        self.initial_belief.clear();
    }
}

/// Adds the packed `[ky][kx][ic][oc]` accumulator `acc` (input channels
/// `first..first + ic`) into a PyTorch `[oc, in, k, k]` gradient.
fn unpack_into(acc: &[f32], mut dst: ndarray::ArrayViewMut4<f32>, first: usize, ic: usize) {
    let (oc, _, k, _) = dst.dim();
    for ky in 0..k {
        for kx in 0..k {
            for i in 0..ic {
                for o in 0..oc {
                    dst[[o, first + i, ky, kx]] = acc[((ky * k + kx) * ic + i) * oc + o];
                }
            }
        }
    }
}

/// `out = (grad + carry) ⊙ s ⊙ (1 − s)` over the interior (the border stays
/// zero), where `s` is the sigmoid's output; adds each channel's sum to
/// `bias`. The gradient through a sigmoid layer, fused with the sum of the
/// two paths into `b_t` and with the bias gradient.
fn through_sigmoid(
    grad: &PaddedHwc,
    carry: Option<&PaddedHwc>,
    output: &PaddedHwc,
    out: &mut PaddedHwc,
    bias: &mut [f64],
) {
    let (h, w, c) = output.dim();
    let mut sums = [0.0f32; BELIEF_CHANNELS];
    let sums = &mut sums[..c];
    for y in 0..h {
        let o = output.offset(y, 0);
        let range = o..o + w * c;
        let g = &grad.as_slice()[range.clone()];
        let s = &output.as_slice()[range.clone()];
        let d = &mut out.as_mut_slice()[range.clone()];
        sums.fill(0.0);
        match carry {
            Some(carry) => {
                let cr = &carry.as_slice()[range];
                for (((d, &g), &cr), &s) in d.iter_mut().zip(g).zip(cr).zip(s) {
                    *d = (g + cr) * s * (1.0 - s);
                }
            }
            None => {
                for ((d, &g), &s) in d.iter_mut().zip(g).zip(s) {
                    *d = g * s * (1.0 - s);
                }
            }
        }
        for px in d.chunks_exact(c) {
            for (sum, &v) in sums.iter_mut().zip(px) {
                *sum += v;
            }
        }
        for (b, &s) in bias.iter_mut().zip(sums.iter()) {
            *b += f64::from(s);
        }
    }
}

/// Everything one sequence's forward and backward pass needs, allocated
/// once for a grid and a maximum length: per-step activations, scratch
/// buffers, repacked weights and the gradient accumulators. Nothing is
/// allocated per sequence or per step after [`SequenceWorkspace::new`].
#[derive(Debug, Clone)]
pub struct SequenceWorkspace {
    network: Network,
    /// `flip(W_dec)ᵀ`: 1 → 16 channels, 7×7.
    decoder_transposed: ConvWeights,
    /// `flip(W_tr)ᵀ` rows of the encoder segment: 16 → 8, 5×5.
    tracker_transposed_encoded: WinogradWeights,
    /// `flip(W_tr)ᵀ` rows of the belief segment: 16 → 16, 5×5.
    tracker_transposed_belief: WinogradWeights,
    /// Winograd scratch of the forward tracker and of the two transposed ones.
    tracker_scratch: WinogradScratch,
    transposed_encoded_scratch: WinogradScratch,
    transposed_belief_scratch: WinogradScratch,
    steps: Vec<Stored>,
    /// `b_0 … b_T` (index `t` is `b_t`).
    beliefs: Vec<PaddedHwc>,
    /// The decoder's logits of the current step, `H·W`.
    logits: Vec<f32>,
    /// `dL/dz` of the current step, `H·W`.
    dlogits_plane: Vec<f32>,
    /// `dL/db_t` through the decoder.
    dbelief: PaddedHwc,
    /// `dL/db_t` through step `t + 1`'s tracker.
    carry: PaddedHwc,
    /// `dL/da_t` at the tracker's pre-activation.
    dtracker: PaddedHwc,
    /// `dL/de_t`, then `dL/d(pre-activation of e_t)` in place.
    dencoded: PaddedHwc,
    dencoded_pre: PaddedHwc,
    acc: Accumulators,
    options: BackwardOptions,
}

impl SequenceWorkspace {
    /// A workspace for `params`' grid storing up to `capacity` steps, on the
    /// kernels of `path`.
    pub fn new(
        params: &Params,
        path: KernelPath,
        capacity: usize,
        options: BackwardOptions,
    ) -> Result<Self, SequenceError> {
        let network = Network::new(params, path)?;
        let (h, w) = (network.height(), network.width());
        // Shapes only: `set_params` fills in the flipped weights.
        let tracker_transposed = params.tracker_weight.view().permuted_axes([1, 0, 2, 3]);
        let tracker_transposed_encoded = WinogradWeights::new(
            tracker_transposed.slice(s![..ENCODER_CHANNELS, .., .., ..]),
            None,
            &[BELIEF_CHANNELS],
        );
        let tracker_transposed_belief = WinogradWeights::new(
            tracker_transposed.slice(s![ENCODER_CHANNELS.., .., .., ..]),
            None,
            &[BELIEF_CHANNELS],
        );
        let mut ws = Self {
            decoder_transposed: ConvWeights::new(
                params.decoder_weight.view().permuted_axes([1, 0, 2, 3]),
                None,
                &[1],
            ),
            tracker_scratch: WinogradScratch::new(network.tracker_weights(), w),
            transposed_encoded_scratch: WinogradScratch::new(&tracker_transposed_encoded, w),
            transposed_belief_scratch: WinogradScratch::new(&tracker_transposed_belief, w),
            tracker_transposed_encoded,
            tracker_transposed_belief,
            network,
            steps: (0..capacity)
                .map(|_| Stored {
                    input: PaddedHwc::zeros(h, w, INPUT_CHANNELS),
                    encoded: PaddedHwc::zeros(h, w, ENCODER_CHANNELS),
                    dlogits: PaddedHwc::zeros(h, w, 1),
                })
                .collect(),
            beliefs: (0..=capacity)
                .map(|_| PaddedHwc::zeros(h, w, BELIEF_CHANNELS))
                .collect(),
            logits: vec![0.0; h * w],
            dlogits_plane: vec![0.0; h * w],
            dbelief: PaddedHwc::zeros(h, w, BELIEF_CHANNELS),
            carry: PaddedHwc::zeros(h, w, BELIEF_CHANNELS),
            dtracker: PaddedHwc::zeros(h, w, BELIEF_CHANNELS),
            dencoded: PaddedHwc::zeros(h, w, ENCODER_CHANNELS),
            dencoded_pre: PaddedHwc::zeros(h, w, ENCODER_CHANNELS),
            acc: Accumulators::new(h, w),
            options,
        };
        ws.set_params(params)?;
        Ok(ws)
    }

    /// The kernel path the workspace runs.
    pub fn path(&self) -> KernelPath {
        self.network.path()
    }

    /// The most steps a sequence may have.
    pub fn capacity(&self) -> usize {
        self.steps.len()
    }

    /// Bytes of the per-step activation store (what grows with the capacity).
    pub fn stored_bytes_per_step(&self) -> usize {
        let s = &self.steps[0];
        let floats = s.input.as_slice().len()
            + s.encoded.as_slice().len()
            + s.dlogits.as_slice().len()
            + self.beliefs[0].as_slice().len();
        floats * std::mem::size_of::<f32>()
    }

    /// Repacks new parameters (same grid) without allocating. The
    /// accumulated gradient is kept: call between batches, after
    /// [`SequenceWorkspace::take_gradient`].
    pub fn set_params(&mut self, params: &Params) -> Result<(), SequenceError> {
        self.network.set_params(params)?;
        let flip = s![.., .., ..;-1, ..;-1];
        self.decoder_transposed.repack(
            params
                .decoder_weight
                .view()
                .permuted_axes([1, 0, 2, 3])
                .slice(flip),
            None,
        );
        let tracker = params.tracker_weight.view().permuted_axes([1, 0, 2, 3]);
        self.tracker_transposed_encoded.repack(
            tracker.slice(s![..ENCODER_CHANNELS, .., ..;-1, ..;-1]),
            None,
        );
        self.tracker_transposed_belief.repack(
            tracker.slice(s![ENCODER_CHANNELS.., .., ..;-1, ..;-1]),
            None,
        );
        self.beliefs[0].copy_from(self.network.initial_belief());
        Ok(())
    }

    fn check<'t>(
        &self,
        inputs: &[Observation],
        targets: &impl Fn(usize) -> StepTarget<'t>,
    ) -> Result<(), SequenceError> {
        if inputs.is_empty() {
            return Err(SequenceError::Empty);
        }
        if inputs.len() > self.capacity() {
            return Err(SequenceError::TooLong {
                steps: inputs.len(),
                capacity: self.capacity(),
            });
        }
        let cells = self.network.height() * self.network.width();
        for (step, x) in inputs.iter().enumerate() {
            let t = targets(step);
            let bad = |what, found| SequenceError::Grid {
                step,
                what,
                found,
                expected: cells,
            };
            if (x.height(), x.width()) != (self.network.height(), self.network.width()) {
                return Err(bad("observation", x.height() * x.width()));
            }
            if t.target.len() != cells {
                return Err(bad("target", t.target.len()));
            }
            if let Some(w) = t.weight
                && w.len() != cells
            {
                return Err(bad("weight", w.len()));
            }
        }
        Ok(())
    }

    /// Runs one sequence forward and backward and adds its gradient, scaled
    /// by `scale` per cell, to the accumulated one. `inputs` are the network's
    /// inputs `x_1..x_T` (already dropped out), `targets(t)` what `p_t` is
    /// compared with (a function so that callers need not collect the
    /// targets, which borrow their observations, into a fresh vector).
    /// `scale = 1/(T·H·W)` gives the sequence loss of [`crate::net::loss`];
    /// a batch of `B` uses `1/(B·T·H·W)` for the gradient of the batch mean.
    /// Returns the sequence's loss at that scale.
    pub fn accumulate<'t>(
        &mut self,
        inputs: &[Observation],
        targets: impl Fn(usize) -> StepTarget<'t>,
        scale: f32,
    ) -> Result<f32, SequenceError> {
        self.check(inputs, &targets)?;
        let loss = self.forward(inputs, &targets, scale);
        self.backward(inputs.len());
        Ok(loss)
    }

    fn forward<'t>(
        &mut self,
        inputs: &[Observation],
        targets: &impl Fn(usize) -> StepTarget<'t>,
        scale: f32,
    ) -> f32 {
        let kernels = self.network.kernels();
        let w = self.network.width();
        let mut loss = 0.0f32;
        for (t, x) in inputs.iter().enumerate() {
            let stored = &mut self.steps[t];
            stored.input.fill_from_chw(x.data.view());
            kernels.conv(
                self.network.encoder_weights(),
                &[&stored.input],
                &mut stored.encoded,
                Activation::Sigmoid,
            );
            let (before, after) = self.beliefs.split_at_mut(t + 1);
            kernels.conv5x5_winograd(
                self.network.tracker_weights(),
                &[&stored.encoded, &before[t]],
                &mut after[0],
                Activation::Sigmoid,
                &mut self.tracker_scratch,
            );
            kernels.conv_to_plane(
                self.network.decoder_weights(),
                &after[0],
                &mut self.logits,
                Activation::Identity,
            );
            loss +=
                step_loss_from_logits(&self.logits, &targets(t), scale, &mut self.dlogits_plane);
            self.acc.decoder_bias += self
                .dlogits_plane
                .iter()
                .map(|&g| f64::from(g))
                .sum::<f64>();
            for (y, row) in self.dlogits_plane.chunks_exact(w).enumerate() {
                let o = stored.dlogits.offset(y, 0);
                stored.dlogits.as_mut_slice()[o..o + w].copy_from_slice(row);
            }
        }
        loss
    }

    fn backward(&mut self, steps: usize) {
        let kernels = self.network.kernels();
        for t in (0..steps).rev() {
            let stored = &self.steps[t];
            let (belief_prev, belief) = (&self.beliefs[t], &self.beliefs[t + 1]);
            // Decoder: its input gradient and weight gradient.
            kernels.conv(
                &self.decoder_transposed,
                &[&stored.dlogits],
                &mut self.dbelief,
                Activation::Identity,
            );
            weight_gradient(
                &kernels,
                &PixelGrid::of(&stored.dlogits),
                &PixelGrid::of(belief),
                DECODER_KERNEL,
                &mut self.acc.decoder,
            );
            // Tracker: through its sigmoid, then weights and inputs.
            let carry = (t + 1 < steps).then_some(&self.carry);
            through_sigmoid(
                &self.dbelief,
                carry,
                belief,
                &mut self.dtracker,
                &mut self.acc.tracker_bias,
            );
            let dtracker = PixelGrid::of(&self.dtracker);
            weight_gradient(
                &kernels,
                &dtracker,
                &PixelGrid::of(&stored.encoded),
                TRACKER_KERNEL,
                &mut self.acc.tracker_encoded,
            );
            weight_gradient(
                &kernels,
                &dtracker,
                &PixelGrid::of(belief_prev),
                TRACKER_KERNEL,
                &mut self.acc.tracker_belief,
            );
            kernels.conv5x5_winograd(
                &self.tracker_transposed_encoded,
                &[&self.dtracker],
                &mut self.dencoded,
                Activation::Identity,
                &mut self.transposed_encoded_scratch,
            );
            kernels.conv5x5_winograd(
                &self.tracker_transposed_belief,
                &[&self.dtracker],
                &mut self.carry,
                Activation::Identity,
                &mut self.transposed_belief_scratch,
            );
            // Encoder: through its sigmoid, then its weights.
            through_sigmoid(
                &self.dencoded,
                None,
                &stored.encoded,
                &mut self.dencoded_pre,
                &mut self.acc.encoder_bias,
            );
            weight_gradient(
                &kernels,
                &PixelGrid::of(&self.dencoded_pre),
                &PixelGrid::of(&stored.input),
                ENCODER_KERNEL,
                &mut self.acc.encoder,
            );
        }
        if self.options.learn_initial_belief {
            let acc = self.acc.initial_belief.as_mut_slice();
            for (a, &c) in acc.iter_mut().zip(self.carry.as_slice()) {
                *a += c;
            }
        }
    }

    /// Writes the accumulated gradient into `gradient` (overwriting it) and
    /// resets the accumulators for the next batch. Allocation-free.
    ///
    /// # Panics
    /// If `gradient` is for another grid.
    pub fn take_gradient(&mut self, gradient: &mut Params) {
        assert_eq!(
            gradient.grid_size(),
            (self.network.height(), self.network.width()),
            "gradient grid"
        );
        let a = &self.acc;
        unpack_into(
            &a.encoder,
            gradient.encoder_weight.view_mut(),
            0,
            INPUT_CHANNELS,
        );
        unpack_into(
            &a.tracker_encoded,
            gradient.tracker_weight.view_mut(),
            0,
            ENCODER_CHANNELS,
        );
        unpack_into(
            &a.tracker_belief,
            gradient.tracker_weight.view_mut(),
            ENCODER_CHANNELS,
            BELIEF_CHANNELS,
        );
        unpack_into(
            &a.decoder,
            gradient.decoder_weight.view_mut(),
            0,
            BELIEF_CHANNELS,
        );
        for (g, &b) in gradient.encoder_bias.iter_mut().zip(&a.encoder_bias) {
            *g = b as f32;
        }
        for (g, &b) in gradient.tracker_bias.iter_mut().zip(&a.tracker_bias) {
            *g = b as f32;
        }
        gradient.decoder_bias[0] = a.decoder_bias as f32;
        a.initial_belief
            .write_chw(gradient.initial_belief.view_mut());
        self.acc.clear();
    }
}
