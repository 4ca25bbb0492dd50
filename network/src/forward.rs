//! The fast forward step of the network: repacked weights ([`Network`]),
//! preallocated buffers ([`Workspace`]) and the recurrent state ([`Belief`]).
//!
//! ```text
//! e   = σ(conv7x7(x_t, 2→8))                      Network::encode
//! b_t = σ(conv5x5(concat[e, b_{t−1}], 24→16))     Network::track
//! p_t = σ(conv7x7(b_t, 16→1))                     Network::decode
//! ```
//!
//! The encoder and decoder are direct convolutions ([`Kernels::conv`],
//! [`Kernels::conv_to_plane`]); the tracker, 86% of the FLOPs, uses
//! Winograd F(4, 5) ([`Kernels::conv5x5_winograd`]) on every path, because
//! the direct tracker alone already needs ~0.43 ms at the measured FMA peak
//! of the target core (see `kernels/winograd.rs` for the accuracy).
//!
//! # Prediction ahead
//! An all-unobserved frame encodes to the same `e` at every step, so the
//! tracker's pre-activation splits into the belief's share and a constant
//! map, `bias + conv5x5(e_empty, W_e)`, computed once per weights
//! ([`Network::set_params`]). A predicted step convolves the 16 belief
//! channels only (2/3 of the tracker's products, no encoder, no decoder
//! until the last step). The split changes the float summation order, so a
//! prediction matches explicit empty steps to rounding (the tests hold it to
//! ≤ 1e-5 after 10 steps on every path, and to the reference), not bit for bit.
//!
//! Measured at 50×50 on AVX2 (criterion `net`, thread CPU time, a 2-core
//! EPYC shared with a training run): a predicted step costs 201 µs against
//! the full tracker's 268 µs, so `predict(10)` takes 2.01 ms (5.2 steps of
//! 385 µs). The belief-only M step is 72% of it (perf); going further needs
//! fewer products (e.g. a 2-D Winograd transform), not less bookkeeping.
//!
//! Nothing here allocates after construction: [`Network::step`],
//! [`Network::step_into`], [`Network::predict`], [`Network::advance_empty`]
//! and [`Network::set_params`]
//! only touch buffers made by [`Network::new`], [`Workspace::new`] and
//! [`Belief::new`] (the `no_alloc` integration test counts). Every output
//! matches [`crate::reference::step`] to ≤ 1e-5 on every
//! [`KernelPath`].
//!
//! Activations are [`PaddedHwc`] buffers (channels-last inside a zero
//! border); [`Belief`] and [`PaddedHwc`] convert to and from the `[C, H, W]`
//! ndarray layout of [`Params`] and the reference.

use ndarray::{ArrayView3, ArrayViewMut3};
use thiserror::Error;

use super::kernels::{
    Activation, ConvWeights, KernelPath, Kernels, PaddedHwc, PathUnavailable, WinogradScratch,
    WinogradWeights,
};
use super::model::{
    BELIEF_CHANNELS, DECODER_WEIGHT_SHAPE, ENCODER_CHANNELS, ENCODER_WEIGHT_SHAPE, INPUT_CHANNELS,
    Params, ParamsError, TRACKER_WEIGHT_SHAPE,
};
use common::grid::{Observation, Occupancy};

/// Why [`Network::new`] or [`Network::set_params`] refused parameters.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum NetworkError {
    /// The requested kernels cannot run on this CPU.
    #[error(transparent)]
    PathUnavailable(#[from] PathUnavailable),
    /// The tensors are not the model: a wrong shape (hand-built or corrupt
    /// parameters) or an empty grid.
    #[error(transparent)]
    Params(#[from] ParamsError),
    /// `set_params` got parameters for another grid than the network's.
    #[error(
        "Unable to swap in parameters for a {found_h}x{found_w} grid since the network runs a {height}x{width} grid"
    )]
    GridChanged {
        height: usize,
        width: usize,
        found_h: usize,
        found_w: usize,
    },
}

