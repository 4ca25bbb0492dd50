//! 256-bit building blocks shared by the AVX2 and AVX-512 paths.
//!
//! Everything here is `#[inline(always)]` without a `target_feature` of its
//! own: it is only called from the paths' `#[target_feature]` functions, is
//! inlined into them and compiled with their features (the AVX-512 path's
//! copy of [`strip8`] uses EVEX encodings and all 32 vector registers).
//!
//! # Safety
//! Callers must run on a CPU with AVX2 and FMA, and uphold the buffer
//! invariants checked by [`super::Kernels`]'s public methods.

use std::arch::x86_64::*;

use super::exp_consts::*;
use super::winograd::{self, ALPHA, MRow, MSegment, WINOGRAD_KERNEL};
use super::{Activation, ConvWeights, PAD, PaddedHwc};

/// Logistic sigmoid of 8 lanes (see [`super::exp_consts`]).
#[inline(always)]
pub(super) unsafe fn sigmoid256(x: __m256) -> __m256 {
    unsafe {
        let one = _mm256_set1_ps(1.0);
        let t = _mm256_sub_ps(_mm256_setzero_ps(), x);
        let t = _mm256_min_ps(
            _mm256_max_ps(t, _mm256_set1_ps(-CLAMP)),
            _mm256_set1_ps(CLAMP),
        );
        let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm256_mul_ps(t, _mm256_set1_ps(LOG2E)),
        );
        let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_HI), t);
        let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_LO), r);
        let mut p = _mm256_set1_ps(P0);
        for c in [P1, P2, P3, P4, P5] {
            p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
        }
        let e = _mm256_fmadd_ps(p, _mm256_mul_ps(r, r), _mm256_add_ps(r, one));
        let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
            _mm256_cvtps_epi32(n),
            _mm256_set1_epi32(127),
        )));
        // 1 / d by the 12-bit reciprocal and one Newton step (relative
        // error ≈ 2e-7, several times cheaper than vdivps).
        let d = _mm256_add_ps(one, _mm256_mul_ps(e, scale));
        let r = _mm256_rcp_ps(d);
        _mm256_mul_ps(r, _mm256_fnmadd_ps(d, r, _mm256_set1_ps(2.0)))
    }
}

#[inline(always)]
pub(super) unsafe fn activate256(v: __m256, activation: Activation) -> __m256 {
    match activation {
        Activation::Identity => v,
        Activation::Sigmoid => unsafe { sigmoid256(v) },
    }
}

/// Adds one input segment's contribution to a strip of `N` pixels × 8
/// output channels. `C` is the segment's channel count when it is a
/// compiled one (the broadcasts are then at constant offsets `n · C`) and
/// 0 for any other, read from `c` at run time.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn acc8<const C: usize, const N: usize>(
    acc: &mut [__m256; N],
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
                let wv = _mm256_loadu_ps(w_row.add(j * oc));
                let x = row.add(j);
                for (n, a) in acc.iter_mut().enumerate() {
                    *a = _mm256_fmadd_ps(wv, _mm256_set1_ps(*x.add(n * c)), *a);
                }
            }
        }
    }
}

/// One strip of `N` output pixels starting at `(y, x0)` for the 8 output
/// channels `ob..ob + 8`, storing the first `valid` pixels.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn strip8<const N: usize>(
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
    unsafe {
        let mut acc = [_mm256_loadu_ps(weights.padded_bias().as_ptr().add(ob)); N];
        for (input, seg) in inputs.iter().zip(weights.segments()) {
            let base = input
                .as_slice()
                .as_ptr()
                .add(input.padded_offset(y + off, x0 + off));
            let w = weights.segment_weights(seg).as_ptr().add(ob);
            let rs = input.row_stride();
            match seg.channels {
                1 => acc8::<1, N>(&mut acc, base, rs, w, k, oc, 1),
                2 => acc8::<2, N>(&mut acc, base, rs, w, k, oc, 2),
                8 => acc8::<8, N>(&mut acc, base, rs, w, k, oc, 8),
                16 => acc8::<16, N>(&mut acc, base, rs, w, k, oc, 16),
                c => acc8::<0, N>(&mut acc, base, rs, w, k, oc, c),
            }
        }
        let o = out.offset(y, x0) + ob;
        let dst = out.as_mut_slice().as_mut_ptr().add(o);
        for (n, a) in acc.iter().enumerate() {
            if n < valid {
                _mm256_storeu_ps(dst.add(n * oc), *a);
            }
        }
        activate_stored256(dst, valid, oc, activation);
    }
}

