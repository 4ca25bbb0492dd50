//! A width-generic view of the x86 float vectors, so that each SIMD kernel
//! is written once and instantiated at 256 bits (AVX2 + FMA) and 512 bits
//! (AVX-512F).
//!
//! [`Vector`] is implemented for `__m256` and `__m512`. Its methods are
//! `#[inline(always)]` with no `target_feature` of their own: they are only
//! called (through the generic kernels of [`super::x86`] and of the weight
//! gradients) from a path's `#[target_feature]` entry point, are inlined
//! into it and compiled with its features — the `__m256` methods inside the
//! AVX-512 path use EVEX encodings and all 32 registers, and a broadcast
//! ([`Vector::splat`] of a loaded value) folds into the FMA there.
//!
//! What differs between the widths beyond the lane count lives here too:
//! the sigmoid (AVX-512 has `vscalefps` and a 14-bit reciprocal), the
//! transposing lane reduction and the partial store.
//!
//! # Safety
//! Every method needs a CPU with the vector's instructions (AVX2 + FMA for
//! `__m256`, AVX-512F for `__m512`); pointers must be valid for `LANES`
//! floats (or the lanes written).

use std::arch::x86_64::*;

use super::Activation;
use super::exp_consts::*;

/// One SIMD register of `f32` lanes.
pub(crate) trait Vector: Copy {
    /// Floats per vector.
    const LANES: usize;

    unsafe fn zero() -> Self;
    /// Every lane `v` (from memory, a broadcast the FMA can fold).
    unsafe fn splat(v: f32) -> Self;
    /// `LANES` floats from `p` (unaligned).
    unsafe fn load(p: *const f32) -> Self;
    /// `LANES` floats to `p` (unaligned).
    unsafe fn store(p: *mut f32, v: Self);
    /// The first `lanes` (≤ `LANES`) floats of `v` to `p`, nothing beyond.
    unsafe fn store_first(p: *mut f32, v: Self, lanes: usize);
    /// `a · b + c`, rounded once.
    unsafe fn fmadd(a: Self, b: Self, c: Self) -> Self;
    unsafe fn add(a: Self, b: Self) -> Self;
    /// Logistic sigmoid of every lane (see [`super::exp_consts`]), finite
    /// and normal for every input.
    unsafe fn sigmoid(x: Self) -> Self;
    /// The vector whose lane `i` is the sum of the lanes of `acc[i]`, for
    /// the `LANES` vectors of `acc`, with the same addition tree for every
    /// lane (so a pixel's value does not depend on its position in a strip).
    unsafe fn transpose_sum(acc: &[Self]) -> Self;
}

/// `v`, or its sigmoid.
#[inline(always)]
pub(crate) unsafe fn activate<V: Vector>(v: V, activation: Activation) -> V {
    match activation {
        Activation::Identity => v,
        // SAFETY: `activate`'s caller guarantees the CPU runs `V`'s instructions, which is
        // all `V::sigmoid` needs (it touches no memory).
        Activation::Sigmoid => unsafe { V::sigmoid(v) },
    }
}

/// `R` vectors from `p`, `V::LANES` floats apart (one pixel's block).
#[inline(always)]
pub(crate) unsafe fn load_block<V: Vector, const R: usize>(p: *const f32) -> [V; R] {
    // A loop, not `array::from_fn`: its closure has no target features and
    // may stay out of line (see the reductions below).
    // SAFETY: the caller guarantees the CPU runs `V`'s instructions; `V::zero` touches no
    // memory.
    let mut block = [unsafe { V::zero() }; R];
    for (r, v) in block.iter_mut().enumerate() {
        // SAFETY: the caller guarantees `V`'s instructions and `p` readable for `R`
        // vectors, so vector `r < R` at `p + r · LANES` is in bounds.
        *v = unsafe { V::load(p.add(r * V::LANES)) };
    }
    block
}

/// Stores one pixel's block of `R` vectors at `p`.
#[inline(always)]
pub(crate) unsafe fn store_block<V: Vector, const R: usize>(p: *mut f32, block: &[V; R]) {
    for (r, v) in block.iter().enumerate() {
        // SAFETY: the caller guarantees `V`'s instructions and `p` writable for `R`
        // vectors, so vector `r < R` at `p + r · LANES` is in bounds.
        unsafe { V::store(p.add(r * V::LANES), *v) };
    }
}

