//! The AVX-512 path (F + VL): 512-bit vectors, 32 registers.
//!
//! A 16-channel output block is one zmm per pixel, so a strip holds up to 25
//! pixels (25 accumulators + 1 weight vector; the input broadcasts are folded
//! into the FMAs as `{1to16}` memory operands) — two strips cover the
//! 50-wide grid exactly. 8-channel blocks use [`super::x86::strip8`]
//! compiled with EVEX encodings, whose 32 ymm registers allow the same
//! widths. The Winograd M step holds one zmm per tile, so the 13 tiles of a
//! 50-wide row are one strip; the decoder reduces strips of 25 pixels.
//!
//! Zen 4 executes each zmm FMA as two 256-bit halves, so this path has the
//! same peak FLOP rate as AVX2 there; it wins by needing half the
//! instructions and loads per FLOP and by longer register blocks.

use std::arch::x86_64::*;

use super::exp_consts::*;
use super::winograd::{
    self, ALPHA, MRow, MSegment, WINOGRAD_KERNEL, WinogradPath, WinogradScratch, WinogradWeights,
};
use super::x86::{
    activate_contiguous256, strip8, winograd_input_tile, winograd_output_tile, winograd_strip8,
};
use super::{Activation, ConvWeights, PAD, PaddedHwc, portable, strip_width, with_strip_width};

/// Strip widths compiled for both block sizes.
const WIDTHS: [usize; 10] = [1, 2, 3, 4, 6, 8, 12, 16, 20, 25];

/// Logistic sigmoid of 16 lanes (see [`super::exp_consts`]); `vscalefps`
/// applies the `2^n` without integer tricks.
#[inline(always)]
unsafe fn sigmoid512(x: __m512) -> __m512 {
    unsafe {
        let one = _mm512_set1_ps(1.0);
        let t = _mm512_sub_ps(_mm512_setzero_ps(), x);
        let t = _mm512_min_ps(
            _mm512_max_ps(t, _mm512_set1_ps(-CLAMP)),
            _mm512_set1_ps(CLAMP),
        );
        let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm512_mul_ps(t, _mm512_set1_ps(LOG2E)),
        );
        let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(LN2_HI), t);
        let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(LN2_LO), r);
        let mut p = _mm512_set1_ps(P0);
        for c in [P1, P2, P3, P4, P5] {
            p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(c));
        }
        let e = _mm512_fmadd_ps(p, _mm512_mul_ps(r, r), _mm512_add_ps(r, one));
        // 1 / d by the 14-bit reciprocal and one Newton step (≈ 1 ulp,
        // several times cheaper than vdivps).
        let d = _mm512_add_ps(one, _mm512_scalef_ps(e, n));
        let r = _mm512_rcp14_ps(d);
        _mm512_mul_ps(r, _mm512_fnmadd_ps(d, r, _mm512_set1_ps(2.0)))
    }
}

#[inline(always)]
unsafe fn activate512(v: __m512, activation: Activation) -> __m512 {
    match activation {
        Activation::Identity => v,
        Activation::Sigmoid => unsafe { sigmoid512(v) },
    }
}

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
        for y in 0..height {
            for x0 in (0..width).step_by(n) {
                let valid = (width - x0).min(n);
                // SAFETY: forwarded from the caller.
                unsafe {
                    if wide {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 6, 8, 12, 16, 20, 25],
                            strip16(weights, inputs, out, activation, y, x0, valid, ob)
                        );
                    } else {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 6, 8, 12, 16, 20, 25],
                            strip8_avx512(weights, inputs, out, activation, y, x0, valid, ob)
                        );
                    }
                }
            }
        }
        ob += if wide { 16 } else { 8 };
    }
}

#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn strip8_avx512<const N: usize>(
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

/// Adds one input segment's contribution to a strip of `N` pixels × 16
/// output channels (`C` as in [`super::x86`]'s `acc8`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn acc16<const C: usize, const N: usize>(
    acc: &mut [__m512; N],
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
                let wv = _mm512_loadu_ps(w_row.add(j * oc));
                let x = row.add(j);
                for (n, a) in acc.iter_mut().enumerate() {
                    *a = _mm512_fmadd_ps(wv, _mm512_set1_ps(*x.add(n * c)), *a);
                }
            }
        }
    }
}

/// One strip of `N` output pixels starting at `(y, x0)` for the 16 output
/// channels `ob..ob + 16`, storing the first `valid` pixels.
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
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
        let mut acc = [_mm512_loadu_ps(weights.padded_bias().as_ptr().add(ob)); N];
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
                _mm512_storeu_ps(dst.add(n * oc), *a);
            }
        }
        // In memory, for the reason given at `x86::activate_stored256`.
        if activation == Activation::Sigmoid {
            for n in 0..valid {
                let p = dst.add(n * oc);
                _mm512_storeu_ps(p, sigmoid512(_mm512_loadu_ps(p)));
            }
        }
    }
}