/// Applies the activation to `pixels` stored 8-lane vectors `stride` floats
/// apart.
///
/// Why in memory rather than on the accumulators: a loop over the
/// accumulators with the sigmoid's large body is not unrolled for long
/// strips, and an accumulator array indexed by a loop variable cannot live
/// in registers — LLVM then keeps all of them on the stack through the hot
/// loop. Storing first (a tiny, fully unrolled loop) keeps them in registers.
#[inline(always)]
pub(super) unsafe fn activate_stored256(
    dst: *mut f32,
    pixels: usize,
    stride: usize,
    activation: Activation,
) {
    if activation == Activation::Identity {
        return;
    }
    for n in 0..pixels {
        unsafe {
            let p = dst.add(n * stride);
            _mm256_storeu_ps(p, activate256(_mm256_loadu_ps(p), activation));
        }
    }
}

/// Applies the activation to `len` contiguous floats (a multiple of 8).
#[inline(always)]
pub(super) unsafe fn activate_contiguous256(dst: *mut f32, len: usize, activation: Activation) {
    unsafe { activate_stored256(dst, len / 8, 8, activation) }
}

/// Adds one segment's contribution to the M values of `N` tiles at one `ξ`
/// for 8 output channels (`C` as in [`acc8`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn winograd_acc8<const C: usize, const N: usize>(
    acc: &mut [__m256; N],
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
                let wv = _mm256_loadu_ps(u.add(ic * oc));
                for (n, a) in acc.iter_mut().enumerate() {
                    *a = _mm256_fmadd_ps(wv, _mm256_set1_ps(*v.add(n * ALPHA * c + ic)), *a);
                }
            }
        }
    }
}

/// The M values of `N` tiles starting at tile `t0`, at one `ξ`, for output
/// channels `ob..ob + 8`; stores the first `valid` tiles.
#[inline(always)]
pub(super) unsafe fn winograd_strip8<const N: usize>(
    row: &MRow,
    xi: usize,
    ob: usize,
    t0: usize,
    valid: usize,
) {
    let oc = row.out_channels;
    unsafe {
        let mut acc = [_mm256_setzero_ps(); N];
        for seg in row.segments {
            match seg.channels {
                8 => winograd_acc8::<8, N>(&mut acc, seg, xi, ob, t0, oc, 8),
                16 => winograd_acc8::<16, N>(&mut acc, seg, xi, ob, t0, oc, 16),
                c => winograd_acc8::<0, N>(&mut acc, seg, xi, ob, t0, oc, c),
            }
        }
        for (n, a) in acc.iter().enumerate() {
            if n < valid {
                _mm256_storeu_ps(row.m.add(((t0 + n) * ALPHA + xi) * oc + ob), *a);
            }
        }
    }
}

/// Winograd `V = Bᵀ d` for one tile, 8 channels at a time (see
/// [`winograd::input_tile_scalar`] for the formulas); other channel counts
/// take the scalar version.
#[inline(always)]
pub(super) unsafe fn winograd_input_tile(src: *const f32, dst: *mut f32, c: usize) {
    if !c.is_multiple_of(8) {
        return unsafe { winograd::input_tile_scalar(src, dst, c) };
    }
    unsafe {
        let k = |v: f32| _mm256_set1_ps(v);
        for i in (0..c).step_by(8) {
            let d = |l: usize| _mm256_loadu_ps(src.add(l * c + i));
            let (d0, d1, d2, d3, d4, d5, d6, d7) = (d(0), d(1), d(2), d(3), d(4), d(5), d(6), d(7));
            let a12 = _mm256_fnmadd_ps(k(4.25), d4, _mm256_add_ps(d2, d6));
            let b12 = _mm256_fnmadd_ps(k(4.25), d3, _mm256_add_ps(d1, d5));
            let a34 = _mm256_fnmadd_ps(k(1.25), d4, _mm256_fmadd_ps(k(0.25), d2, d6));
            let b34 = _mm256_fmadd_ps(
                k(2.0),
                d5,
                _mm256_fnmadd_ps(k(2.5), d3, _mm256_mul_ps(k(0.5), d1)),
            );
            let a56 = _mm256_fnmadd_ps(k(5.0), d4, _mm256_fmadd_ps(k(4.0), d2, d6));
            let b56 = _mm256_fmadd_ps(
                k(0.5),
                d5,
                _mm256_fnmadd_ps(k(2.5), d3, _mm256_mul_ps(k(2.0), d1)),
            );
            let v = [
                _mm256_fmadd_ps(k(5.25), _mm256_sub_ps(d2, d4), _mm256_sub_ps(d6, d0)),
                _mm256_add_ps(a12, b12),
                _mm256_sub_ps(a12, b12),
                _mm256_add_ps(a34, b34),
                _mm256_sub_ps(a34, b34),
                _mm256_add_ps(a56, b56),
                _mm256_sub_ps(a56, b56),
                _mm256_fmadd_ps(k(5.25), _mm256_sub_ps(d3, d5), _mm256_sub_ps(d7, d1)),
            ];
            for (xi, v) in v.into_iter().enumerate() {
                _mm256_storeu_ps(dst.add(xi * c + i), v);
            }
        }
    }
}

