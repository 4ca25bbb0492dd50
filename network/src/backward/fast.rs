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
//! dW_dec += corr(dz_t, b_t),  dW_tr += corr(da_t, [e_t, b_{t−1}])   (weight gradients)
//! [de_t, carry_{t−1}] = conv(da_t, flip(W_tr)ᵀ)                 tracker input gradient, 16→24
//! dW_enc += corr(de_t ⊙ e_t ⊙ (1 − e_t), x_t)
//! ```
//! and `dL/db_0 = carry_0`. The transposed convolutions are the kernels'
//! ordinary convolutions with flipped, transposed weights: the decoder's by
//! [`crate::kernels::Kernels::conv`], the tracker's — like its forward
//! pass — by Winograd F(4, 5)
//! ([`crate::kernels::Kernels::conv5x5_winograd`], 40% of the direct
//! multiplications). The weight gradients are the `wgrad` kernels, the
//! tracker's in the Winograd domain (the `winograd` module: F(5, 4), the
//! dual of the forward transform, again 40% of the multiplications). The
//! element-wise steps are plain loops over contiguous rows (auto-vectorised;
//! a few percent of the time).
//!
//! Gradients accumulate in the kernels' packed `[ky][kx][ic][oc]` order over
//! every sequence of a batch and are converted to [`Params`] once.
//!
//! # A moving scanner
//! With per-step motions ([`SequenceWorkspace::accumulate_moving`], the
//! filter's [`StepMotion`]s), the tracker of step `t` reads `b'_{t−1} =
//! warp_t(b_{t−1}, b_0)` — the filter's plan and kernel — instead of
//! `b_{t−1}`, or `b_0` itself after a pose jump. The warp is linear in both,
//! so backward the carry becomes `warp_tᵀ(dL/db'_{t−1})`
//! ([`WarpPlan::warp_adjoint`]) and the cells that entered the grid add
//! their gradient to `dL/db_0`. Each step's plan is kept from the forward
//! pass (≈ 44 B a cell, for the whole capacity at once by the first
//! sequence that moves, so that a stationary trainer does not store them);
//! the warped belief is
//! not stored but recomputed for the tracker's weight gradient (one warp,
//! cheaper than 16 more stored channels). Steps without motion take exactly
//! the stationary path, bit for bit.
//!
//! Cost, per 100-step sequence (`trainer_process bench --json --seq-len 100
//! --iterations 20 [--ego-motion]`, the filter bench's scanner at 1 m/s and
//! 0.5 rad/s, 10 Hz: every step a sub-cell move and a turn; CPU time of the
//! iteration, median of three runs of 20 iterations each, AVX2, release, on
//! a 2-core EPYC shared with a training run): 114.8 → 122.9 ms at 50×50
//! (+7%, ≈ 81 µs a step) and 288.6 → 317.0 ms at 80×80 (+10%, ≈ 284 µs a
//! step) — more than the warp's kernels alone (plan, two warps and the
//! adjoint: ≈ 60 and 150 µs), the rest being the stored plans and beliefs
//! read back cold in the backward pass. The plans add 110 KB a step at
//! 50×50 (45.2 MB per 100 steps in all, beside 34.2 MB standing still)
//! and 282 KB at 80×80 (108.4 MB beside 80.2 MB).

use ndarray::s;
use thiserror::Error;

use super::BackwardOptions;
use super::wgrad::{KernelShape, PixelGrid, weight_gradient};
use super::winograd::TrackerWeightGradient;
use crate::forward::{Network, NetworkError};
use crate::kernels::{
    Activation, ConvWeights, KernelPath, PaddedHwc, WinogradScratch, WinogradWeights,
};
use crate::loss::{StepTarget, step_loss_from_logits};
use crate::model::{
    BELIEF_CHANNELS, DECODER_KERNEL, ENCODER_CHANNELS, ENCODER_KERNEL, INPUT_CHANNELS, Params,
    TRACKER_INPUT_CHANNELS,
};
use crate::warp::{StepMotion, WarpPlan};
use common::grid::Observation;

