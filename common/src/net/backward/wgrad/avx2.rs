//! AVX2 + FMA weight-gradient kernels (16 ymm registers): the same register
//! blocking as the AVX-512 kernels, sized for 16 registers.
//!
//! * 16 output channels: `g` is two ymm, a block of `JB = 6` taps keeps 12
//!   accumulators (15 registers with `g` and the broadcast).
//! * 8 output channels (the encoder; also used by the AVX-512 path, where
//!   ymm FMAs run at the same FLOP rate on Zen 4): `g` is one ymm, `JB = 7`.
//! * 1 output channel (the decoder): 14 accumulators of 8 input values.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use super::{KernelShape, PixelGrid};

const JB16: usize = 6;
pub(super) const JB8: usize = 7;

/// Per-output-channel form, 16 output channels.
///
/// # Safety
/// The CPU must support AVX2 and FMA, and the grids must satisfy
/// [`PixelGrid::assert_taps_inside`] (checked by the caller).
#[target_feature(enable = "avx2,fma")]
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
    let c = input.channels;
    for ky in 0..shape.rows {
        for j0 in (0..row).step_by(JB16) {
            let block = &mut acc[(ky * row + j0) * 16..][..JB16 * 16];
            let mut lo = [_mm256_setzero_ps(); JB16];
            let mut hi = [_mm256_setzero_ps(); JB16];
            for jj in 0..JB16 {
                // SAFETY: `block` holds JB16·16 floats.
                unsafe {
                    lo[jj] = _mm256_loadu_ps(block.as_ptr().add(jj * 16));
                    hi[jj] = _mm256_loadu_ps(block.as_ptr().add(jj * 16 + 8));
                }
            }
            for y in 0..grad.height {
                // SAFETY: the caller checked that every pixel and tap lies
                // inside the buffers.
                unsafe {
                    let mut gp = grad.data.as_ptr().add(grad.pixel(y, 0));
                    let mut ip = input
                        .data
                        .as_ptr()
                        .add(input.tap_row_start(y, ky, shape) + j0);
                    for _ in 0..grad.width {
                        let g_lo = _mm256_loadu_ps(gp);
                        let g_hi = _mm256_loadu_ps(gp.add(8));
                        for jj in 0..JB16 {
                            let v = _mm256_broadcast_ss(&*ip.add(jj));
                            lo[jj] = _mm256_fmadd_ps(v, g_lo, lo[jj]);
                            hi[jj] = _mm256_fmadd_ps(v, g_hi, hi[jj]);
                        }
                        gp = gp.add(16);
                        ip = ip.add(c);
                    }
                }
            }
            for jj in 0..JB16 {
                // SAFETY: as above.
                unsafe {
                    _mm256_storeu_ps(block.as_mut_ptr().add(jj * 16), lo[jj]);
                    _mm256_storeu_ps(block.as_mut_ptr().add(jj * 16 + 8), hi[jj]);
                }
            }
        }
    }
}

/// Per-output-channel form, 8 output channels.
///
/// # Safety
/// As [`by_output_channel_16`].
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn by_output_channel_8(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    let row = shape.cols * input.channels;
    if !row.is_multiple_of(JB8) {
        super::portable::by_output_channel::<8>(grad, input, shape, acc);
        return;
    }
    let c = input.channels;
    for ky in 0..shape.rows {
        for j0 in (0..row).step_by(JB8) {
            let block = &mut acc[(ky * row + j0) * 8..][..JB8 * 8];
            let mut a = [_mm256_setzero_ps(); JB8];
            for (jj, v) in a.iter_mut().enumerate() {
                // SAFETY: `block` holds JB8·8 floats.
                *v = unsafe { _mm256_loadu_ps(block.as_ptr().add(jj * 8)) };
            }
            for y in 0..grad.height {
                // SAFETY: as in `by_output_channel_16`.
                unsafe {
                    let mut gp = grad.data.as_ptr().add(grad.pixel(y, 0));
                    let mut ip = input
                        .data
                        .as_ptr()
                        .add(input.tap_row_start(y, ky, shape) + j0);
                    for _ in 0..grad.width {
                        let g = _mm256_loadu_ps(gp);
                        for (jj, v) in a.iter_mut().enumerate() {
                            *v = _mm256_fmadd_ps(_mm256_broadcast_ss(&*ip.add(jj)), g, *v);
                        }
                        gp = gp.add(8);
                        ip = ip.add(c);
                    }
                }
            }
            for (jj, v) in a.iter().enumerate() {
                // SAFETY: as above.
                unsafe { _mm256_storeu_ps(block.as_mut_ptr().add(jj * 8), *v) };
            }
        }
    }
}

/// Single-output form for rows of `kw·C = 112` taps (the decoder: 7 × 16);
/// other shapes go through the portable kernel.
///
/// # Safety
/// As [`by_output_channel_16`].
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn single_output(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    match shape.cols * input.channels {
        // SAFETY: forwarded from the caller.
        112 => unsafe { single_output_rows::<14>(grad, input, shape, acc) },
        _ => super::portable::single_output(grad, input, shape, acc),
    }
}

#[target_feature(enable = "avx2,fma")]
unsafe fn single_output_rows<const NV: usize>(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    let c = input.channels;
    for ky in 0..shape.rows {
        let row = &mut acc[ky * NV * 8..(ky + 1) * NV * 8];
        let mut a = [_mm256_setzero_ps(); NV];
        for (v, chunk) in a.iter_mut().zip(row.chunks_exact(8)) {
            // SAFETY: `chunk` holds 8 floats.
            *v = unsafe { _mm256_loadu_ps(chunk.as_ptr()) };
        }
        for y in 0..grad.height {
            // SAFETY: as in `by_output_channel_16`.
            unsafe {
                let mut gp = grad.data.as_ptr().add(grad.pixel(y, 0));
                let mut ip = input.data.as_ptr().add(input.tap_row_start(y, ky, shape));
                for _ in 0..grad.width {
                    let g = _mm256_broadcast_ss(&*gp);
                    for (n, v) in a.iter_mut().enumerate() {
                        *v = _mm256_fmadd_ps(g, _mm256_loadu_ps(ip.add(8 * n)), *v);
                    }
                    gp = gp.add(1);
                    ip = ip.add(c);
                }
            }
        }
        for (v, chunk) in a.iter().zip(row.chunks_exact_mut(8)) {
            // SAFETY: as above.
            unsafe { _mm256_storeu_ps(chunk.as_mut_ptr(), *v) };
        }
    }
}
