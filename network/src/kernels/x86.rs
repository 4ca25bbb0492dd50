//! The SIMD kernels of the AVX2 and AVX-512 paths, each written once and
//! generic over the vector width ([`Vector`]: `__m256` or `__m512`) and
//! over `R`, the vectors per pixel of an output-channel block (a 16-channel
//! block is two `__m256` or one `__m512`; an 8-channel block one `__m256`).
//! The paths differ only in which instances they use and in their strip
//! widths (register budgets), which their thin `#[target_feature]` entry
//! points in [`super::avx2`] and [`super::avx512`] choose.
//!
//! Everything here is `#[inline(always)]` without a `target_feature` of its
//! own: it is only called from those entry points, is inlined into them and
//! compiled with their features (the AVX-512 path's `__m256` instances use
//! EVEX encodings and all 32 vector registers).
//!
//! # Safety
//! Callers must run on a CPU with the vector's instructions, and uphold the
//! buffer invariants checked by [`super::Kernels`]'s public methods.

use std::arch::x86_64::*;
use std::marker::PhantomData;

use super::vector::{Vector, activate, load_block, store_block};
use super::winograd::{self, ALPHA, MRow, MSegment, WINOGRAD_KERNEL, WinogradPath};
use super::{Activation, ConvWeights, PAD, PaddedHwc};

/// `(y, x0, valid)` of every strip of `n` pixels covering a `height × width`
/// grid row by row; `valid` is how many of its pixels lie inside the grid.
pub(super) fn strips(
    height: usize,
    width: usize,
    n: usize,
) -> impl Iterator<Item = (usize, usize, usize)> {
    (0..height).flat_map(move |y| {
        (0..width)
            .step_by(n)
            .map(move |x0| (y, x0, (width - x0).min(n)))
    })
}

/// `acc[r] += w[r] · b` for every vector of one pixel's block.
#[inline(always)]
unsafe fn fmadd_block<V: Vector, const R: usize>(acc: &mut [V; R], w: &[V; R], b: V) {
    for (a, w) in acc.iter_mut().zip(w) {
        // SAFETY: the caller runs on a CPU with `V`'s instructions (module contract); the
        // FMA works on registers only.
        *a = unsafe { V::fmadd(*w, b, *a) };
    }
}

/// Adds one input segment's contribution to a strip of `N` pixels × one
/// block of `R · LANES` output channels. `C` is the segment's channel
/// count when it is a compiled one (the broadcasts are then at constant
/// offsets `n · C`) and 0 for any other, read from `c` at run time.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn acc<V: Vector, const R: usize, const C: usize, const N: usize>(
    acc: &mut [[V; R]; N],
    base: *const f32,
    row_stride: usize,
    w: *const f32,
    k: usize,
    oc: usize,
    c: usize,
) {
    let c = if C == 0 { c } else { C };
    let kc = k * c;
    // SAFETY: the caller upholds `Kernels`' buffer invariants (module contract):
    // `base` is a strip's first pixel in a padded input whose rows are
    // `row_stride` floats apart, so the `k` rows of `k · c` floats and the `N`
    // pixels `c` floats apart read here lie inside it, and `w` holds
    // `k · k · c · oc` weights; the CPU runs `V`'s instructions.
    unsafe {
        for ky in 0..k {
            let row = base.add(ky * row_stride);
            let w_row = w.add(ky * kc * oc);
            for j in 0..kc {
                let wv = load_block::<V, R>(w_row.add(j * oc));
                let x = row.add(j);
                for (n, a) in acc.iter_mut().enumerate() {
                    fmadd_block(a, &wv, V::splat(*x.add(n * c)));
                }
            }
        }
    }
}

