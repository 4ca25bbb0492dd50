//! The AVX2 + FMA path: 256-bit vectors, 16 registers.
//!
//! A 16-channel output block is two ymm per pixel, so a strip holds at most
//! 6 pixels (12 accumulators + 2 weight vectors + 1 broadcast = 15
//! registers); each broadcast feeds two FMAs (VEX FMAs cannot take a
//! broadcast memory operand, so broadcasts are separate loads here). An
//! 8-channel block (the encoder) uses [`super::x86::strip8`] with up to 14
//! pixels. The Winograd M step uses the same 16-channel shape with tiles in
//! place of pixels, in balanced strips of at most 6 tiles; its transforms
//! are the shared 8-lane ones of [`super::x86`].

use std::arch::x86_64::*;

use super::winograd::{
    self, ALPHA, MRow, MSegment, WINOGRAD_KERNEL, WinogradPath, WinogradScratch, WinogradWeights,
};
use super::x86::{
    activate_contiguous256, activate_stored256, activate256, strip8, winograd_input_tile,
    winograd_output_tile, winograd_strip8,
};
use super::{Activation, ConvWeights, PAD, PaddedHwc, portable, strip_width, with_strip_width};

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
        for y in 0..height {
            for x0 in (0..width).step_by(n) {
                let valid = (width - x0).min(n);
                // SAFETY: forwarded from the caller.
                unsafe {
                    if wide {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 5, 6],
                            strip16(weights, inputs, out, activation, y, x0, valid, ob)
                        );
                    } else {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 6, 8, 10, 12, 14],
                            strip8_avx2(weights, inputs, out, activation, y, x0, valid, ob)
                        );
                    }
                }
            }
        }
        ob += if wide { 16 } else { 8 };
    }
}

#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn strip8_avx2<const N: usize>(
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
    unsafe { strip8::<N>(weights, inputs, out, activation, y, x0, valid, ob) }
}

/// [`super::x86::strip8`]'s 16-channel twin with two ymm per pixel.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn acc16<const C: usize, const N: usize>(
    acc: &mut [[__m256; 2]; N],
    base: *const f32,
    row_stride: usize,
    w: *const f32,
    k: usize,
    oc: usize,
    c: usize,
) {
    let c = if C == 0 { c } else { C };
    let kc = k * c;
    unsafe {
        for ky in 0..k {
            let row = base.add(ky * row_stride);
            let w_row = w.add(ky * kc * oc);
            for j in 0..kc {
                let w0 = _mm256_loadu_ps(w_row.add(j * oc));
                let w1 = _mm256_loadu_ps(w_row.add(j * oc + 8));
                let x = row.add(j);
                for (n, a) in acc.iter_mut().enumerate() {
                    let b = _mm256_set1_ps(*x.add(n * c));
                    a[0] = _mm256_fmadd_ps(w0, b, a[0]);
                    a[1] = _mm256_fmadd_ps(w1, b, a[1]);
                }
            }
        }
    }
}

#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn strip16<const N: usize>(
    weights: &ConvWeights,
    inputs: &[&PaddedHwc],
    out: &mut PaddedHwc,
    activation: Activation,
    y: usize,
    x0: usize,
    valid: usize,
    ob: usize,
) {
    let k = weights.kernel();
    let oc = weights.out_channels();
    let off = PAD - k / 2;
    // SAFETY: the caller guarantees the shapes, so every pointer below stays
    // inside its buffer (surplus pixels read the next row or the slack).
    unsafe {
        let bias = weights.padded_bias().as_ptr().add(ob);
        let mut acc = [[_mm256_loadu_ps(bias), _mm256_loadu_ps(bias.add(8))]; N];
        for (input, seg) in inputs.iter().zip(weights.segments()) {
            let base = input
                .as_slice()
                .as_ptr()
                .add(input.padded_offset(y + off, x0 + off));
            let w = weights.segment_weights(seg).as_ptr().add(ob);
            let rs = input.row_stride();
            match seg.channels {
                1 => acc16::<1, N>(&mut acc, base, rs, w, k, oc, 1),
                2 => acc16::<2, N>(&mut acc, base, rs, w, k, oc, 2),
                8 => acc16::<8, N>(&mut acc, base, rs, w, k, oc, 8),
                16 => acc16::<16, N>(&mut acc, base, rs, w, k, oc, 16),
                c => acc16::<0, N>(&mut acc, base, rs, w, k, oc, c),
            }
        }
        let dst = out.as_mut_slice().as_mut_ptr().add(out.offset(y, x0) + ob);
        for (n, a) in acc.iter().enumerate() {
            if n < valid {
                _mm256_storeu_ps(dst.add(n * oc), a[0]);
                _mm256_storeu_ps(dst.add(n * oc + 8), a[1]);
            }
        }
        activate_stored256(dst, valid, oc, activation);
        activate_stored256(dst.add(8), valid, oc, activation);
    }
}