/// Sums the lanes of 16 accumulators into one vector, lane `i` = pixel `i`,
/// with the same addition tree for every pixel.
#[inline(always)]
unsafe fn reduce16(a: &[__m512; 16]) -> __m512 {
    // The tree leaves its sums transposed (as a 4×4 grid of input indices);
    // feeding pixel 4(j % 4) + j / 4 as input j undoes it.
    unsafe {
        let fed = |j: usize| a[4 * (j % 4) + j / 4];
        let halves = |p: __m512, q: __m512| {
            _mm512_add_ps(
                _mm512_shuffle_f32x4::<0x44>(p, q),
                _mm512_shuffle_f32x4::<0xEE>(p, q),
            )
        };
        let quarters = |p: __m512, q: __m512| {
            _mm512_add_ps(
                _mm512_shuffle_f32x4::<0x88>(p, q),
                _mm512_shuffle_f32x4::<0xDD>(p, q),
            )
        };
        let lo_hi = |p: __m512, q: __m512| {
            _mm512_add_ps(
                _mm512_shuffle_ps::<0x44>(p, q),
                _mm512_shuffle_ps::<0xEE>(p, q),
            )
        };
        let even_odd = |p: __m512, q: __m512| {
            _mm512_add_ps(
                _mm512_shuffle_ps::<0x88>(p, q),
                _mm512_shuffle_ps::<0xDD>(p, q),
            )
        };
        let c: [__m512; 8] = std::array::from_fn(|i| halves(fed(2 * i), fed(2 * i + 1)));
        let e: [__m512; 4] = std::array::from_fn(|i| quarters(c[2 * i], c[2 * i + 1]));
        even_odd(lo_hi(e[0], e[1]), lo_hi(e[2], e[3]))
    }
}

/// See [`super::Kernels::conv_to_plane`]: strips of 16 pixels, each pixel's
/// accumulator summing `pixel vector ⊙ weight vector` over the 49 taps
/// (one zmm load per FMA, the weight vector reused across the strip).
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
    for y in 0..height {
        for x0 in (0..width).step_by(n) {
            let valid = (width - x0).min(n);
            // SAFETY: forwarded from the caller.
            unsafe {
                with_strip_width!(
                    n,
                    [16, 25],
                    plane_strip(weights, input, out, activation, y, x0, valid)
                );
            }
        }
    }
}

/// The input channels [`conv_to_plane`] is specialised for (the belief).
const PLANE_CHANNELS: usize = 16;
/// Strip widths compiled for [`conv_to_plane`] (two strips of 25 cover the
/// 50-wide grid exactly; 25 accumulators + 1 weight vector fit the
/// registers).
const PLANE_WIDTHS: [usize; 2] = [16, 25];

/// One strip of `N ≤ 32` output pixels of [`conv_to_plane`], reduced in
/// groups of 16 and stored (first `valid` pixels).
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn plane_strip<const N: usize>(
    weights: &ConvWeights,
    input: &PaddedHwc,
    out: &mut [f32],
    activation: Activation,
    y: usize,
    x0: usize,
    valid: usize,
) {
    const C: usize = PLANE_CHANNELS;
    let k = weights.kernel();
    let off = PAD - k / 2;
    let width = input.width();
    // SAFETY: shapes checked by the caller; surplus pixels of the last strip
    // read at most N − 1 pixels past a row, inside the slack.
    unsafe {
        let w = weights.segment_weights(&weights.segments()[0]).as_ptr();
        let data = input.as_slice().as_ptr();
        let mut acc = [_mm512_setzero_ps(); N];
        for ky in 0..k {
            let row = data.add(input.padded_offset(y + off + ky, x0 + off));
            for kx in 0..k {
                let wv = _mm512_loadu_ps(w.add((ky * k + kx) * C));
                let p = row.add(kx * C);
                for (n, a) in acc.iter_mut().enumerate() {
                    *a = _mm512_fmadd_ps(_mm512_loadu_ps(p.add(n * C)), wv, *a);
                }
            }
        }
        // Constant indices only, so the accumulators stay in registers.
        let zero = _mm512_setzero_ps();
        let group = |g: usize| -> [__m512; 16] {
            std::array::from_fn(|i| {
                if g * 16 + i < N {
                    acc[g * 16 + i]
                } else {
                    zero
                }
            })
        };
        let bias = _mm512_set1_ps(weights.padded_bias()[0]);
        let sums = [reduce16(&group(0)), reduce16(&group(1))];
        let dst = out.as_mut_ptr().add(y * width + x0);
        for (g, s) in sums.into_iter().enumerate().take(N.div_ceil(16)) {
            let lanes = valid.saturating_sub(g * 16).min(16);
            let mask = ((1u32 << lanes) - 1) as __mmask16;
            _mm512_mask_storeu_ps(
                dst.add(g * 16),
                mask,
                activate512(_mm512_add_ps(bias, s), activation),
            );
        }
    }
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
    activation: Activation,
    scratch: &mut WinogradScratch,
) {
    // SAFETY: forwarded from the caller.
    unsafe { winograd::drive::<Avx512Winograd>(weights, inputs, out, scratch, activation) }
}

/// This path's [`WinogradPath`]: 8-channel transforms, its own M step and
/// activation.
struct Avx512Winograd;

