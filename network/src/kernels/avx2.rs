//! The AVX2 + FMA path: 256-bit vectors, 16 registers. Thin
//! `#[target_feature]` entry points that instantiate the width-generic
//! kernels of [`super::x86`] with `__m256` and choose strip widths for
//! 16 registers.
//!
//! A 16-channel output block is two ymm per pixel, so a strip holds at most
//! 6 pixels (12 accumulators + 2 weight vectors + 1 broadcast = 15
//! registers); each broadcast feeds two FMAs (VEX FMAs cannot take a
//! broadcast memory operand, so broadcasts are separate loads here). An
//! 8-channel block (the encoder) is one ymm per pixel, up to 14 pixels. The
//! Winograd M step uses the same 16-channel shape with tiles in place of
//! pixels, in balanced strips of at most 6 tiles; its transforms are the
//! shared 8-lane ones of [`super::x86`]. The decoder reduces strips of 8
//! pixels.

use std::arch::x86_64::*;

use super::vector::Vector;
use super::winograd::{self, ALPHA, MRow, WinogradScratch, WinogradWeights};
use super::x86::{self, PLANE_CHANNELS, WinogradRows, X86Winograd, strips};
use super::{Activation, ConvWeights, PaddedHwc, portable, strip_width, with_strip_width};

/// Strip widths compiled for 16-channel blocks.
const WIDTHS_16: [usize; 6] = [1, 2, 3, 4, 5, 6];
/// Strip widths compiled for 8-channel blocks.
const WIDTHS_8: [usize; 9] = [1, 2, 3, 4, 6, 8, 10, 12, 14];