/// Sums the lanes of 8 accumulators into one vector, lane `i` = pixel `i`,
/// with the same addition tree for every pixel (so a pixel's value does not
/// depend on its position in the strip).
#[inline(always)]
unsafe fn reduce8(a: &[__m256; 8]) -> __m256 {
    // The tree leaves its sums in the order of the inputs' bit-rotated
    // indices; feeding pixel 4(j % 2) + j / 2 as input j undoes it.
    unsafe {
        let fed = |j: usize| a[4 * (j % 2) + j / 2];
        let halves = |p: __m256, q: __m256| {
            _mm256_add_ps(
                _mm256_permute2f128_ps::<0x20>(p, q),
                _mm256_permute2f128_ps::<0x31>(p, q),
            )
        };
        let lo_hi = |p: __m256, q: __m256| {
            _mm256_add_ps(
                _mm256_shuffle_ps::<0x44>(p, q),
                _mm256_shuffle_ps::<0xEE>(p, q),
            )
        };
        let even_odd = |p: __m256, q: __m256| {
            _mm256_add_ps(
                _mm256_shuffle_ps::<0x88>(p, q),
                _mm256_shuffle_ps::<0xDD>(p, q),
            )
        };
        let c = [
            halves(fed(0), fed(1)),
            halves(fed(2), fed(3)),
            halves(fed(4), fed(5)),
            halves(fed(6), fed(7)),
        ];
        let e = [lo_hi(c[0], c[1]), lo_hi(c[2], c[3])];
        even_odd(e[0], e[1])
    }
}

/// See [`super::Kernels::conv_to_plane`]: strips of 8 pixels, each pixel's
/// accumulator summing `pixel vector ⊙ weight vector` over the taps.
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
    const C: usize = 16;
    const STRIP: usize = 8;
    if input.channels() != C {
        return portable::conv_to_plane(weights, input, out, activation);
    }
    let (height, width, _) = input.dim();
    let k = weights.kernel();
    let off = PAD - k / 2;
    // SAFETY: shapes checked by the caller; surplus pixels of the last strip
    // read at most STRIP − 1 pixels past a row, inside the slack.
    unsafe {
        let w = weights.segment_weights(&weights.segments()[0]).as_ptr();
        let bias = _mm256_set1_ps(weights.padded_bias()[0]);
        let data = input.as_slice().as_ptr();
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        for y in 0..height {
            for x0 in (0..width).step_by(STRIP) {
                let valid = (width - x0).min(STRIP);
                let mut acc = [_mm256_setzero_ps(); STRIP];
                for ky in 0..k {
                    let row = data.add(input.padded_offset(y + off + ky, x0 + off));
                    for kx in 0..k {
                        let w0 = _mm256_loadu_ps(w.add((ky * k + kx) * C));
                        let w1 = _mm256_loadu_ps(w.add((ky * k + kx) * C + 8));
                        let p = row.add(kx * C);
                        for (n, a) in acc.iter_mut().enumerate() {
                            *a = _mm256_fmadd_ps(_mm256_loadu_ps(p.add(n * C)), w0, *a);
                            *a = _mm256_fmadd_ps(_mm256_loadu_ps(p.add(n * C + 8)), w1, *a);
                        }
                    }
                }
                let v = activate256(_mm256_add_ps(bias, reduce8(&acc)), activation);
                let dst = out.as_mut_ptr().add(y * width + x0);
                if valid == STRIP {
                    _mm256_storeu_ps(dst, v);
                } else {
                    let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(valid as i32), lane);
                    _mm256_maskstore_ps(dst, mask, v);
                }
            }
        }
    }
}

/// Tile-strip widths compiled for the Winograd M step (13 tiles = 52
/// pixels cover the 50-wide grid in one strip).
const WINOGRAD_WIDTHS: [usize; 10] = [1, 2, 3, 4, 6, 8, 10, 12, 13, 14];

/// See [`super::Kernels::conv5x5_winograd`]. The M step works on 8-channel
/// blocks (13 accumulators + weight + broadcast fit the 16 registers).
///
/// # Safety
/// The CPU must support AVX2 and FMA; shapes as checked by the caller.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn conv5x5_winograd(
    weights: &WinogradWeights,
    inputs: &[&PaddedHwc],
    out: &mut PaddedHwc,
    activation: Activation,
    scratch: &mut WinogradScratch,
) {
    // SAFETY: forwarded from the caller.
    unsafe { winograd::drive::<Avx2Winograd>(weights, inputs, out, scratch, activation) }
}