/// Why a sequence could not be run forward and backward.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SequenceError {
    /// The parameters do not fit the network (shape, grid, CPU).
    #[error(transparent)]
    Params(#[from] NetworkError),
    /// More steps than the workspace was built to store.
    #[error("Unable to back-propagate {steps} steps since the workspace stores at most {capacity}")]
    TooLong { steps: usize, capacity: usize },
    /// A sequence without steps.
    #[error("Unable to back-propagate an empty sequence")]
    Empty,
    /// A motion list that is neither empty nor one per step.
    #[error(
        "Unable to back-propagate {steps} steps with {motions} step motions (give one per step, or none)"
    )]
    Motions { steps: usize, motions: usize },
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
    /// The input is all unobserved (a dropped frame): `e_t` is the cached
    /// encoding of an empty frame and the encoder's weight gradient is zero.
    blank: bool,
    /// `x_t` as fed to the network (2 channels).
    input: PaddedHwc,
    /// `e_t` (8 channels).
    encoded: PaddedHwc,
    /// `dL/dz_t` (1 channel).
    dlogits: PaddedHwc,
    /// What the tracker of this step read as the previous belief.
    previous: Previous,
}

/// The tracker's belief input of one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Previous {
    /// `b_{t−1}` itself (no motion, or a motion that maps every cell onto
    /// itself).
    Kept,
    /// `b_{t−1}` resampled by the step's plan ([`SequenceWorkspace::plans`]).
    Warped,
    /// `b_0`: the pose jumped, the belief restarted.
    Initial,
}

/// Where the gradient of the previous step's belief `dL/db_{t−1}` is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Carry {
    /// Zero: the last step, or the next step restarted from `b_0`.
    None,
    /// Channels 8..24 of `dinput`, the tracker's input gradient.
    Input,
    /// `dcarry`, through the adjoint of the next step's warp.
    Warped,
}

/// The gradient accumulated over sequences, in the kernels' packed orders.
#[derive(Debug, Clone)]
struct Accumulators {
    /// `[7][7][2][8]`
    encoder: Vec<f32>,
    /// The tracker's, in the Winograd domain.
    tracker: TrackerWeightGradient,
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
        let d = DECODER_KERNEL * DECODER_KERNEL;
        Self {
            encoder: vec![0.0; e * INPUT_CHANNELS * ENCODER_CHANNELS],
            tracker: TrackerWeightGradient::new(height, width),
            decoder: vec![0.0; d * BELIEF_CHANNELS],
            encoder_bias: [0.0; ENCODER_CHANNELS],
            tracker_bias: [0.0; BELIEF_CHANNELS],
            decoder_bias: 0.0,
            initial_belief: PaddedHwc::zeros(height, width, BELIEF_CHANNELS),
        }
    }

    fn clear(&mut self) {
        self.encoder.fill(0.0);
        self.tracker.clear();
        self.decoder.fill(0.0);
        self.encoder_bias = [0.0; ENCODER_CHANNELS];
        self.tracker_bias = [0.0; BELIEF_CHANNELS];
        self.decoder_bias = 0.0;
        self.initial_belief.clear();
    }
}

/// Writes the packed `[ky][kx][ic][oc]` accumulator `acc` into a PyTorch
/// `[oc, ic, k, k]` gradient.
fn unpack_into(acc: &[f32], mut dst: ndarray::ArrayViewMut4<f32>) {
    let (oc, ic, k, _) = dst.dim();
    for ((o, i, ky, kx), v) in dst.indexed_iter_mut() {
        *v = acc[((ky * k + kx) * ic + i) * oc + o];
    }
}

/// Channels `first .. first + C` of every pixel of a buffer.
#[derive(Debug, Clone, Copy)]
struct Channels<'a> {
    buffer: &'a PaddedHwc,
    first: usize,
}

impl<'a> Channels<'a> {
    fn all(buffer: &'a PaddedHwc) -> Self {
        Self { buffer, first: 0 }
    }