/// See [`super::Kernels::conv`].
///
/// # Safety
/// The CPU must support AVX2 and FMA; shapes as checked by `Kernels::conv`.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn conv(
    weights: &ConvWeights,
    inputs: &[&PaddedHwc],
    out: &mut PaddedHwc,
    activation: Activation,
) {
    let (height, width, oc) = out.dim();
    let mut ob = 0;
    while ob < oc {
        let wide = oc - ob >= 16;
        let n = if wide {
            strip_width(width, &WIDTHS_16)
        } else {
            strip_width(width, &WIDTHS_8)
        };
        for (y, x0, valid) in strips(height, width, n) {
            // SAFETY: forwarded from the caller.
            unsafe {
                if wide {
                    with_strip_width!(
                        n,
                        [1, 2, 3, 4, 5, 6],
                        strip::<__m256, 2>(weights, inputs, out, activation, y, x0, valid, ob)
                    );
                } else {
                    with_strip_width!(
                        n,
                        [1, 2, 3, 4, 6, 8, 10, 12, 14],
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
#[target_feature(enable = "avx2,fma")]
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

/// See [`super::Kernels::conv_to_plane`]: strips of 8 pixels (one ymm of
/// results).
///
/// # Safety
/// The CPU must support AVX2 and FMA; shapes as checked by
/// `Kernels::conv_to_plane`.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn conv_to_plane(
    weights: &ConvWeights,
    input: &PaddedHwc,
    out: &mut [f32],
    activation: Activation,
) {
    const STRIP: usize = 8;
    if input.channels() != PLANE_CHANNELS {
        return portable::conv_to_plane(weights, input, out, activation);
    }
    let (height, width, _) = input.dim();
    for (y, x0, valid) in strips(height, width, STRIP) {
        // SAFETY: forwarded from the caller.
        unsafe {
            x86::plane_strip::<__m256, 2, STRIP>(weights, input, out, activation, y, x0, valid)
        };
    }
}

/// Tile-strip widths compiled for the Winograd M step of an 8-channel
/// block (13 tiles = 52 pixels cover the 50-wide grid in one strip).
const WINOGRAD_WIDTHS: [usize; 10] = [1, 2, 3, 4, 6, 8, 10, 12, 13, 14];

/// See [`super::Kernels::conv5x5_winograd`].
///
/// # Safety
/// The CPU must support AVX2 and FMA; shapes as checked by the caller.
#[target_feature(enable = "avx2,fma")]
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
        // SAFETY: `WinogradRows::m_row` is only called from `drive` inside this path's AVX2
        // + FMA entry point (`conv5x5_winograd`), so the CPU has the features
        // `winograd_m_row` enables, and `row`'s pointers come from `drive`, valid as `MRow`
        // states.
        unsafe { winograd_m_row(row) }
    }
    #[inline(always)]
    unsafe fn activate(p: *mut f32, len: usize, activation: Activation) {
        // SAFETY: as for `m_row`: called inside the AVX2 + FMA entry point, with `p` one
        // output row of `len` floats from `drive`, which `activate_row` requires.
        unsafe { activate_row(p, len, activation) }
    }
}

#[target_feature(enable = "avx2,fma")]
unsafe fn activate_row(p: *mut f32, len: usize, activation: Activation) {
    // SAFETY: forwarded from `drive`.
    unsafe { x86::activate_contiguous::<__m256>(p, len, activation) }
}

/// Most tiles per strip of a 16-channel block (12 accumulators + 2 weight
/// vectors + 1 broadcast of the 16 registers).
const WINOGRAD_TILES_16: usize = 6;

/// The M step of one row: 16-channel blocks in strips of at most
/// [`WINOGRAD_TILES_16`] tiles, balanced so they cover the row exactly
/// (13 tiles = 5 + 4 + 4); an 8-channel remainder block in one strip of the
/// 8-channel kernel.
#[target_feature(enable = "avx2,fma")]
unsafe fn winograd_m_row(row: &MRow) {
    let oc = row.out_channels;
    let mut ob = 0;
    while ob < oc {
        let wide = oc - ob >= 16;
        for xi in 0..ALPHA {
            if wide {
                for (t0, n) in balanced_strips(row.tiles, WINOGRAD_TILES_16) {
                    // SAFETY: `drive`'s pointers cover every tile.
                    unsafe {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 5, 6],
                            winograd_strip::<__m256, 2>(row, xi, ob, t0, n)
                        );
                    }
                }
            } else {
                let n = strip_width(row.tiles, &WINOGRAD_WIDTHS);
                for (_, t0, valid) in strips(1, row.tiles, n) {
                    // SAFETY: `drive`'s pointers cover every tile plus the ring's slack.
                    unsafe {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 6, 8, 10, 12, 13, 14],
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
#[target_feature(enable = "avx2,fma")]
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

/// `(start, length)` of the fewest strips of at most `most` items that
/// cover `total` items, their lengths differing by at most one.
fn balanced_strips(total: usize, most: usize) -> impl Iterator<Item = (usize, usize)> {
    let strips = total.div_ceil(most);
    let (base, longer) = (total / strips.max(1), total % strips.max(1));
    (0..strips).map(move |i| (i * base + i.min(longer), base + usize::from(i < longer)))
}

#[cfg(test)]
mod tests {
    use super::balanced_strips;

    #[test]
    fn balanced_strips_cover_exactly() {
        assert_eq!(
            balanced_strips(13, 6).collect::<Vec<_>>(),
            [(0, 5), (5, 4), (9, 4)]
        );
        assert_eq!(balanced_strips(6, 6).collect::<Vec<_>>(), [(0, 6)]);
        assert_eq!(balanced_strips(1, 6).collect::<Vec<_>>(), [(0, 1)]);
        for total in 1..100 {
            let strips: Vec<_> = balanced_strips(total, 6).collect();
            assert_eq!(strips.iter().map(|s| s.1).sum::<usize>(), total);
            assert!(strips.iter().all(|s| (1..=6).contains(&s.1)));
            assert!(strips.windows(2).all(|w| w[0].0 + w[0].1 == w[1].0));
        }
    }
}