/// This path's [`WinogradPath`]: 8-channel transforms, its own M step and
/// activation.
struct Avx2Winograd;

impl WinogradPath for Avx2Winograd {
    #[inline(always)]
    unsafe fn input_tile(src: *const f32, dst: *mut f32, c: usize) {
        unsafe { winograd_input_tile(src, dst, c) }
    }
    #[inline(always)]
    unsafe fn output_tile(
        m: *const f32,
        bias: *const f32,
        dst: *mut f32,
        oc: usize,
        pixels: usize,
    ) {
        unsafe { winograd_output_tile(m, bias, dst, oc, pixels) }
    }
    #[inline(always)]
    unsafe fn m_row(row: &MRow) {
        unsafe { winograd_m_row(row) }
    }
    #[inline(always)]
    unsafe fn activate(p: *mut f32, len: usize, activation: Activation) {
        unsafe { activate_row(p, len, activation) }
    }
}

#[target_feature(enable = "avx2,fma")]
unsafe fn activate_row(p: *mut f32, len: usize, activation: Activation) {
    // SAFETY: forwarded from `drive`.
    unsafe { activate_contiguous256(p, len, activation) }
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
                        with_strip_width!(n, [1, 2, 3, 4, 5, 6], winograd_strip16(row, xi, ob, t0));
                    }
                }
            } else {
                let n = strip_width(row.tiles, &WINOGRAD_WIDTHS);
                for t0 in (0..row.tiles).step_by(n) {
                    let valid = (row.tiles - t0).min(n);
                    // SAFETY: `drive`'s pointers cover every tile plus the ring's slack.
                    unsafe {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 6, 8, 10, 12, 13, 14],
                            winograd_strip8(row, xi, ob, t0, valid)
                        );
                    }
                }
            }
        }
        ob += if wide { 16 } else { 8 };
    }
}

/// `(start, length)` of the fewest strips of at most `most` items that
/// cover `total` items, their lengths differing by at most one.
fn balanced_strips(total: usize, most: usize) -> impl Iterator<Item = (usize, usize)> {
    let strips = total.div_ceil(most);
    let (base, longer) = (total / strips.max(1), total % strips.max(1));
    (0..strips).map(move |i| (i * base + i.min(longer), base + usize::from(i < longer)))
}

/// The M values of `N` tiles from `t0` at one `ξ` for 16 output channels
/// `ob..ob + 16`: two ymm per tile, so each broadcast feeds two FMAs.
#[target_feature(enable = "avx2,fma")]
unsafe fn winograd_strip16<const N: usize>(row: &MRow, xi: usize, ob: usize, t0: usize) {
    let oc = row.out_channels;
    // SAFETY: `drive`'s pointers cover every tile; `t0 + N ≤ tiles`.
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); 2]; N];
        for seg in row.segments {
            match seg.channels {
                8 => winograd_acc16::<8, N>(&mut acc, seg, xi, ob, t0, oc, 8),
                16 => winograd_acc16::<16, N>(&mut acc, seg, xi, ob, t0, oc, 16),
                c => winograd_acc16::<0, N>(&mut acc, seg, xi, ob, t0, oc, c),
            }
        }
        for (n, a) in acc.iter().enumerate() {
            let m = row.m.add(((t0 + n) * ALPHA + xi) * oc + ob);
            _mm256_storeu_ps(m, a[0]);
            _mm256_storeu_ps(m.add(8), a[1]);
        }
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn winograd_acc16<const C: usize, const N: usize>(
    acc: &mut [[__m256; 2]; N],
    seg: &MSegment,
    xi: usize,
    ob: usize,
    t0: usize,
    oc: usize,
    c: usize,
) {
    let c = if C == 0 { c } else { C };
    // Kept opaque so that LLVM does not unroll the channel loop completely:
    // the unrolled loop hoists weight loads, runs out of the 16 registers
    // and spills an accumulator on every iteration.
    let channels = std::hint::black_box(c);
    unsafe {
        let u = seg.weights.add(xi * WINOGRAD_KERNEL * c * oc + ob);
        for ky in 0..WINOGRAD_KERNEL {
            let v = seg.rows[ky].add((t0 * ALPHA + xi) * c);
            let u = u.add(ky * c * oc);
            for ic in 0..channels {
                let w0 = _mm256_loadu_ps(u.add(ic * oc));
                let w1 = _mm256_loadu_ps(u.add(ic * oc + 8));
                for (n, a) in acc.iter_mut().enumerate() {
                    let b = _mm256_set1_ps(*v.add(n * ALPHA * c + ic));
                    a[0] = _mm256_fmadd_ps(w0, b, a[0]);
                    a[1] = _mm256_fmadd_ps(w1, b, a[1]);
                }
            }
        }
    }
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