    /// The interior pixels of row `y`, each `buffer.channels()` floats.
    fn row(&self, y: usize) -> &'a [f32] {
        let o = self.buffer.offset(y, 0);
        &self.buffer.as_slice()[o..o + self.buffer.width() * self.buffer.channels()]
    }
}

/// `out = (grad + carry) ⊙ s ⊙ (1 − s)` over the interior (the border stays
/// zero), where `s` is the sigmoid's output (`C` channels); adds each
/// channel's sum to `bias`. The gradient through a sigmoid layer, fused with
/// the sum of the two paths into `b_t` and with the bias gradient.
fn through_sigmoid<const C: usize>(
    grad: Channels,
    carry: Option<Channels>,
    output: &PaddedHwc,
    out: &mut PaddedHwc,
    bias: &mut [f64; C],
) {
    let (h, w, c) = output.dim();
    assert_eq!((c, out.dim()), (C, (h, w, C)), "sigmoid gradient shapes");
    for part in [Some(grad), carry].into_iter().flatten() {
        assert!(
            part.buffer.dim() == (h, w, part.buffer.channels())
                && part.first + C <= part.buffer.channels(),
            "sigmoid gradient input shapes"
        );
    }
    // Without a carry, add zeros from the output's own row (any C floats
    // per pixel would do; this keeps one loop for both cases).
    let (carry, carry_scale) = match carry {
        Some(c) => (c, 1.0),
        None => (Channels::all(output), 0.0),
    };
    let (gc, cc) = (grad.buffer.channels(), carry.buffer.channels());
    for y in 0..h {
        let mut sums = [0.0f32; C];
        let o = out.offset(y, 0);
        let d_row = &mut out.as_mut_slice()[o..o + w * C];
        let pixels = d_row
            .chunks_exact_mut(C)
            .zip(grad.row(y).chunks_exact(gc))
            .zip(carry.row(y).chunks_exact(cc))
            .zip(Channels::all(output).row(y).chunks_exact(C));
        for (((d, g), cr), s) in pixels {
            let (g, cr) = (&g[grad.first..][..C], &cr[carry.first..][..C]);
            for i in 0..C {
                let v = (g[i] + carry_scale * cr[i]) * s[i] * (1.0 - s[i]);
                d[i] = v;
                sums[i] += v;
            }
        }
        for (b, &s) in bias.iter_mut().zip(&sums) {
            *b += f64::from(s);
        }
    }
}

/// `acc += src` over the interior, `acc`'s channels from `src.first` on.
fn add_channels(acc: &mut PaddedHwc, src: Channels) {
    let (h, w, c) = acc.dim();
    let sc = src.buffer.channels();
    for y in 0..h {
        let o = acc.offset(y, 0);
        let row = &mut acc.as_mut_slice()[o..o + w * c];
        for (a, s) in row.chunks_exact_mut(c).zip(src.row(y).chunks_exact(sc)) {
            for (a, &s) in a.iter_mut().zip(&s[src.first..][..c]) {
                *a += s;
            }
        }
    }
}

/// `dst = src` over the interior, `dst`'s channels from `src.first` on.
fn copy_channels(dst: &mut PaddedHwc, src: Channels) {
    let (h, w, c) = dst.dim();
    let sc = src.buffer.channels();
    for y in 0..h {
        let o = dst.offset(y, 0);
        let row = &mut dst.as_mut_slice()[o..o + w * c];
        for (d, s) in row.chunks_exact_mut(c).zip(src.row(y).chunks_exact(sc)) {
            d.copy_from_slice(&s[src.first..][..c]);
        }
    }
}