/// One strip of `N` output pixels starting at `(y, x0)` for the `R · LANES`
/// output channels from `ob`, storing the first `valid` pixels.
///
/// Register blocking: `N · R` accumulators, `R` weight vectors and one
/// broadcast per `(ky, j = kx·C + ic)`, each broadcast feeding `R` FMAs.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn strip<V: Vector, const R: usize, const N: usize>(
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
        let mut acc = [load_block::<V, R>(weights.padded_bias().as_ptr().add(ob)); N];
        for (input, seg) in inputs.iter().zip(weights.segments()) {
            let base = input
                .as_slice()
                .as_ptr()
                .add(input.padded_offset(y + off, x0 + off));
            let w = weights.segment_weights(seg).as_ptr().add(ob);
            let rs = input.row_stride();
            match seg.channels {
                1 => self::acc::<V, R, 1, N>(&mut acc, base, rs, w, k, oc, 1),
                2 => self::acc::<V, R, 2, N>(&mut acc, base, rs, w, k, oc, 2),
                8 => self::acc::<V, R, 8, N>(&mut acc, base, rs, w, k, oc, 8),
                16 => self::acc::<V, R, 16, N>(&mut acc, base, rs, w, k, oc, 16),
                c => self::acc::<V, R, 0, N>(&mut acc, base, rs, w, k, oc, c),
            }
        }
        let dst = out.as_mut_slice().as_mut_ptr().add(out.offset(y, x0) + ob);
        for (n, a) in acc.iter().enumerate() {
            if n < valid {
                store_block(dst.add(n * oc), a);
            }
        }
        for r in 0..R {
            activate_stored::<V>(dst.add(r * V::LANES), valid, oc, activation);
        }
    }
}

/// Applies the activation to `pixels` stored vectors `stride` floats apart.
///
/// Why in memory rather than on the accumulators: a loop over the
/// accumulators with the sigmoid's large body is not unrolled for long
/// strips, and an accumulator array indexed by a loop variable cannot live
/// in registers — LLVM then keeps all of them on the stack through the hot
/// loop. Storing first (a tiny, fully unrolled loop) keeps them in registers.
#[inline(always)]
pub(super) unsafe fn activate_stored<V: Vector>(
    dst: *mut f32,
    pixels: usize,
    stride: usize,
    activation: Activation,
) {
    if activation == Activation::Identity {
        return;
    }
    for n in 0..pixels {
        // SAFETY: the caller guarantees `dst` writable for `pixels` vectors `stride` floats
        // apart, so `dst + n · stride` for `n < pixels` is in bounds; the CPU runs `V`'s
        // instructions.
        unsafe {
            let p = dst.add(n * stride);
            V::store(p, activate(V::load(p), activation));
        }
    }
}

/// Applies the activation to `len` contiguous floats (a multiple of
/// `V::LANES`).
#[inline(always)]
pub(super) unsafe fn activate_contiguous<V: Vector>(
    dst: *mut f32,
    len: usize,
    activation: Activation,
) {
    // SAFETY: `activate_stored`'s contract with `len / LANES` vectors one vector apart is
    // this function's (`dst` writable for `len` floats, the CPU running `V`'s
    // instructions).
    unsafe { activate_stored::<V>(dst, len / V::LANES, V::LANES, activation) }
}

/// The input channels [`plane_strip`] is specialised for (the belief).
pub(super) const PLANE_CHANNELS: usize = 16;