/// Why a step, prediction or reset refused its arguments: a buffer or grid
/// whose shape differs from the network's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error(
    "Unable to run the network since the {what} is {found:?} (height, width, channels) but must be {expected:?}"
)]
pub struct ShapeError {
    /// Which argument: "observation", "occupancy", "belief", "workspace", "encoded".
    pub what: &'static str,
    pub expected: [usize; 3],
    pub found: [usize; 3],
}

/// The recurrent state `b_t` (16 channels per cell), in the kernels'
/// layout. Make one per filter with [`Belief::new`] and keep it.
#[derive(Debug, Clone)]
pub struct Belief {
    state: PaddedHwc,
}

impl Belief {
    /// The network's initial belief `b_0`.
    pub fn new(network: &Network) -> Self {
        Self {
            state: network.initial_belief.clone(),
        }
    }

    /// An all-zero belief for a `height × width` grid (a store for a trainer's
    /// per-step beliefs; overwrite it before use).
    pub fn zeros(height: usize, width: usize) -> Self {
        Self {
            state: PaddedHwc::zeros(height, width, BELIEF_CHANNELS),
        }
    }

    /// A belief holding a `[16, H, W]` tensor.
    ///
    /// # Errors
    /// If the tensor does not have 16 channels.
    pub fn from_chw(chw: ArrayView3<f32>) -> Result<Self, ShapeError> {
        let (c, h, w) = chw.dim();
        check("belief", [h, w, BELIEF_CHANNELS], [h, w, c])?;
        Ok(Self {
            state: PaddedHwc::from_chw(chw),
        })
    }

    /// Back to `b_0`, without allocating.
    pub fn reset_to_initial(&mut self, network: &Network) -> Result<(), ShapeError> {
        network.check_belief(self)?;
        self.state.copy_from(&network.initial_belief);
        Ok(())
    }

    /// Overwrites the belief with a `[16, H, W]` tensor, without allocating.
    pub fn load_chw(&mut self, chw: ArrayView3<f32>) -> Result<(), ShapeError> {
        let (c, h, w) = chw.dim();
        let (sh, sw, sc) = self.state.dim();
        check("belief", [sh, sw, sc], [h, w, c])?;
        self.state.fill_from_chw(chw);
        Ok(())
    }

    /// The belief as a new `[16, H, W]` tensor.
    pub fn to_chw(&self) -> ndarray::Array3<f32> {
        self.state.to_chw()
    }

    /// Writes the belief into a `[16, H, W]` tensor.
    pub fn write_chw(&self, chw: ArrayViewMut3<f32>) -> Result<(), ShapeError> {
        let (c, h, w) = chw.dim();
        let (sh, sw, sc) = self.state.dim();
        check("belief", [h, w, c], [sh, sw, sc])?;
        self.state.write_chw(chw);
        Ok(())
    }

    /// The state in the kernels' layout (16 channels).
    #[inline]
    pub fn hwc(&self) -> &PaddedHwc {
        &self.state
    }

    /// The state in the kernels' layout, mutable (keep the border zero).
    #[inline]
    pub fn hwc_mut(&mut self) -> &mut PaddedHwc {
        &mut self.state
    }

    /// Copies another belief of the same grid, without allocating.
    pub fn copy_from(&mut self, other: &Belief) -> Result<(), ShapeError> {
        let (h, w, c) = other.state.dim();
        let (sh, sw, sc) = self.state.dim();
        check("belief", [sh, sw, sc], [h, w, c])?;
        self.state.copy_from(&other.state);
        Ok(())
    }
}

/// Every scratch buffer a step or prediction needs, allocated once per grid.
#[derive(Debug, Clone)]
pub struct Workspace {
    /// `x_t` repacked into the kernels' layout.
    observation: PaddedHwc,
    /// `e` of the current step.
    encoded: PaddedHwc,
    /// Where the tracker writes `b_t` before it is swapped into the belief.
    spare: PaddedHwc,
    /// The running belief of a prediction.
    predicted: PaddedHwc,
    /// The tracker's transformed input rows and products.
    winograd: WinogradScratch,
    /// The same for the belief-only tracker of a predicted step.
    winograd_belief: WinogradScratch,
}

