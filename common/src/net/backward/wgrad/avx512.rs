//! AVX-512 weight-gradient kernels (32 zmm registers).
//!
//! Per-output-channel form with 16 output channels: the gradient of one
//! pixel is one zmm `g`; a block of `JB = 24` consecutive `j = kx·C + ic`
//! taps of one kernel row keeps 24 accumulators in registers while every
//! pixel of the grid streams past: one load of `g`, then 24 FMAs whose other
//! operand is a broadcast of one input value at a constant offset (folded
//! into the FMA as an embedded broadcast), so the loop is FMA-bound. 24 is
//! the row of the tracker's Winograd products (24 input channels, one
//! column).
//!
//! Single-output form (the decoder, 1 output channel): the scalar gradient
//! is broadcast and multiplies whole 16-channel input vectors, `NV` vectors
//! of one kernel row in registers.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use super::{KernelShape, PixelGrid};

/// Taps per register block for 16 output channels.
const JB16: usize = 24;

/// Per-output-channel form, 16 output channels. Rows of `kw·C` taps that
/// 24 does not divide go through the portable kernel.
///
/// # Safety
/// The CPU must support AVX-512F, and the grids must satisfy
/// [`PixelGrid::assert_taps_inside`] (checked by the caller).
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn by_output_channel_16(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    let row = shape.cols * input.channels;
    if !row.is_multiple_of(JB16) {
        super::portable::by_output_channel::<16>(grad, input, shape, acc);
        return;
    }
    for ky in 0..shape.rows {
        for j0 in (0..row).step_by(JB16) {
            let block = &mut acc[(ky * row + j0) * 16..][..JB16 * 16];
            // SAFETY: forwarded from the caller; `block` holds JB16 vectors.
            unsafe { block_16::<JB16>(grad, input, shape, ky, j0, block) };
        }
    }
}

/// One register block: `acc[jj][oc] += Σ_pixels input[tap(j0 + jj)] · g[oc]`.
#[target_feature(enable = "avx512f")]
unsafe fn block_16<const JB: usize>(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    ky: usize,
    j0: usize,
    block: &mut [f32],
) {
    let c = input.channels;
    let mut a = [_mm512_setzero_ps(); JB];
    for (jj, v) in a.iter_mut().enumerate() {
        // SAFETY: `block` holds JB·16 floats.
        *v = unsafe { _mm512_loadu_ps(block.as_ptr().add(jj * 16)) };
    }
    for y in 0..grad.height {
        // SAFETY: the caller checked that every pixel of the grid and every
        // tap of the kernel lies inside the buffers.
        unsafe {
            let mut gp = grad.data.as_ptr().add(grad.pixel(y, 0));
            let mut ip = input
                .data
                .as_ptr()
                .add(input.tap_row_start(y, ky, shape) + j0);
            for _ in 0..grad.width {
                let g = _mm512_loadu_ps(gp);
                for (jj, v) in a.iter_mut().enumerate() {
                    *v = _mm512_fmadd_ps(_mm512_set1_ps(*ip.add(jj)), g, *v);
                }
                gp = gp.add(16);
                ip = ip.add(c);
            }
        }
    }
    for (jj, v) in a.iter().enumerate() {
        // SAFETY: as above.
        unsafe { _mm512_storeu_ps(block.as_mut_ptr().add(jj * 16), *v) };
    }
}

/// Single-output form with rows of `kw·C = 112` taps (the decoder: 7 × 16);
/// other shapes go through the portable kernel.
///
/// # Safety
/// As [`by_output_channel_16`].
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn single_output(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    match shape.cols * input.channels {
        // SAFETY: forwarded from the caller.
        112 => unsafe { single_output_rows::<7>(grad, input, shape, acc) },
        _ => super::portable::single_output(grad, input, shape, acc),
    }
}

#[target_feature(enable = "avx512f")]
unsafe fn single_output_rows<const NV: usize>(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    let c = input.channels;
    for ky in 0..shape.rows {
        let row = &mut acc[ky * NV * 16..(ky + 1) * NV * 16];
        let mut a = [_mm512_setzero_ps(); NV];
        for (v, chunk) in a.iter_mut().zip(row.chunks_exact(16)) {
            // SAFETY: `chunk` holds 16 floats.
            *v = unsafe { _mm512_loadu_ps(chunk.as_ptr()) };
        }
        for y in 0..grad.height {
            // SAFETY: as in `block_16`.
            unsafe {
                let mut gp = grad.data.as_ptr().add(grad.pixel(y, 0));
                let mut ip = input.data.as_ptr().add(input.tap_row_start(y, ky, shape));
                for _ in 0..grad.width {
                    let g = _mm512_set1_ps(*gp);
                    for (n, v) in a.iter_mut().enumerate() {
                        *v = _mm512_fmadd_ps(g, _mm512_loadu_ps(ip.add(16 * n)), *v);
                    }
                    gp = gp.add(1);
                    ip = ip.add(c);
                }
            }
        }
        for (v, chunk) in a.iter().zip(row.chunks_exact_mut(16)) {
            // SAFETY: as above.
            unsafe { _mm512_storeu_ps(chunk.as_mut_ptr(), *v) };
        }
    }
}