/// One strip of `N ≤ 2 · LANES` output pixels of
/// [`super::Kernels::conv_to_plane`] (one output channel, 16 input
/// channels, `R · LANES = 16`), stored to the first `valid` pixels of the
/// plane row from `(y, x0)`. Each pixel's accumulator sums
/// `pixel vector ⊙ weight vector` over the taps (the weight vectors reused
/// across the strip); groups of `LANES` accumulators are then reduced
/// together, lane `i` = pixel `i`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn plane_strip<V: Vector, const R: usize, const N: usize>(
    weights: &ConvWeights,
    input: &PaddedHwc,
    out: &mut [f32],
    activation: Activation,
    y: usize,
    x0: usize,
    valid: usize,
) {
    const C: usize = PLANE_CHANNELS;
    const { assert!(R * V::LANES == C && N <= 2 * V::LANES) };
    let k = weights.kernel();
    let off = PAD - k / 2;
    let width = input.width();
    // SAFETY: shapes checked by the caller; surplus pixels of the last strip
    // read at most N − 1 pixels past a row, inside the slack.
    unsafe {
        let w = weights.segment_weights(&weights.segments()[0]).as_ptr();
        let data = input.as_slice().as_ptr();
        let mut acc = [V::zero(); N];
        for ky in 0..k {
            let row = data.add(input.padded_offset(y + off + ky, x0 + off));
            for kx in 0..k {
                let wv = load_block::<V, R>(w.add((ky * k + kx) * C));
                let p = row.add(kx * C);
                for (n, a) in acc.iter_mut().enumerate() {
                    for (r, w) in wv.iter().enumerate() {
                        *a = V::fmadd(V::load(p.add(n * C + r * V::LANES)), *w, *a);
                    }
                }
            }
        }
        // The accumulators zero-padded to two groups of `LANES` (a fixed
        // array of the larger width's 2 · 16: `2 · V::LANES` is not a
        // constant expression here). Both groups are reduced outside the
        // loop that activates, so the reductions see constant indices; an
        // empty second group is dead code.
        let zero = V::zero();
        let mut padded = [zero; 32];
        padded[..N].copy_from_slice(&acc);
        let bias = V::splat(weights.padded_bias()[0]);
        let sums = [
            V::transpose_sum(&padded[..V::LANES]),
            V::transpose_sum(&padded[V::LANES..2 * V::LANES]),
        ];
        let dst = out.as_mut_ptr().add(y * width + x0);
        for (g, s) in sums.into_iter().enumerate().take(N.div_ceil(V::LANES)) {
            let lanes = valid.saturating_sub(g * V::LANES).min(V::LANES);
            V::store_first(
                dst.add(g * V::LANES),
                activate(V::add(bias, s), activation),
                lanes,
            );
        }
    }
}

/// Adds one segment's contribution to the M values of `N` tiles at one `ξ`
/// for one block of `R · LANES` output channels (`C` as in [`acc`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn winograd_acc<V: Vector, const R: usize, const C: usize, const N: usize>(
    acc: &mut [[V; R]; N],
    seg: &MSegment,
    xi: usize,
    ob: usize,
    t0: usize,
    oc: usize,
    c: usize,
) {
    let c = if C == 0 { c } else { C };
    // With two vectors per tile (AVX2's 16-channel block: 12 accumulators of
    // the 16 registers) the channel loop's trip count is kept opaque, so
    // that LLVM does not unroll it completely: the unrolled loop hoists
    // weight loads, runs out of registers and spills an accumulator on
    // every iteration.
    let channels = if R > 1 { std::hint::black_box(c) } else { c };
    // SAFETY: the caller upholds the M step's layout (`MSegment`):
    // `seg.weights` holds `[ξ][ky][c][oc]` transformed weights and each
    // `seg.rows[ky]` its row's tiles as `[tile][ξ][c]`, with tiles `t0..t0 + N`
    // in the row, `xi < ALPHA` and `ob + R · LANES ≤ oc`, so every offset below
    // stays inside them; the CPU runs `V`'s instructions (module contract).
    unsafe {
        let u = seg.weights.add(xi * WINOGRAD_KERNEL * c * oc + ob);
        for ky in 0..WINOGRAD_KERNEL {
            let v = seg.rows[ky].add((t0 * ALPHA + xi) * c);
            let u = u.add(ky * c * oc);
            for ic in 0..channels {
                let wv = load_block::<V, R>(u.add(ic * oc));
                for (n, a) in acc.iter_mut().enumerate() {
                    fmadd_block(a, &wv, V::splat(*v.add(n * ALPHA * c + ic)));
                }
            }
        }
    }
}