impl Workspace {
    /// Buffers for the network's grid.
    pub fn new(network: &Network) -> Self {
        let (h, w) = (network.height, network.width);
        Self {
            observation: PaddedHwc::zeros(h, w, INPUT_CHANNELS),
            encoded: PaddedHwc::zeros(h, w, ENCODER_CHANNELS),
            spare: PaddedHwc::zeros(h, w, BELIEF_CHANNELS),
            predicted: PaddedHwc::zeros(h, w, BELIEF_CHANNELS),
            winograd: WinogradScratch::new(&network.tracker, w),
            winograd_belief: WinogradScratch::new(&network.tracker_belief, w),
        }
    }
}

/// The network's parameters repacked for one grid size and one
/// [`KernelPath`]: everything a step reads but never writes.
#[derive(Debug, Clone)]
pub struct Network {
    kernels: Kernels,
    height: usize,
    width: usize,
    encoder: ConvWeights,
    tracker: WinogradWeights,
    decoder: ConvWeights,
    initial_belief: PaddedHwc,
    /// The tracker's belief channels alone, without the bias: a predicted
    /// step's convolution.
    tracker_belief: WinogradWeights,
    /// `e` of an all-unobserved frame (the encoder run on zeros, by the same
    /// kernel as a step's).
    empty_encoded: PaddedHwc,
    /// The tracker's pre-activation for `empty_encoded` and a zero belief
    /// (`bias + conv5x5(e_empty, W_e)`): what a predicted step adds to the
    /// belief's share.
    empty_preactivation: PaddedHwc,
    /// The zero inputs the two maps above are computed from and the
    /// tracker's scratch for it, kept so that [`Network::set_params`] need
    /// not allocate.
    zero_observation: PaddedHwc,
    zero_belief: PaddedHwc,
    refresh_scratch: WinogradScratch,
}

impl Network {
    /// Repacks `params` for `path` and the grid of `params.initial_belief`.
    pub fn new(params: &Params, path: KernelPath) -> Result<Self, NetworkError> {
        let kernels = Kernels::new(path)?;
        check_params(params)?;
        let (height, width) = params.grid_size();
        let tracker = WinogradWeights::new(
            params.tracker_weight.view(),
            Some(params.tracker_bias.view()),
            &[ENCODER_CHANNELS, BELIEF_CHANNELS],
        );
        let refresh_scratch = WinogradScratch::new(&tracker, width);
        let mut net = Self {
            kernels,
            height,
            width,
            encoder: ConvWeights::new(
                params.encoder_weight.view(),
                Some(params.encoder_bias.view()),
                &[INPUT_CHANNELS],
            ),
            tracker,
            decoder: ConvWeights::new(
                params.decoder_weight.view(),
                Some(params.decoder_bias.view()),
                &[BELIEF_CHANNELS],
            ),
            initial_belief: PaddedHwc::from_chw(params.initial_belief.view()),
            tracker_belief: WinogradWeights::new(belief_weights(params), None, &[BELIEF_CHANNELS]),
            empty_encoded: PaddedHwc::zeros(height, width, ENCODER_CHANNELS),
            empty_preactivation: PaddedHwc::zeros(height, width, BELIEF_CHANNELS),
            zero_observation: PaddedHwc::zeros(height, width, INPUT_CHANNELS),
            zero_belief: PaddedHwc::zeros(height, width, BELIEF_CHANNELS),
            refresh_scratch,
        };
        net.refresh_empty_frame();
        Ok(net)
    }

    /// [`Network::new`] with the fastest path this CPU runs.
    pub fn with_best_path(params: &Params) -> Result<Self, NetworkError> {
        Self::new(params, KernelPath::detect())
    }

    /// Swaps in new parameters for the same grid, repacking in place without
    /// allocating. On error the network keeps its previous parameters.
    pub fn set_params(&mut self, params: &Params) -> Result<(), NetworkError> {
        check_params(params)?;
        let (h, w) = params.grid_size();
        if (h, w) != (self.height, self.width) {
            return Err(NetworkError::GridChanged {
                height: self.height,
                width: self.width,
                found_h: h,
                found_w: w,
            });
        }
        self.encoder.repack(
            params.encoder_weight.view(),
            Some(params.encoder_bias.view()),
        );
        self.tracker.repack(
            params.tracker_weight.view(),
            Some(params.tracker_bias.view()),
        );
        self.tracker_belief.repack(belief_weights(params), None);
        self.decoder.repack(
            params.decoder_weight.view(),
            Some(params.decoder_bias.view()),
        );
        self.initial_belief
            .fill_from_chw(params.initial_belief.view());
        self.refresh_empty_frame();
        Ok(())
    }

