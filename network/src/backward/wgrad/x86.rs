//! The AVX2 + FMA and AVX-512 weight-gradient kernels: each form written
//! once, generic over the vector width ([`Vector`]: `__m256` or `__m512`),
//! and instantiated by thin `#[target_feature]` entry points with register
//! blocks sized for each path's register file.
//!
//! Per-output-channel form (`OC` = 16 or 8 output channels): the gradient
//! of one pixel is `R = OC / LANES` vectors `g`; a block of `JB`
//! consecutive `j = kx·C + ic` taps of one kernel row keeps `JB · R`
//! accumulators in registers while every pixel of the grid streams past:
//! `R` loads of `g`, then for each tap one broadcast of an input value at a
//! constant offset (folded into the FMA as an embedded broadcast on
//! AVX-512) feeding `R` FMAs, so the loop is FMA-bound.
//! * AVX-512, 16 channels: one zmm `g`, `JB = 24` (the row of the tracker's
//!   Winograd products: 24 input channels, one column).
//! * AVX2, 16 channels: two ymm `g`, `JB = 6` (12 accumulators, 15 of the 16
//!   registers with `g` and the broadcast).
//! * 8 channels (the encoder): one ymm `g`, `JB = 7`; the AVX-512 path uses
//!   the AVX2 instance too (ymm FMAs run at the same FLOP rate on Zen 4).
//!
//! Single-output form (the decoder, 1 output channel): the scalar gradient
//! is broadcast and multiplies whole input vectors, the `NV` vectors of one
//! kernel row (112 taps = 7 zmm or 14 ymm) in registers.
//!
//! Shapes whose rows the blocks do not divide go through the portable
//! kernels.
//!
//! # Safety
//! Every entry point needs a CPU with its features, and grids that satisfy
//! [`PixelGrid::assert_taps_inside`] (checked by the caller).

use std::arch::x86_64::*;

use super::{KernelShape, PixelGrid, portable};
use crate::kernels::vector::{Vector, load_block, store_block};

/// Taps of one kernel row in the decoder's single-output form (7 × 16).
const SINGLE_OUTPUT_ROW: usize = 112;

/// Per-output-channel form, 16 output channels, AVX2 + FMA.
///
/// # Safety
/// See the module.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn by_output_channel_16_avx2(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    // SAFETY: forwarded from the caller.
    unsafe { by_output_channel::<__m256, 2, 16, 6>(grad, input, shape, acc) }
}

/// Per-output-channel form, 8 output channels, AVX2 + FMA (both paths).
///
/// # Safety
/// See the module.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn by_output_channel_8_avx2(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    // SAFETY: forwarded from the caller.
    unsafe { by_output_channel::<__m256, 1, 8, 7>(grad, input, shape, acc) }
}

/// Single-output form, AVX2 + FMA.
///
/// # Safety
/// See the module.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn single_output_avx2(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    // SAFETY: forwarded from the caller.
    unsafe { single_output::<__m256, 14>(grad, input, shape, acc) }
}

/// Per-output-channel form, 16 output channels, AVX-512F.
///
/// # Safety
/// See the module.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn by_output_channel_16_avx512(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    // SAFETY: forwarded from the caller.
    unsafe { by_output_channel::<__m512, 1, 16, 24>(grad, input, shape, acc) }
}

/// Single-output form, AVX-512F.
///
/// # Safety
/// See the module.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn single_output_avx512(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    // SAFETY: forwarded from the caller.
    unsafe { single_output::<__m512, 7>(grad, input, shape, acc) }
}

/// The per-output-channel form with `OC = R · V::LANES` output channels in
/// register blocks of `JB` taps; rows of `kw·C` taps that `JB` does not
/// divide go through the portable kernel.
#[inline(always)]
unsafe fn by_output_channel<V: Vector, const R: usize, const OC: usize, const JB: usize>(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    const { assert!(OC == R * V::LANES) };
    let row = shape.cols * input.channels;
    if !row.is_multiple_of(JB) {
        portable::by_output_channel::<OC>(grad, input, shape, acc);
        return;
    }
    for ky in 0..shape.rows {
        for j0 in (0..row).step_by(JB) {
            let block = &mut acc[(ky * row + j0) * OC..][..JB * OC];
            // SAFETY: forwarded from the caller; `block` holds JB · OC floats.
            unsafe { register_block::<V, R, OC, JB>(grad, input, shape, ky, j0, block) };
        }
    }
}

/// One register block: `block[jj][oc] += Σ_pixels input[tap(j0 + jj)] · g[oc]`.
#[inline(always)]
unsafe fn register_block<V: Vector, const R: usize, const OC: usize, const JB: usize>(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    ky: usize,
    j0: usize,
    block: &mut [f32],
) {
    let c = input.channels;
    // SAFETY: `block` holds JB · OC floats; the caller checked that every
    // pixel of the grid and every tap of the kernel lies inside the buffers.
    unsafe {
        let p = block.as_mut_ptr();
        let mut a = [[V::zero(); R]; JB];
        for (jj, a) in a.iter_mut().enumerate() {
            *a = load_block(p.add(jj * OC));
        }
        for y in 0..grad.height {
            let mut gp = grad.data.as_ptr().add(grad.pixel(y, 0));
            let mut ip = input
                .data
                .as_ptr()
                .add(input.tap_row_start(y, ky, shape) + j0);
            for _ in 0..grad.width {
                let g = load_block::<V, R>(gp);
                for (jj, a) in a.iter_mut().enumerate() {
                    let v = V::splat(*ip.add(jj));
                    for (a, g) in a.iter_mut().zip(&g) {
                        *a = V::fmadd(v, *g, *a);
                    }
                }
                gp = gp.add(OC);
                ip = ip.add(c);
            }
        }
        for (jj, a) in a.iter().enumerate() {
            store_block(p.add(jj * OC), a);
        }
    }
}

/// The single-output form for rows of [`SINGLE_OUTPUT_ROW`] taps in `NV`
/// vectors; other shapes go through the portable kernel.
#[inline(always)]
unsafe fn single_output<V: Vector, const NV: usize>(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    const { assert!(NV * V::LANES == SINGLE_OUTPUT_ROW) };
    if shape.cols * input.channels != SINGLE_OUTPUT_ROW {
        portable::single_output(grad, input, shape, acc);
        return;
    }
    let c = input.channels;
    for ky in 0..shape.rows {
        let row = &mut acc[ky * SINGLE_OUTPUT_ROW..(ky + 1) * SINGLE_OUTPUT_ROW];
        // SAFETY: `row` holds NV vectors; the caller checked that every pixel
        // and tap lies inside the buffers.
        unsafe {
            let p = row.as_mut_ptr();
            let mut a = load_block::<V, NV>(p);
            for y in 0..grad.height {
                let mut gp = grad.data.as_ptr().add(grad.pixel(y, 0));
                let mut ip = input.data.as_ptr().add(input.tap_row_start(y, ky, shape));
                for _ in 0..grad.width {
                    let g = V::splat(*gp);
                    for (n, v) in a.iter_mut().enumerate() {
                        *v = V::fmadd(g, V::load(ip.add(n * V::LANES)), *v);
                    }
                    gp = gp.add(1);
                    ip = ip.add(c);
                }
            }
            store_block(p, &a);
        }
    }
}
