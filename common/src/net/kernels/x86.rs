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
use super::winograd::{ALPHA, MRow, MSegment, WINOGRAD_KERNEL};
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
        _mm256_div_ps(one, _mm256_add_ps(one, _mm256_mul_ps(e, scale)))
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