    /// Recomputes the empty frame's `e` and its share of the tracker's
    /// pre-activation for the current weights. The share is the whole
    /// tracker run on `[e_empty, 0]` without the sigmoid: the zero belief
    /// adds exact zeros, so it is `bias + conv5x5(e_empty, W_e)` by the
    /// step's own kernel.
    fn refresh_empty_frame(&mut self) {
        self.kernels.conv(
            &self.encoder,
            &[&self.zero_observation],
            &mut self.empty_encoded,
            Activation::Sigmoid,
        );
        self.kernels.conv5x5_winograd(
            &self.tracker,
            &[&self.empty_encoded, &self.zero_belief],
            &mut self.empty_preactivation,
            Activation::Identity,
            &mut self.refresh_scratch,
        );
    }

    #[inline]
    pub fn path(&self) -> KernelPath {
        self.kernels.path()
    }

    /// The kernels this network runs (for layer-level use, e.g. a backward pass).
    #[inline]
    pub fn kernels(&self) -> Kernels {
        self.kernels
    }

    #[inline]
    pub fn height(&self) -> usize {
        self.height
    }

    #[inline]
    pub fn width(&self) -> usize {
        self.width
    }

    /// The repacked encoder (one segment of 2 channels, 8 outputs, 7×7).
    pub fn encoder_weights(&self) -> &ConvWeights {
        &self.encoder
    }

    /// The transformed tracker (segments of 8 and 16 channels, 16 outputs, 5×5).
    pub fn tracker_weights(&self) -> &WinogradWeights {
        &self.tracker
    }

    /// The repacked decoder (one segment of 16 channels, 1 output, 7×7).
    pub fn decoder_weights(&self) -> &ConvWeights {
        &self.decoder
    }

    /// `b_0` in the kernels' layout.
    pub fn initial_belief(&self) -> &PaddedHwc {
        &self.initial_belief
    }

    /// `e` for an all-unobserved frame.
    pub fn empty_encoded(&self) -> &PaddedHwc {
        &self.empty_encoded
    }

    /// One step: `b_{t−1} → b_t` in `belief` (double-buffered through the
    /// workspace: the two buffers are swapped, nothing is copied), and `p_t`
    /// into `occupancy`.
    pub fn step(
        &self,
        ws: &mut Workspace,
        belief: &mut Belief,
        observation: &Observation,
        occupancy: &mut Occupancy,
    ) -> Result<(), ShapeError> {
        self.check_workspace(ws)?;
        self.check_belief(belief)?;
        self.check_occupancy(occupancy)?;
        self.pack_observation(ws, observation)?;
        self.encode_packed(&ws.observation, &mut ws.encoded);
        self.track_unchecked(&ws.encoded, &belief.state, &mut ws.spare, &mut ws.winograd);
        std::mem::swap(&mut belief.state, &mut ws.spare);
        self.decode_unchecked(&belief.state, occupancy);
        Ok(())
    }

    /// One step that keeps every activation a backward pass needs, in
    /// caller-owned buffers: `e` into `encoded` (8 channels), `b_t` into
    /// `next`, `p_t` into `occupancy`; `prev` (`b_{t−1}`) is only read.
    pub fn step_into(
        &self,
        ws: &mut Workspace,
        prev: &Belief,
        observation: &Observation,
        encoded: &mut PaddedHwc,
        next: &mut Belief,
        occupancy: &mut Occupancy,
    ) -> Result<(), ShapeError> {
        self.check_workspace(ws)?;
        self.check_belief(prev)?;
        self.check_belief(next)?;
        self.check_occupancy(occupancy)?;
        self.check_hwc("encoded", encoded, ENCODER_CHANNELS)?;
        self.pack_observation(ws, observation)?;
        self.encode_packed(&ws.observation, encoded);
        self.track_unchecked(encoded, &prev.state, &mut next.state, &mut ws.winograd);
        self.decode_unchecked(&next.state, occupancy);
        Ok(())
    }