impl Vector for __m256 {
    const LANES: usize = 8;

    #[inline(always)]
    unsafe fn zero() -> Self {
        // SAFETY: `Vector`'s contract puts the caller on a CPU with AVX2 + FMA (module
        // docs); no memory is touched.
        unsafe { _mm256_setzero_ps() }
    }
    #[inline(always)]
    unsafe fn splat(v: f32) -> Self {
        // SAFETY: the caller guarantees AVX2 + FMA (`Vector`'s contract); no memory is
        // touched.
        unsafe { _mm256_set1_ps(v) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        // SAFETY: the caller guarantees AVX2 and `p` readable for 8 floats; `loadu` needs
        // no alignment.
        unsafe { _mm256_loadu_ps(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Self) {
        // SAFETY: the caller guarantees AVX2 and `p` writable for 8 floats; `storeu` needs
        // no alignment.
        unsafe { _mm256_storeu_ps(p, v) }
    }
    #[inline(always)]
    unsafe fn store_first(p: *mut f32, v: Self, lanes: usize) {
        // SAFETY: the caller guarantees AVX2 and `p` writable for the first `lanes` floats;
        // with fewer than 8 the mask enables only lanes below `lanes`, and a masked store
        // neither writes nor faults on the others.
        unsafe {
            if lanes == Self::LANES {
                _mm256_storeu_ps(p, v);
            } else {
                let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
                let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(lanes as i32), lane);
                _mm256_maskstore_ps(p, mask, v);
            }
        }
    }
    #[inline(always)]
    unsafe fn fmadd(a: Self, b: Self, c: Self) -> Self {
        // SAFETY: the caller guarantees FMA (`__m256`'s contract is AVX2 + FMA); registers
        // only.
        unsafe { _mm256_fmadd_ps(a, b, c) }
    }
    #[inline(always)]
    unsafe fn add(a: Self, b: Self) -> Self {
        // SAFETY: the caller guarantees AVX2; registers only.
        unsafe { _mm256_add_ps(a, b) }
    }

    #[inline(always)]
    unsafe fn sigmoid(x: Self) -> Self {
        // SAFETY: the caller guarantees AVX2 + FMA; the sigmoid computes on registers only,
        // no memory is touched.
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
    unsafe fn transpose_sum(acc: &[Self]) -> Self {
        // The tree leaves its sums in the order of the inputs' bit-rotated
        // indices; feeding pixel 4(j % 2) + j / 2 as input j undoes it.
        // SAFETY: the caller guarantees AVX2; `acc` is a slice whose indexing is bounds-
        // checked, and the shuffles and adds work on registers only.
        unsafe {
            let mut c = [_mm256_setzero_ps(); 4];
            for (i, c) in c.iter_mut().enumerate() {
                let (j, k) = (2 * i, 2 * i + 1);
                *c = halves256(acc[4 * (j % 2) + j / 2], acc[4 * (k % 2) + k / 2]);
            }
            let e = [lo_hi256(c[0], c[1]), lo_hi256(c[2], c[3])];
            even_odd256(e[0], e[1])
        }
    }
}

// The pairwise steps of the lane reductions. They are `#[inline(always)]`
// functions rather than closures: a closure has no target features of its
// own, so LLVM may leave it (and the intrinsics in it) out of line, as real
// calls in the decoder's epilogue.

/// Sums of the 128-bit halves of `p` and `q`, interleaved.
#[inline(always)]
unsafe fn halves256(p: __m256, q: __m256) -> __m256 {
    // SAFETY: only called from `transpose_sum`, whose caller guarantees AVX2; registers
    // only.
    unsafe {
        _mm256_add_ps(
            _mm256_permute2f128_ps::<0x20>(p, q),
            _mm256_permute2f128_ps::<0x31>(p, q),
        )
    }
}

#[inline(always)]
unsafe fn lo_hi256(p: __m256, q: __m256) -> __m256 {
    // SAFETY: only called from `transpose_sum`, whose caller guarantees AVX2; registers
    // only.
    unsafe {
        _mm256_add_ps(
            _mm256_shuffle_ps::<0x44>(p, q),
            _mm256_shuffle_ps::<0xEE>(p, q),
        )
    }
}

#[inline(always)]
unsafe fn even_odd256(p: __m256, q: __m256) -> __m256 {
    // SAFETY: only called from `transpose_sum`, whose caller guarantees AVX2; registers
    // only.
    unsafe {
        _mm256_add_ps(
            _mm256_shuffle_ps::<0x88>(p, q),
            _mm256_shuffle_ps::<0xDD>(p, q),
        )
    }
}

impl Vector for __m512 {
    const LANES: usize = 16;

    #[inline(always)]
    unsafe fn zero() -> Self {
        // SAFETY: `Vector`'s contract puts the caller on a CPU with AVX-512F (module docs);
        // no memory is touched.
        unsafe { _mm512_setzero_ps() }
    }
    #[inline(always)]
    unsafe fn splat(v: f32) -> Self {
        // SAFETY: the caller guarantees AVX-512F (`Vector`'s contract); no memory is
        // touched.
        unsafe { _mm512_set1_ps(v) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        // SAFETY: the caller guarantees AVX-512F and `p` readable for 16 floats; `loadu`
        // needs no alignment.
        unsafe { _mm512_loadu_ps(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Self) {
        // SAFETY: the caller guarantees AVX-512F and `p` writable for 16 floats; `storeu`
        // needs no alignment.
        unsafe { _mm512_storeu_ps(p, v) }
    }
    #[inline(always)]
    unsafe fn store_first(p: *mut f32, v: Self, lanes: usize) {
        let mask = ((1u32 << lanes) - 1) as __mmask16;
        // SAFETY: the caller guarantees AVX-512F and `p` writable for the first `lanes` (≤
        // 16) floats; the mask has bits only for those lanes, and a masked store neither
        // writes nor faults on the others.
        unsafe { _mm512_mask_storeu_ps(p, mask, v) }
    }
    #[inline(always)]
    unsafe fn fmadd(a: Self, b: Self, c: Self) -> Self {
        // SAFETY: the caller guarantees AVX-512F; registers only.
        unsafe { _mm512_fmadd_ps(a, b, c) }
    }
    #[inline(always)]
    unsafe fn add(a: Self, b: Self) -> Self {
        // SAFETY: the caller guarantees AVX-512F; registers only.
        unsafe { _mm512_add_ps(a, b) }
    }

    /// `vscalefps` applies the `2^n` without integer tricks.
    #[inline(always)]
    unsafe fn sigmoid(x: Self) -> Self {
        // SAFETY: the caller guarantees AVX-512F; the sigmoid computes on registers only,
        // no memory is touched.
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
    unsafe fn transpose_sum(acc: &[Self]) -> Self {
        // The tree leaves its sums transposed (as a 4×4 grid of input
        // indices); feeding pixel 4(j % 4) + j / 4 as input j undoes it.
        // SAFETY: the caller guarantees AVX-512F; `acc` is a slice whose indexing is
        // bounds-checked, and the shuffles and adds work on registers only.
        unsafe {
            let mut c = [_mm512_setzero_ps(); 8];
            for (i, c) in c.iter_mut().enumerate() {
                let (j, k) = (2 * i, 2 * i + 1);
                *c = halves512(acc[4 * (j % 4) + j / 4], acc[4 * (k % 4) + k / 4]);
            }
            let mut e = [_mm512_setzero_ps(); 4];
            for (i, e) in e.iter_mut().enumerate() {
                *e = quarters512(c[2 * i], c[2 * i + 1]);
            }
            even_odd512(lo_hi512(e[0], e[1]), lo_hi512(e[2], e[3]))
        }
    }
}

#[inline(always)]
unsafe fn halves512(p: __m512, q: __m512) -> __m512 {
    // SAFETY: only called from `transpose_sum`, whose caller guarantees AVX-512F; registers
    // only.
    unsafe {
        _mm512_add_ps(
            _mm512_shuffle_f32x4::<0x44>(p, q),
            _mm512_shuffle_f32x4::<0xEE>(p, q),
        )
    }
}

#[inline(always)]
unsafe fn quarters512(p: __m512, q: __m512) -> __m512 {
    // SAFETY: only called from `transpose_sum`, whose caller guarantees AVX-512F; registers
    // only.
    unsafe {
        _mm512_add_ps(
            _mm512_shuffle_f32x4::<0x88>(p, q),
            _mm512_shuffle_f32x4::<0xDD>(p, q),
        )
    }
}

#[inline(always)]
unsafe fn lo_hi512(p: __m512, q: __m512) -> __m512 {
    // SAFETY: only called from `transpose_sum`, whose caller guarantees AVX-512F; registers
    // only.
    unsafe {
        _mm512_add_ps(
            _mm512_shuffle_ps::<0x44>(p, q),
            _mm512_shuffle_ps::<0xEE>(p, q),
        )
    }
}

#[inline(always)]
unsafe fn even_odd512(p: __m512, q: __m512) -> __m512 {
    // SAFETY: only called from `transpose_sum`, whose caller guarantees AVX-512F; registers
    // only.
    unsafe {
        _mm512_add_ps(
            _mm512_shuffle_ps::<0x88>(p, q),
            _mm512_shuffle_ps::<0xDD>(p, q),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::KernelPath;
    use super::*;

    /// `V::sigmoid` of `x`, lane by lane, through memory.
    ///
    /// # Safety
    /// The CPU must support `V`'s instructions.
    #[inline(always)]
    unsafe fn sigmoid_lanes<V: Vector, const L: usize>(x: [f32; L]) -> [f32; L] {
        let mut out = [0.0f32; L];
        // SAFETY: the caller guarantees `V`'s instructions (this function's contract), and
        // `L` is `V::LANES` at both call sites, so the load reads inside `x` and the store
        // writes inside `out`.
        unsafe { V::store(out.as_mut_ptr(), V::sigmoid(V::load(x.as_ptr()))) };
        out
    }

    #[target_feature(enable = "avx2,fma")]
    fn sigmoid256(x: [f32; 8]) -> [f32; 8] {
        // SAFETY: the caller checked the features.
        unsafe { sigmoid_lanes::<__m256, 8>(x) }
    }

    #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
    fn sigmoid512(x: [f32; 16]) -> [f32; 16] {
        // SAFETY: the caller checked the features.
        unsafe { sigmoid_lanes::<__m512, 16>(x) }
    }

    /// Worst absolute error against f64 over [-120, 120) in steps of 1e-3,
    /// and that the extremes give normal values in [0, 1].
    fn check_sigmoid<const L: usize>(sigmoid: impl Fn([f32; L]) -> [f32; L], bound: f64) {
        let mut worst = 0.0f64;
        for i in 0..240_000 / L {
            let x: [f32; L] = std::array::from_fn(|l| -120.0 + (i * L + l) as f32 * 0.001);
            for (x, s) in x.iter().zip(sigmoid(x)) {
                let exact = 1.0 / (1.0 + (-f64::from(*x)).exp());
                worst = worst.max((f64::from(s) - exact).abs());
            }
        }
        assert!(worst < bound, "worst abs error {worst}");
        let mut extremes = [0.5f32; L];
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
        for (x, s) in extremes.iter().zip(sigmoid(extremes)) {
            assert!((0.0..=1.0).contains(&s), "σ({x}) = {s}");
            assert!(s.is_normal(), "σ({x}) = {s} is subnormal");
        }
    }

    #[test]
    fn sigmoid256_is_accurate_and_finite_everywhere() {
        if KernelPath::Avx2.is_available() {
            // SAFETY: features detected above.
            check_sigmoid(|x| unsafe { sigmoid256(x) }, 3e-7);
        }
    }

    #[test]
    fn sigmoid512_is_accurate_and_finite_everywhere() {
        if KernelPath::Avx512.is_available() {
            // SAFETY: features detected above.
            check_sigmoid(|x| unsafe { sigmoid512(x) }, 2e-7);
        }
    }
}
