//! The AVX-512 path (F + VL): 512-bit vectors, 32 registers. Thin
//! `#[target_feature]` entry points that instantiate the width-generic
//! kernels of [`super::x86`] with `__m512` (and `__m256` for 8-channel
//! blocks) and choose strip widths for 32 registers.
//!
//! A 16-channel output block is one zmm per pixel, so a strip holds up to 25
//! pixels (25 accumulators + 1 weight vector; the input broadcasts are folded
//! into the FMAs as `{1to16}` memory operands) — two strips cover the
//! 50-wide grid exactly. 8-channel blocks use the `__m256` kernels compiled
//! with EVEX encodings, whose 32 ymm registers allow the same widths. The
//! Winograd M step holds one zmm per tile, so the 13 tiles of a 50-wide row
//! are one strip; the decoder reduces strips of 25 pixels.
//!
//! Zen 4 executes each zmm FMA as two 256-bit halves, so this path has the
//! same peak FLOP rate as AVX2 there; it wins by needing half the
//! instructions and loads per FLOP and by longer register blocks.

use std::arch::x86_64::*;

use super::vector::Vector;
use super::winograd::{self, ALPHA, MRow, WinogradScratch, WinogradWeights};
use super::x86::{self, PLANE_CHANNELS, WinogradRows, X86Winograd, strips};
use super::{Activation, ConvWeights, PaddedHwc, portable, strip_width, with_strip_width};

/// Strip widths compiled for both block sizes.
const WIDTHS: [usize; 10] = [1, 2, 3, 4, 6, 8, 12, 16, 20, 25];

/// See [`super::Kernels::conv`].
///
/// # Safety
/// The CPU must support AVX-512F/VL, AVX2 and FMA; shapes as checked by
/// `Kernels::conv`.
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
pub(super) unsafe fn conv(
    weights: &ConvWeights,
    inputs: &[&PaddedHwc],
    out: &mut PaddedHwc,
    activation: Activation,
) {
    let (height, width, oc) = out.dim();
    let n = strip_width(width, &WIDTHS);
    let mut ob = 0;
    while ob < oc {
        let wide = oc - ob >= 16;
        for (y, x0, valid) in strips(height, width, n) {
            // SAFETY: forwarded from the caller.
            unsafe {
                if wide {
                    with_strip_width!(
                        n,
                        [1, 2, 3, 4, 6, 8, 12, 16, 20, 25],
                        strip::<__m512, 1>(weights, inputs, out, activation, y, x0, valid, ob)
                    );
                } else {
                    with_strip_width!(
                        n,
                        [1, 2, 3, 4, 6, 8, 12, 16, 20, 25],
                        strip::<__m256, 1>(weights, inputs, out, activation, y, x0, valid, ob)
                    );
                }
            }
        }
        ob += if wide { 16 } else { 8 };
    }
}

/// [`x86::strip`] compiled for this path (one function per instance, so
/// that each strip width gets its own register allocation).
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn strip<V: Vector, const R: usize, const N: usize>(
    weights: &ConvWeights,
    inputs: &[&PaddedHwc],
    out: &mut PaddedHwc,
    activation: Activation,
    y: usize,
    x0: usize,
    valid: usize,
    ob: usize,
) {
    // SAFETY: forwarded from the caller.
    unsafe { x86::strip::<V, R, N>(weights, inputs, out, activation, y, x0, valid, ob) }
}

/// Strip widths compiled for [`conv_to_plane`] (two strips of 25 cover the
/// 50-wide grid exactly; 25 accumulators + 1 weight vector fit the
/// registers).
const PLANE_WIDTHS: [usize; 2] = [16, 25];

/// See [`super::Kernels::conv_to_plane`]: strips of up to 25 pixels (one
/// zmm load per FMA, the weight vector reused across the strip), reduced in
/// groups of 16.
///
/// # Safety
/// The CPU must support AVX-512F/VL, AVX2 and FMA; shapes as checked by
/// `Kernels::conv_to_plane`.
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
pub(super) unsafe fn conv_to_plane(
    weights: &ConvWeights,
    input: &PaddedHwc,
    out: &mut [f32],
    activation: Activation,
) {
    if input.channels() != PLANE_CHANNELS {
        return portable::conv_to_plane(weights, input, out, activation);
    }
    let (height, width, _) = input.dim();
    let n = strip_width(width, &PLANE_WIDTHS);
    for (y, x0, valid) in strips(height, width, n) {
        // SAFETY: forwarded from the caller.
        unsafe {
            with_strip_width!(
                n,
                [16, 25],
                plane_strip::<__m512, 1>(weights, input, out, activation, y, x0, valid)
            );
        }
    }
}