    /// `p` after `steps` further all-unobserved frames, without changing
    /// `belief` (`steps = 0` decodes `belief` itself). Equal, to rounding
    /// (see the module's "Prediction ahead"), to running [`Network::step`]
    /// with [`Observation::empty`] `steps` times; only the last belief is
    /// decoded.
    pub fn predict(
        &self,
        ws: &mut Workspace,
        belief: &Belief,
        steps: usize,
        occupancy: &mut Occupancy,
    ) -> Result<(), ShapeError> {
        self.check_workspace(ws)?;
        self.check_belief(belief)?;
        self.check_occupancy(occupancy)?;
        if steps == 0 {
            self.decode_unchecked(&belief.state, occupancy);
            return Ok(());
        }
        self.track_empty(&belief.state, steps, ws);
        self.decode_unchecked(&ws.predicted, occupancy);
        Ok(())
    }

    /// Advances `belief` by `steps` all-unobserved frames in place, without
    /// decoding (scans a stream missed, run before its next scan): the
    /// belief [`Network::predict`] would decode.
    pub fn advance_empty(
        &self,
        ws: &mut Workspace,
        belief: &mut Belief,
        steps: usize,
    ) -> Result<(), ShapeError> {
        self.check_workspace(ws)?;
        self.check_belief(belief)?;
        if steps > 0 {
            self.track_empty(&belief.state, steps, ws);
            std::mem::swap(&mut belief.state, &mut ws.predicted);
        }
        Ok(())
    }

    /// `steps ≥ 1` predicted tracker steps from `start` into `ws.predicted`
    /// (double-buffered through `ws.spare`): the belief channels convolved,
    /// the empty frame's constant share added.
    fn track_empty(&self, start: &PaddedHwc, steps: usize, ws: &mut Workspace) {
        self.track_empty_step(start, &mut ws.predicted, &mut ws.winograd_belief);
        for _ in 1..steps {
            self.track_empty_step(&ws.predicted, &mut ws.spare, &mut ws.winograd_belief);
            std::mem::swap(&mut ws.predicted, &mut ws.spare);
        }
    }

    fn track_empty_step(
        &self,
        prev: &PaddedHwc,
        next: &mut PaddedHwc,
        scratch: &mut WinogradScratch,
    ) {
        self.kernels.conv5x5_winograd_add(
            &self.tracker_belief,
            &[prev],
            &self.empty_preactivation,
            next,
            Activation::Sigmoid,
            scratch,
        );
    }

    /// The encoder alone: `encoded = σ(conv7x7(x_t))` (8 channels).
    pub fn encode(
        &self,
        ws: &mut Workspace,
        observation: &Observation,
        encoded: &mut PaddedHwc,
    ) -> Result<(), ShapeError> {
        self.check_workspace(ws)?;
        self.check_hwc("encoded", encoded, ENCODER_CHANNELS)?;
        self.pack_observation(ws, observation)?;
        self.encode_packed(&ws.observation, encoded);
        Ok(())
    }

    /// The tracker alone: `next = σ(conv5x5(concat[encoded, prev]))`.
    pub fn track(
        &self,
        ws: &mut Workspace,
        encoded: &PaddedHwc,
        prev: &Belief,
        next: &mut Belief,
    ) -> Result<(), ShapeError> {
        self.check_workspace(ws)?;
        self.check_hwc("encoded", encoded, ENCODER_CHANNELS)?;
        self.check_belief(prev)?;
        self.check_belief(next)?;
        self.track_unchecked(encoded, &prev.state, &mut next.state, &mut ws.winograd);
        Ok(())
    }

    /// The decoder alone: `occupancy = σ(conv7x7(belief))`.
    pub fn decode(&self, belief: &Belief, occupancy: &mut Occupancy) -> Result<(), ShapeError> {
        self.check_belief(belief)?;
        self.check_occupancy(occupancy)?;
        self.decode_unchecked(&belief.state, occupancy);
        Ok(())
    }