/// The M values of `N` tiles starting at tile `t0`, at one `ξ`, for the
/// `R · LANES` output channels from `ob`; stores the first `valid` tiles.
#[inline(always)]
pub(super) unsafe fn winograd_strip<V: Vector, const R: usize, const N: usize>(
    row: &MRow,
    xi: usize,
    ob: usize,
    t0: usize,
    valid: usize,
) {
    let oc = row.out_channels;
    // SAFETY: `drive`'s pointers cover every tile plus the ring's slack.
    unsafe {
        let mut acc = [[V::zero(); R]; N];
        for seg in row.segments {
            match seg.channels {
                8 => winograd_acc::<V, R, 8, N>(&mut acc, seg, xi, ob, t0, oc, 8),
                16 => winograd_acc::<V, R, 16, N>(&mut acc, seg, xi, ob, t0, oc, 16),
                c => winograd_acc::<V, R, 0, N>(&mut acc, seg, xi, ob, t0, oc, c),
            }
        }
        for (n, a) in acc.iter().enumerate() {
            if n < valid {
                store_block(row.m.add(((t0 + n) * ALPHA + xi) * oc + ob), a);
            }
        }
    }
}

/// What an x86 path adds to the shared 8-lane Winograd transforms: its M
/// step and its activation (calls of the path's `#[target_feature]`
/// functions).
pub(super) trait WinogradRows {
    /// See [`WinogradPath::m_row`].
    unsafe fn m_row(row: &MRow);
    /// See [`WinogradPath::activate`].
    unsafe fn activate(p: *mut f32, len: usize, activation: Activation);
}

/// The [`WinogradPath`] of the x86 path whose rows are `P`: the 8-lane
/// transforms both paths share ([`winograd_input_tile`],
/// [`winograd_output_tile`]) and `P`'s M step and activation.
pub(super) struct X86Winograd<P>(PhantomData<P>);

impl<P: WinogradRows> WinogradPath for X86Winograd<P> {
    #[inline(always)]
    unsafe fn input_tile(src: *const f32, dst: *mut f32, c: usize) {
        // SAFETY: `WinogradPath::input_tile`'s contract (AVX2 present, `src` and `dst`
        // valid for one tile of `c` channels) is `winograd_input_tile`'s.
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
        // SAFETY: `WinogradPath::output_tile`'s contract (AVX2 + FMA present, `m`, `bias`
        // and `dst` valid for one tile of `oc` channels and `pixels` pixels) is
        // `winograd_output_tile`'s.
        unsafe { winograd_output_tile(m, bias, dst, oc, pixels) }
    }
    #[inline(always)]
    unsafe fn m_row(row: &MRow) {
        // SAFETY: `WinogradPath::m_row`'s contract is `WinogradRows::m_row`'s, which `P`
        // implements for its path.
        unsafe { P::m_row(row) }
    }
    #[inline(always)]
    unsafe fn activate(p: *mut f32, len: usize, activation: Activation) {
        // SAFETY: `WinogradPath::activate`'s contract is `WinogradRows::activate`'s, which
        // `P` implements for its path.
        unsafe { P::activate(p, len, activation) }
    }
}

/// Winograd `V = Bᵀ d` for one tile, 8 channels at a time (see
/// [`winograd::input_tile_scalar`] for the formulas); other channel counts
/// take the scalar version.
#[inline(always)]
unsafe fn winograd_input_tile(src: *const f32, dst: *mut f32, c: usize) {
    if !c.is_multiple_of(8) {
        // SAFETY: the scalar version needs only `src` and `dst` valid for one tile of `c`
        // channels, which the caller guarantees.
        return unsafe { winograd::input_tile_scalar(src, dst, c) };
    }
    // SAFETY: the caller guarantees AVX2 (module contract), `src` valid for the
    // tile's 8 pixels of `c` channels and `dst` for `[ξ][c]` with `ξ < ALPHA`
    // (`WinogradPath::input_tile`); `c` is a multiple of 8 here, so every 8-lane
    // access at `l · c + i` with `l < 8`, `i < c` stays inside them.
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
unsafe fn winograd_output_tile(
    m: *const f32,
    bias: *const f32,
    dst: *mut f32,
    oc: usize,
    pixels: usize,
) {
    // SAFETY: the caller guarantees AVX2 + FMA (module contract), `m` valid for
    // `[ξ][oc]` with `ξ < ALPHA`, `bias` for `oc` floats and `dst` for `pixels`
    // outputs `oc` floats apart (`WinogradPath::output_tile`); `oc` is a multiple
    // of 8, so every 8-lane access at `… · oc + o` with `o < oc` stays inside them.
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