/// Winograd `y = bias + Aᵀ M` for one tile, 8 output channels at a time
/// (`oc` is a multiple of 8).
#[inline(always)]
pub(super) unsafe fn winograd_output_tile(
    m: *const f32,
    bias: *const f32,
    dst: *mut f32,
    oc: usize,
    pixels: usize,
) {
    unsafe {
        let k = |v: f32| _mm256_set1_ps(v);
        for o in (0..oc).step_by(8) {
            let mm = |xi: usize| _mm256_loadu_ps(m.add(xi * oc + o));
            let (m1, m2, m3, m4, m5, m6) = (mm(1), mm(2), mm(3), mm(4), mm(5), mm(6));
            let (s12, d12) = (_mm256_add_ps(m1, m2), _mm256_sub_ps(m1, m2));
            let (s34, d34) = (_mm256_add_ps(m3, m4), _mm256_sub_ps(m3, m4));
            let (s56, d56) = (_mm256_add_ps(m5, m6), _mm256_sub_ps(m5, m6));
            let b = _mm256_loadu_ps(bias.add(o));
            let y = [
                _mm256_add_ps(
                    b,
                    _mm256_add_ps(_mm256_add_ps(mm(0), s12), _mm256_add_ps(s34, s56)),
                ),
                _mm256_add_ps(
                    b,
                    _mm256_fmadd_ps(k(0.5), d56, _mm256_fmadd_ps(k(2.0), d34, d12)),
                ),
                _mm256_add_ps(
                    b,
                    _mm256_fmadd_ps(k(0.25), s56, _mm256_fmadd_ps(k(4.0), s34, s12)),
                ),
                _mm256_add_ps(
                    b,
                    _mm256_add_ps(
                        _mm256_fmadd_ps(k(0.125), d56, _mm256_fmadd_ps(k(8.0), d34, d12)),
                        mm(7),
                    ),
                ),
            ];
            for (j, y) in y.into_iter().enumerate().take(pixels) {
                _mm256_storeu_ps(dst.add(j * oc + o), y);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[target_feature(enable = "avx2,fma")]
    fn sigmoid_lanes(x: [f32; 8]) -> [f32; 8] {
        let mut out = [0.0f32; 8];
        // SAFETY: 8 floats each; the caller checked the features.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), sigmoid256(_mm256_loadu_ps(x.as_ptr()))) };
        out
    }

    #[test]
    fn sigmoid256_is_accurate_and_finite_everywhere() {
        if !(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")) {
            return;
        }
        let mut worst = 0.0f64;
        for i in 0..30_000 {
            let x: [f32; 8] = std::array::from_fn(|l| -120.0 + (i * 8 + l) as f32 * 0.001);
            // SAFETY: features detected above.
            let s = unsafe { sigmoid_lanes(x) };
            for (x, s) in x.iter().zip(s) {
                let exact = 1.0 / (1.0 + (-f64::from(*x)).exp());
                worst = worst.max((f64::from(s) - exact).abs());
            }
        }
        assert!(worst < 3e-7, "worst abs error {worst}");
        let extremes = [
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
            88.5,
            -88.5,
        ];
        // SAFETY: features detected above.
        for (x, s) in extremes.iter().zip(unsafe { sigmoid_lanes(extremes) }) {
            assert!((0.0..=1.0).contains(&s), "σ({x}) = {s}");
            assert!(s.is_normal(), "σ({x}) = {s} is subnormal");
        }
    }
}
