//! Back-propagation through time for the Deep Tracking network: the loss of
//! a whole sequence and its gradient with respect to every parameter,
//! including the learned initial belief.
//!
//! * [`mod@reference`] — plain loops over `ndarray` tensors, the oracle.
//! * [`fast`] — the kernels' layout and SIMD paths, preallocated
//!   ([`fast::SequenceWorkspace`]); what the trainer runs.
//! * `wgrad` — the weight-gradient kernels the fast path adds to
//!   [`crate::kernels`]; `winograd` — the tracker's weight gradient by
//!   Winograd F(5, 4) on top of them.

pub mod fast;
pub mod reference;
mod wgrad;
mod winograd;

use super::model::Params;

/// What the backward pass differentiates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BackwardOptions {
    /// Learn the initial belief `b_0` (the paper) or keep it as given (the
    /// official code fixes it to zeros): when false its gradient is zero, so
    /// any optimiser leaves it unchanged.
    pub learn_initial_belief: bool,
}

impl Default for BackwardOptions {
    /// The paper's choice: `b_0` is learned.
    fn default() -> Self {
        Self {
            learn_initial_belief: true,
        }
    }
}

/// The result of one sequence's forward and backward pass.
#[derive(Debug, Clone)]
pub struct SequenceGradient {
    /// The sequence loss, normalised by `T·H·W` (see [`crate::loss`]).
    pub loss: f32,
    /// `dL/dθ` for every tensor of [`Params`], same shapes.
    pub gradient: Params,
}

/// A [`Params`] of the same shapes as `params`, all zeros.
pub(crate) fn zeros_like(params: &Params) -> Params {
    let mut zeros = params.clone();
    for t in zeros.tensors_mut() {
        t.fill(0.0);
    }
    zeros
}