/// Everything one sequence's forward and backward pass needs, allocated
/// once for a grid and a maximum length: per-step activations, scratch
/// buffers, repacked weights and the gradient accumulators. Nothing is
/// allocated per sequence or per step after [`SequenceWorkspace::new`]
/// (and, for a moving scanner, after its first moving sequence, which
/// allocates the per-step warp plans once).
#[derive(Debug, Clone)]
pub struct SequenceWorkspace {
    network: Network,
    /// `flip(W_dec)ᵀ`: 1 → 16 channels, 7×7.
    decoder_transposed: ConvWeights,
    /// `flip(W_tr)ᵀ`: 16 → 24 channels (encoder's 8, then the belief's 16), 5×5.
    tracker_transposed: WinogradWeights,
    /// Winograd scratch of the forward tracker and of the transposed one.
    tracker_scratch: WinogradScratch,
    transposed_scratch: WinogradScratch,
    steps: Vec<Stored>,
    /// `b_0 … b_T` (index `t` is `b_t`).
    beliefs: Vec<PaddedHwc>,
    /// The decoder's logits of the current step, `H·W`.
    logits: Vec<f32>,
    /// `dL/dz` of the current step, `H·W`.
    dlogits_plane: Vec<f32>,
    /// `dL/db_t` through the decoder.
    dbelief: PaddedHwc,
    /// The tracker's input gradient: `dL/de_t` (channels 0..8), then
    /// `dL/db_{t−1}` (8..24), which step `t − 1` adds to its decoder's.
    dinput: PaddedHwc,
    /// `dL/da_t` at the tracker's pre-activation.
    dtracker: PaddedHwc,
    /// `dL/d(pre-activation of e_t)`.
    dencoded_pre: PaddedHwc,
    /// Per step, the warp of its previous belief (meaningful where the
    /// step's [`Previous`] is `Warped`); empty until a sequence moves.
    plans: Vec<WarpPlan>,
    /// The warped previous belief of the current step (forward: the
    /// tracker's input; backward: recomputed for its weight gradient).
    warped: PaddedHwc,
    /// `dL/db'_{t−1}` copied out of `dinput`, the adjoint's input.
    dwarped: PaddedHwc,
    /// `dL/db_{t−1}` through the adjoint of step `t`'s warp.
    dcarry: PaddedHwc,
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
        let tracker_transposed = WinogradWeights::new(
            params.tracker_weight.view().permuted_axes([1, 0, 2, 3]),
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
            transposed_scratch: WinogradScratch::new(&tracker_transposed, w),
            tracker_transposed,
            network,
            steps: (0..capacity)
                .map(|_| Stored {
                    blank: false,
                    input: PaddedHwc::zeros(h, w, INPUT_CHANNELS),
                    encoded: PaddedHwc::zeros(h, w, ENCODER_CHANNELS),
                    dlogits: PaddedHwc::zeros(h, w, 1),
                    previous: Previous::Kept,
                })
                .collect(),
            beliefs: (0..=capacity)
                .map(|_| PaddedHwc::zeros(h, w, BELIEF_CHANNELS))
                .collect(),
            logits: vec![0.0; h * w],
            dlogits_plane: vec![0.0; h * w],
            dbelief: PaddedHwc::zeros(h, w, BELIEF_CHANNELS),
            dinput: PaddedHwc::zeros(h, w, TRACKER_INPUT_CHANNELS),
            dtracker: PaddedHwc::zeros(h, w, BELIEF_CHANNELS),
            dencoded_pre: PaddedHwc::zeros(h, w, ENCODER_CHANNELS),
            plans: Vec::new(),
            warped: PaddedHwc::zeros(h, w, BELIEF_CHANNELS),
            dwarped: PaddedHwc::zeros(h, w, BELIEF_CHANNELS),
            dcarry: PaddedHwc::zeros(h, w, BELIEF_CHANNELS),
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

    /// Bytes of the per-step activation store and, once a sequence has
    /// moved, warp plan (what grows with the capacity).
    pub fn stored_bytes_per_step(&self) -> usize {
        let s = &self.steps[0];
        let floats = s.input.as_slice().len()
            + s.encoded.as_slice().len()
            + s.dlogits.as_slice().len()
            + self.beliefs[0].as_slice().len();
        floats * std::mem::size_of::<f32>() + self.plans.first().map_or(0, WarpPlan::bytes)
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
        self.tracker_transposed.repack(
            params
                .tracker_weight
                .view()
                .permuted_axes([1, 0, 2, 3])
                .slice(flip),
            None,
        );
        self.beliefs[0].copy_from(self.network.initial_belief());
        Ok(())
    }

    fn check<'t>(
        &self,
        inputs: &[Observation],
        motions: &[StepMotion],
        targets: &impl Fn(usize) -> StepTarget<'t>,
    ) -> Result<(), SequenceError> {
        if inputs.is_empty() {
            return Err(SequenceError::Empty);
        }
        if !motions.is_empty() && motions.len() != inputs.len() {
            return Err(SequenceError::Motions {
                steps: inputs.len(),
                motions: motions.len(),
            });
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
    /// `scale = 1/(T·H·W)` gives the sequence loss of [`crate::loss`];
    /// a batch of `B` uses `1/(B·T·H·W)` for the gradient of the batch mean.
    /// Returns the sequence's loss at that scale.
    pub fn accumulate<'t>(
        &mut self,
        inputs: &[Observation],
        targets: impl Fn(usize) -> StepTarget<'t>,
        scale: f32,
    ) -> Result<f32, SequenceError> {
        self.accumulate_moving(inputs, &[], targets, scale)
    }

    /// [`SequenceWorkspace::accumulate`] for a moving scanner: before step
    /// `t`, the belief undergoes `motions[t]` (from step `t − 1`'s sensor
    /// frame into step `t`'s; at `t = 0` it applies to `b_0`), exactly as
    /// the filter's ego-motion compensation does — resampled by the same
    /// plan and kernel path, or restarted from `b_0` on a pose jump.
    /// `motions` is one per step, or empty for a stationary scanner (the
    /// same as all [`StepMotion::Still`], bit for bit).
    ///
    /// The first sequence that moves allocates the warp plans of the
    /// workspace's whole capacity; nothing is allocated after it.
    pub fn accumulate_moving<'t>(
        &mut self,
        inputs: &[Observation],
        motions: &[StepMotion],
        targets: impl Fn(usize) -> StepTarget<'t>,
        scale: f32,
    ) -> Result<f32, SequenceError> {
        self.check(inputs, motions, &targets)?;
        if self.plans.is_empty() && motions.iter().any(|m| matches!(m, StepMotion::Moved(_))) {
            let (h, w) = (self.network.height(), self.network.width());
            self.plans = (0..self.capacity()).map(|_| WarpPlan::new(h, w)).collect();
        }
        let loss = self.forward(inputs, motions, &targets, scale);
        self.backward(inputs.len());
        Ok(loss)
    }

