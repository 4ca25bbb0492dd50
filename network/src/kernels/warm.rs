//! Keeping a core's vector units at speed between two scans
//! ([`super::Kernels::warm_up`]).
//!
//! Why: measured on this project's 2-vCPU AMD EPYC machine
//! (`filter_process bench --rate-hz 100`, docs/RESULTS.md),
//! a step that follows 10 ms of sleep costs 1.3–2.2× the same step in a hot
//! loop, and neither caches nor idle states explain it: spinning through
//! the wait (with or without `pause`) leaves the step as slow, one full
//! step run just before it (warm caches) still leaves it 1.4× slower, but
//! ~1.5 ms of FMA work with no memory traffic at all brings it back to the
//! hot loop's cost. The core's vector units slow down when they sit unused
//! and take about a millisecond of sustained vector work to come back; a
//! filter that knows when the next scan is due (`--wait hybrid`) runs this
//! burst through the last stretch of its wait.
//!
//! A burst is a fixed number of rounds of `x ← x·B + C` on [`LANES`]
//! independent lanes: dependent FMA chains enough to fill the pipes, in
//! registers, touching no memory, each burst a few microseconds so that a
//! scan arriving mid-warm-up waits no longer than that. Every path computes
//! exactly what the portable one does (a fused multiply-add rounds once,
//! as `f32::mul_add` does), which the tests check.

/// Lanes of the warm-up state: 16 vectors of 8 (`ymm`) or 8 of 16 (`zmm`).
pub const LANES: usize = 128;

#[cfg(target_arch = "x86_64")]
use super::vector::Vector;

/// The multiplier and addend of each round: the lanes converge towards
/// `C / (1 − B)` = 10 and never overflow or go subnormal.
const B: f32 = 0.999;
const C: f32 = 0.01;

/// The warm-up's running state: the lanes the bursts update (kept between
/// bursts so that no burst can be optimised away).
#[derive(Debug, Clone, PartialEq)]
#[repr(C, align(64))]
pub struct WarmUp {
    lanes: [f32; LANES],
}

impl Default for WarmUp {
    fn default() -> Self {
        Self::new()
    }
}

impl WarmUp {
    /// Lanes starting at distinct values (lane `i` at `i / LANES`).
    pub fn new() -> Self {
        Self {
            lanes: std::array::from_fn(|i| i as f32 / LANES as f32),
        }
    }

    pub fn lanes(&self) -> &[f32; LANES] {
        &self.lanes
    }

    pub(super) fn lanes_mut(&mut self) -> &mut [f32; LANES] {
        &mut self.lanes
    }
}

/// The plain implementation: what every path computes.
pub(super) fn portable(lanes: &mut [f32; LANES], rounds: u32) {
    for _ in 0..rounds {
        for x in lanes.iter_mut() {
            *x = x.mul_add(B, C);
        }
    }
}

/// The burst in `V`-wide registers, `N = LANES / V::LANES` of them: the
/// lanes loaded once, `rounds` FMAs each, stored back.
///
/// # Safety
/// The CPU must support `V`'s instructions (see [`Vector`]).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn burst<V: Vector, const N: usize>(lanes: &mut [f32; LANES], rounds: u32) {
    const { assert!(N * V::LANES == LANES) };
    let p = lanes.as_mut_ptr();
    // SAFETY: `lanes` holds N × V::LANES floats; unaligned loads and stores,
    // on a CPU with V's instructions (the caller's promise).
    unsafe {
        let mut v: [V; N] = std::array::from_fn(|i| V::load(p.add(V::LANES * i)));
        let (b, c) = (V::splat(B), V::splat(C));
        for _ in 0..rounds {
            for x in &mut v {
                *x = V::fmadd(*x, b, c);
            }
        }
        for (i, x) in v.iter().enumerate() {
            V::store(p.add(V::LANES * i), *x);
        }
    }
}

/// AVX2 + FMA: the lanes in 16 `ymm` registers.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn avx2(lanes: &mut [f32; LANES], rounds: u32) {
    // SAFETY: this function's features are __m256's.
    unsafe { burst::<std::arch::x86_64::__m256, 16>(lanes, rounds) }
}

/// AVX-512F: the lanes in 8 `zmm` registers.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn avx512(lanes: &mut [f32; LANES], rounds: u32) {
    // SAFETY: this function's features are __m512's.
    unsafe { burst::<std::arch::x86_64::__m512, 8>(lanes, rounds) }
}

#[cfg(test)]
mod tests {
    use super::super::{KernelPath, Kernels};
    use super::*;

    /// The reference in f64, rounding to f32 after each exact step of
    /// `x·B + C` (the product and sum of two f32 are exact in f64 before the
    /// single rounding an FMA does, up to the double rounding that f64 →
    /// f32 adds, which the tolerance covers).
    fn reference(start: f32, rounds: u32) -> f32 {
        let mut x = start;
        for _ in 0..rounds {
            x = (x as f64 * B as f64 + C as f64) as f32;
        }
        x
    }

    #[test]
    fn every_path_computes_the_portable_lanes_exactly() {
        for rounds in [0, 1, 7, 300] {
            let mut expected = WarmUp::new();
            portable(expected.lanes_mut(), rounds);
            for (i, &x) in expected.lanes().iter().enumerate() {
                let r = reference(i as f32 / LANES as f32, rounds);
                assert!(
                    (x - r).abs() <= 1e-6 * r.abs().max(1.0),
                    "lane {i}: {x} vs {r}"
                );
            }
            for path in KernelPath::available() {
                let mut w = WarmUp::new();
                Kernels::new(path).unwrap().warm_up(&mut w, rounds);
                assert_eq!(w, expected, "{path} after {rounds} rounds");
            }
        }
    }

    #[test]
    fn the_lanes_stay_finite_and_approach_their_fixed_point() {
        let mut w = WarmUp::new();
        Kernels::best().warm_up(&mut w, 50_000);
        let fixed = C / (1.0 - B);
        for &x in w.lanes() {
            assert!((x - fixed).abs() < 1e-3, "{x} vs {fixed}");
        }
    }
}