impl WinogradPath for Avx512Winograd {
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

/// Applies the activation to `len` contiguous floats (a multiple of 8).
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
unsafe fn activate_row(p: *mut f32, len: usize, activation: Activation) {
    if activation == Activation::Identity {
        return;
    }
    let full = len / 16 * 16;
    // SAFETY: `p` holds `len` floats.
    unsafe {
        for i in (0..full).step_by(16) {
            _mm512_storeu_ps(p.add(i), sigmoid512(_mm512_loadu_ps(p.add(i))));
        }
        activate_contiguous256(p.add(full), len - full, activation);
    }
}

#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
unsafe fn winograd_m_row(row: &MRow) {
    let n = strip_width(row.tiles, &WINOGRAD_WIDTHS);
    let mut ob = 0;
    while ob < row.out_channels {
        let wide = row.out_channels - ob >= 16;
        for xi in 0..ALPHA {
            for t0 in (0..row.tiles).step_by(n) {
                let valid = (row.tiles - t0).min(n);
                // SAFETY: `drive`'s pointers cover every tile plus the ring's slack.
                unsafe {
                    if wide {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 6, 8, 10, 12, 13, 16, 20, 25],
                            winograd_strip16(row, xi, ob, t0, valid)
                        );
                    } else {
                        with_strip_width!(
                            n,
                            [1, 2, 3, 4, 6, 8, 10, 12, 13, 16, 20, 25],
                            winograd_strip8(row, xi, ob, t0, valid)
                        );
                    }
                }
            }
        }
        ob += if wide { 16 } else { 8 };
    }
}

/// [`super::x86::winograd_strip8`] with one zmm (16 channels) per tile.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn winograd_acc16<const C: usize, const N: usize>(
    acc: &mut [__m512; N],
    seg: &MSegment,
    xi: usize,
    ob: usize,
    t0: usize,
    oc: usize,
    c: usize,
) {
    let c = if C == 0 { c } else { C };
    unsafe {
        let u = seg.weights.add(xi * WINOGRAD_KERNEL * c * oc + ob);
        for ky in 0..WINOGRAD_KERNEL {
            let v = seg.rows[ky].add((t0 * ALPHA + xi) * c);
            let u = u.add(ky * c * oc);
            for ic in 0..c {
                let wv = _mm512_loadu_ps(u.add(ic * oc));
                for (n, a) in acc.iter_mut().enumerate() {
                    *a = _mm512_fmadd_ps(wv, _mm512_set1_ps(*v.add(n * ALPHA * c + ic)), *a);
                }
            }
        }
    }
}

#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
unsafe fn winograd_strip16<const N: usize>(
    row: &MRow,
    xi: usize,
    ob: usize,
    t0: usize,
    valid: usize,
) {
    let oc = row.out_channels;
    // SAFETY: `drive`'s pointers cover every tile plus the ring's slack.
    unsafe {
        let mut acc = [_mm512_setzero_ps(); N];
        for seg in row.segments {
            match seg.channels {
                8 => winograd_acc16::<8, N>(&mut acc, seg, xi, ob, t0, oc, 8),
                16 => winograd_acc16::<16, N>(&mut acc, seg, xi, ob, t0, oc, 16),
                c => winograd_acc16::<0, N>(&mut acc, seg, xi, ob, t0, oc, c),
            }
        }
        for (n, a) in acc.iter().enumerate() {
            if n < valid {
                _mm512_storeu_ps(row.m.add(((t0 + n) * ALPHA + xi) * oc + ob), *a);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::KernelPath;
    use super::*;

    #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
    fn sigmoid_lanes(x: [f32; 16]) -> [f32; 16] {
        let mut out = [0.0f32; 16];
        // SAFETY: 16 floats each; the caller checked the features.
        unsafe { _mm512_storeu_ps(out.as_mut_ptr(), sigmoid512(_mm512_loadu_ps(x.as_ptr()))) };
        out
    }

    #[test]
    fn sigmoid512_is_accurate_and_finite_everywhere() {
        if !KernelPath::Avx512.is_available() {
            return;
        }
        let mut worst = 0.0f64;
        for i in 0..15_000 {
            let x: [f32; 16] = std::array::from_fn(|l| -120.0 + (i * 16 + l) as f32 * 0.001);
            // SAFETY: features detected above.
            let s = unsafe { sigmoid_lanes(x) };
            for (x, s) in x.iter().zip(s) {
                let exact = 1.0 / (1.0 + (-f64::from(*x)).exp());
                worst = worst.max((f64::from(s) - exact).abs());
            }
        }
        assert!(worst < 2e-7, "worst abs error {worst}");
        let mut extremes = [0.5f32; 16];
        extremes[..8].copy_from_slice(&[
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
            88.5,
            -88.5,
        ]);
        // SAFETY: features detected above.
        for (x, s) in extremes.iter().zip(unsafe { sigmoid_lanes(extremes) }) {
            assert!((0.0..=1.0).contains(&s), "σ({x}) = {s}");
            assert!(s.is_normal(), "σ({x}) = {s} is subnormal");
        }
    }
}