    /// Decides step `t`'s previous belief for `motion` (planning the warp
    /// into `plans[t]`).
    fn previous_of(&mut self, t: usize, motion: Option<&StepMotion>) -> Previous {
        match motion {
            None | Some(StepMotion::Still) => Previous::Kept,
            Some(StepMotion::Jumped(_)) => Previous::Initial,
            Some(StepMotion::Moved(m)) => {
                self.plans[t].set(m);
                if self.plans[t].is_identity() {
                    Previous::Kept
                } else {
                    Previous::Warped
                }
            }
        }
    }

    /// Step `t`'s warped previous belief into `warped`.
    fn warp_previous(&mut self, t: usize) {
        self.plans[t].warp(
            self.network.kernels(),
            &self.beliefs[t],
            self.network.initial_belief(),
            &mut self.warped,
        );
    }

    fn forward<'t>(
        &mut self,
        inputs: &[Observation],
        motions: &[StepMotion],
        targets: &impl Fn(usize) -> StepTarget<'t>,
        scale: f32,
    ) -> f32 {
        let kernels = self.network.kernels();
        let w = self.network.width();
        let mut loss = 0.0f32;
        for (t, x) in inputs.iter().enumerate() {
            let previous = self.previous_of(t, motions.get(t));
            if previous == Previous::Warped {
                self.warp_previous(t);
            }
            let stored = &mut self.steps[t];
            stored.previous = previous;
            stored.input.fill_from_chw(x.data.view());
            stored.blank = x.as_slice().iter().all(|&v| v == 0.0);
            if stored.blank {
                // Bit-identical: the network caches the same kernel's output
                // for an all-zero input.
                stored.encoded.copy_from(self.network.empty_encoded());
            } else {
                kernels.conv(
                    self.network.encoder_weights(),
                    &[&stored.input],
                    &mut stored.encoded,
                    Activation::Sigmoid,
                );
            }
            let (before, after) = self.beliefs.split_at_mut(t + 1);
            let belief_prev = match previous {
                Previous::Kept => &before[t],
                Previous::Warped => &self.warped,
                // `b_0`, as `set_params` copied it from the network.
                Previous::Initial => &before[0],
            };
            kernels.conv5x5_winograd(
                self.network.tracker_weights(),
                &[&stored.encoded, belief_prev],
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
        let learn_initial = self.options.learn_initial_belief;
        // Where `dL/db_t` from step `t + 1` is, for step `t`.
        let mut carry = Carry::None;
        for t in (0..steps).rev() {
            let previous = self.steps[t].previous;
            if previous == Previous::Warped {
                self.warp_previous(t);
            }
            let stored = &self.steps[t];
            let belief = &self.beliefs[t + 1];
            let belief_prev = match previous {
                Previous::Kept => &self.beliefs[t],
                Previous::Warped => &self.warped,
                Previous::Initial => &self.beliefs[0],
            };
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
                KernelShape::square(DECODER_KERNEL),
                &mut self.acc.decoder,
            );
            // Tracker: through its sigmoid, then weights and inputs.
            let carried = match carry {
                Carry::None => None,
                Carry::Input => Some(Channels {
                    buffer: &self.dinput,
                    first: ENCODER_CHANNELS,
                }),
                Carry::Warped => Some(Channels::all(&self.dcarry)),
            };
            through_sigmoid::<BELIEF_CHANNELS>(
                Channels::all(&self.dbelief),
                carried,
                belief,
                &mut self.dtracker,
                &mut self.acc.tracker_bias,
            );
            self.acc
                .tracker
                .accumulate(&kernels, &self.dtracker, &stored.encoded, belief_prev);
            kernels.conv5x5_winograd(
                &self.tracker_transposed,
                &[&self.dtracker],
                &mut self.dinput,
                Activation::Identity,
                &mut self.transposed_scratch,
            );
            // Encoder: through its sigmoid, then its weights (which a blank
            // input does not move).
            through_sigmoid::<ENCODER_CHANNELS>(
                Channels::all(&self.dinput),
                None,
                &stored.encoded,
                &mut self.dencoded_pre,
                &mut self.acc.encoder_bias,
            );
            if !stored.blank {
                weight_gradient(
                    &kernels,
                    &PixelGrid::of(&self.dencoded_pre),
                    &PixelGrid::of(&stored.input),
                    KernelShape::square(ENCODER_KERNEL),
                    &mut self.acc.encoder,
                );
            }
            // `dL/db'_{t−1}` (channels 8..24 of `dinput`) back through the
            // step's motion.
            let input_carry = Channels {
                buffer: &self.dinput,
                first: ENCODER_CHANNELS,
            };
            carry = match previous {
                Previous::Kept => Carry::Input,
                Previous::Initial => {
                    if learn_initial {
                        add_channels(&mut self.acc.initial_belief, input_carry);
                    }
                    Carry::None
                }
                Previous::Warped => {
                    copy_channels(&mut self.dwarped, input_carry);
                    self.plans[t].warp_adjoint(
                        kernels,
                        &self.dwarped,
                        &mut self.dcarry,
                        learn_initial.then_some(&mut self.acc.initial_belief),
                    );
                    Carry::Warped
                }
            };
        }
        if learn_initial {
            match carry {
                Carry::None => {}
                Carry::Input => add_channels(
                    &mut self.acc.initial_belief,
                    Channels {
                        buffer: &self.dinput,
                        first: ENCODER_CHANNELS,
                    },
                ),
                Carry::Warped => {
                    add_channels(&mut self.acc.initial_belief, Channels::all(&self.dcarry));
                }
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
        unpack_into(&a.encoder, gradient.encoder_weight.view_mut());
        a.tracker.write(gradient.tracker_weight.view_mut());
        unpack_into(&a.decoder, gradient.decoder_weight.view_mut());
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