    fn pack_observation(
        &self,
        ws: &mut Workspace,
        observation: &Observation,
    ) -> Result<(), ShapeError> {
        let (c, h, w) = observation.data.dim();
        check(
            "observation",
            [self.height, self.width, INPUT_CHANNELS],
            [h, w, c],
        )?;
        ws.observation.fill_from_chw(observation.data.view());
        Ok(())
    }

    fn encode_packed(&self, observation: &PaddedHwc, encoded: &mut PaddedHwc) {
        self.kernels
            .conv(&self.encoder, &[observation], encoded, Activation::Sigmoid);
    }

    fn track_unchecked(
        &self,
        encoded: &PaddedHwc,
        prev: &PaddedHwc,
        next: &mut PaddedHwc,
        scratch: &mut WinogradScratch,
    ) {
        self.kernels.conv5x5_winograd(
            &self.tracker,
            &[encoded, prev],
            next,
            Activation::Sigmoid,
            scratch,
        );
    }

    fn decode_unchecked(&self, belief: &PaddedHwc, occupancy: &mut Occupancy) {
        self.kernels.conv_to_plane(
            &self.decoder,
            belief,
            occupancy.as_slice_mut(),
            Activation::Sigmoid,
        );
    }

    fn check_hwc(
        &self,
        what: &'static str,
        buf: &PaddedHwc,
        channels: usize,
    ) -> Result<(), ShapeError> {
        let (h, w, c) = buf.dim();
        check(what, [self.height, self.width, channels], [h, w, c])
    }

    fn check_belief(&self, belief: &Belief) -> Result<(), ShapeError> {
        self.check_hwc("belief", &belief.state, BELIEF_CHANNELS)
    }

    fn check_occupancy(&self, occupancy: &Occupancy) -> Result<(), ShapeError> {
        let (h, w) = occupancy.data.dim();
        check("occupancy", [self.height, self.width, 1], [h, w, 1])
    }

    fn check_workspace(&self, ws: &Workspace) -> Result<(), ShapeError> {
        let (h, w, _) = ws.spare.dim();
        check(
            "workspace",
            [self.height, self.width, BELIEF_CHANNELS],
            [h, w, BELIEF_CHANNELS],
        )
    }
}

/// The tracker's weights on the belief channels (`[16, 8..24, 5, 5]`), a
/// view: repacking from it does not allocate.
fn belief_weights(params: &Params) -> ndarray::ArrayView4<'_, f32> {
    params
        .tracker_weight
        .slice(ndarray::s![.., ENCODER_CHANNELS.., .., ..])
}

fn check(what: &'static str, expected: [usize; 3], found: [usize; 3]) -> Result<(), ShapeError> {
    if expected == found {
        Ok(())
    } else {
        Err(ShapeError {
            what,
            expected,
            found,
        })
    }
}

/// Checks every tensor's shape against the model's (the fields of
/// [`Params`] are public, so nothing else guarantees them).
fn check_params(params: &Params) -> Result<(), ParamsError> {
    let (h, w) = params.grid_size();
    let expect = [
        (
            "encoder.weight",
            params.encoder_weight.shape(),
            &ENCODER_WEIGHT_SHAPE[..],
        ),
        (
            "encoder.bias",
            params.encoder_bias.shape(),
            &[ENCODER_CHANNELS][..],
        ),
        (
            "tracker.weight",
            params.tracker_weight.shape(),
            &TRACKER_WEIGHT_SHAPE[..],
        ),
        (
            "tracker.bias",
            params.tracker_bias.shape(),
            &[BELIEF_CHANNELS][..],
        ),
        (
            "decoder.weight",
            params.decoder_weight.shape(),
            &DECODER_WEIGHT_SHAPE[..],
        ),
        ("decoder.bias", params.decoder_bias.shape(), &[1][..]),
        (
            "initial_belief",
            params.initial_belief.shape(),
            &[BELIEF_CHANNELS, h, w][..],
        ),
    ];
    for (tensor, found, expected) in expect {
        if found != expected {
            return Err(ParamsError::WrongShape {
                name: tensor,
                expected: expected.to_vec(),
                found: found.to_vec(),
            });
        }
    }
    if h == 0 || w == 0 {
        return Err(ParamsError::EmptyGrid {
            height: h,
            width: w,
        });
    }
    Ok(())
}
