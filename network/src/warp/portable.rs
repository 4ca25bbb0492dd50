//! The portable path of the warp: plain Rust over each cell's contiguous
//! channels, which LLVM vectorises for the compilation target. Separate
//! multiplies and adds (`f32::mul_add` without a hardware FMA is a library
//! call), in the SIMD paths' order.

use std::ops::Range;

use super::{CellKind, WarpPlan};
use crate::kernels::PaddedHwc;

/// The floats of padded pixel `pixel` in a buffer of `c` channels.
#[inline(always)]
fn channels(pixel: u32, c: usize) -> Range<usize> {
    pixel as usize * c..(pixel as usize + 1) * c
}

/// See [`WarpPlan::warp`] (shapes checked by the caller).
pub(super) fn warp(plan: &WarpPlan, src: &PaddedHwc, initial: &PaddedHwc, dst: &mut PaddedHwc) {
    let c = dst.channels();
    let (src, initial) = (src.as_slice(), initial.as_slice());
    let dst = dst.as_mut_slice();
    for cell in &plan.cells {
        let own = channels(cell.pixel, c);
        match cell.kind {
            CellKind::Copy => dst[own].copy_from_slice(&src[channels(cell.taps[0], c)]),
            CellKind::Initial => dst[own.clone()].copy_from_slice(&initial[own]),
            CellKind::Blend => {
                let [s0, s1, s2, s3] = cell.taps.map(|t| &src[channels(t, c)]);
                let [w0, w1, w2, w3] = cell.weights;
                let out = &mut dst[own.clone()];
                for ((((o, a), b), d), e) in out.iter_mut().zip(s0).zip(s1).zip(s2).zip(s3) {
                    *o = w0 * a + w1 * b + w2 * d + w3 * e;
                }
                if cell.initial != 0.0 {
                    for (o, i) in out.iter_mut().zip(&initial[own]) {
                        *o += cell.initial * i;
                    }
                }
            }
        }
    }
}

/// See [`WarpPlan::warp_adjoint`] (shapes checked, `grad_src`'s interior
/// zeroed by the caller).
#[cfg(feature = "backward")]
pub(super) fn warp_adjoint(
    plan: &WarpPlan,
    grad_dst: &PaddedHwc,
    grad_src: &mut PaddedHwc,
    mut grad_initial: Option<&mut PaddedHwc>,
) {
    let c = grad_dst.channels();
    let grad_dst = grad_dst.as_slice();
    let grad_src = grad_src.as_mut_slice();
    let range = |pixel: u32| channels(pixel, c);
    let add = |into: &mut [f32], weight: f32, g: &[f32]| {
        for (v, g) in into.iter_mut().zip(g) {
            *v += weight * g;
        }
    };
    for cell in &plan.cells {
        let g = &grad_dst[range(cell.pixel)];
        match cell.kind {
            CellKind::Copy => {
                for (v, g) in grad_src[range(cell.taps[0])].iter_mut().zip(g) {
                    *v += g;
                }
            }
            CellKind::Initial => {
                if let Some(gi) = grad_initial.as_deref_mut() {
                    for (v, g) in gi.as_mut_slice()[range(cell.pixel)].iter_mut().zip(g) {
                        *v += g;
                    }
                }
            }
            CellKind::Blend => {
                for (&t, &w) in cell.taps.iter().zip(&cell.weights) {
                    add(&mut grad_src[range(t)], w, g);
                }
                if let Some(gi) = grad_initial.as_deref_mut()
                    && cell.initial != 0.0
                {
                    add(&mut gi.as_mut_slice()[range(cell.pixel)], cell.initial, g);
                }
            }
        }
    }
}