/// [`x86::plane_strip`] compiled for this path.
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn plane_strip<V: Vector, const R: usize, const N: usize>(
    weights: &ConvWeights,
    input: &PaddedHwc,
    out: &mut [f32],
    activation: Activation,
    y: usize,
    x0: usize,
    valid: usize,
) {
    // SAFETY: forwarded from the caller.
    unsafe { x86::plane_strip::<V, R, N>(weights, input, out, activation, y, x0, valid) }
}

/// Tile-strip widths compiled for the Winograd M step.
const WINOGRAD_WIDTHS: [usize; 12] = [1, 2, 3, 4, 6, 8, 10, 12, 13, 16, 20, 25];

/// See [`super::Kernels::conv5x5_winograd`]. The M step works on 16-channel
/// blocks (one zmm per tile, broadcasts folded into the FMAs) and an
/// 8-channel block for a remainder.
///
/// # Safety
/// The CPU must support AVX-512F/VL, AVX2 and FMA; shapes as checked by the
/// caller.
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
pub(super) unsafe fn conv5x5_winograd(
    weights: &WinogradWeights,
    inputs: &[&PaddedHwc],
    out: &mut PaddedHwc,
    addend: Option<&PaddedHwc>,
    activation: Activation,
    scratch: &mut WinogradScratch,
) {
    // SAFETY: forwarded from the caller.
    unsafe {
        winograd::drive::<X86Winograd<Rows>>(weights, inputs, addend, out, scratch, activation)
    }
}

/// This path's M step and activation for [`X86Winograd`].
struct Rows;

impl WinogradRows for Rows {
    #[inline(always)]
    unsafe fn m_row(row: &MRow) {
        // SAFETY: `WinogradRows::m_row` is only called from `drive` inside this path's
        // AVX-512 entry point (`conv5x5_winograd`), so the CPU has the features
        // `winograd_m_row` enables, and `row`'s pointers come from `drive`, valid as `MRow`
        // states.
        unsafe { winograd_m_row(row) }
    }
    #[inline(always)]
    unsafe fn activate(p: *mut f32, len: usize, activation: Activation) {
        // SAFETY: as for `m_row`: called inside the AVX-512 entry point, with `p` one
        // output row of `len` floats from `drive`, which `activate_row` requires.
        unsafe { activate_row(p, len, activation) }
    }
}

/// Applies the activation to `len` contiguous floats (a multiple of 8):
/// zmm by zmm, then a ymm for a remainder of 8.
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
unsafe fn activate_row(p: *mut f32, len: usize, activation: Activation) {
    let full = len / 16 * 16;
    // SAFETY: `p` holds `len` floats.
    unsafe {
        x86::activate_contiguous::<__m512>(p, full, activation);
        x86::activate_contiguous::<__m256>(p.add(full), len - full, activation);
    }
}

#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
unsafe fn winograd_m_row(row: &MRow) {
    let n = strip_width(row.tiles, &WINOGRAD_WIDTHS);
    let mut ob = 0;
    while ob < row.out_channels {
        let wide = row.out_channels - ob >= 16;
        for xi in 0..ALPHA {
            for (_, t0, valid) in strips(1, row.tiles, n) {
                // SAFETY: `drive`'s pointers cover every tile plus the ring's slack.
                unsafe {
                    if wide {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 6, 8, 10, 12, 13, 16, 20, 25],
                            winograd_strip::<__m512, 1>(row, xi, ob, t0, valid)
                        );
                    } else {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 6, 8, 10, 12, 13, 16, 20, 25],
                            winograd_strip::<__m256, 1>(row, xi, ob, t0, valid)
                        );
                    }
                }
            }
        }
        ob += if wide { 16 } else { 8 };
    }
}

/// [`x86::winograd_strip`] compiled for this path.
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
unsafe fn winograd_strip<V: Vector, const R: usize, const N: usize>(
    row: &MRow,
    xi: usize,
    ob: usize,
    t0: usize,
    valid: usize,
) {
    // SAFETY: forwarded from the caller.
    unsafe { x86::winograd_strip::<V, R, N>(row, xi, ob, t0, valid) }
}
