//! The SIMD paths of the warp: one width-generic kernel per direction over
//! [`Vector`], and `#[target_feature]` entry points for AVX2 + FMA
//! (`__m256`) and AVX-512 (`__m512` when the channels are a multiple of 16,
//! else EVEX-encoded `__m256`). Channel counts that are not a multiple of 8
//! take the portable code.
//!
//! One output cell's channels are whole vectors (the belief's 16 = one zmm
//! or two ymm, specialised as a constant), so a cell is four loads and four
//! FMAs per vector, plus one for `b_0` at the grid's edge. The generic code
//! is `#[inline(always)]` and closure-free, so that it is compiled with the
//! entry point's features (see [`crate::kernels`]).

use std::arch::x86_64::*;

use super::{CellKind, WarpPlan, portable};
use crate::kernels::PaddedHwc;
use crate::kernels::vector::Vector;

/// [`WarpPlan::warp`] for `C` channels (0: the runtime `c`, a multiple of
/// `V::LANES`).
///
/// # Safety
/// The CPU runs `V`'s instructions; `src`, `initial` and `dst` hold every
/// pixel of the plan's padded grid with `c` channels (every tap and pixel of
/// the plan indexes that grid).
#[inline(always)]
unsafe fn warp<V: Vector, const C: usize>(
    plan: &WarpPlan,
    c: usize,
    src: *const f32,
    initial: *const f32,
    dst: *mut f32,
) {
    let c = if C == 0 { c } else { C };
    // SAFETY: the caller guarantees the CPU and that every `pixel · c + b`
    // with `b < c` below is inside the buffers; `c` is a multiple of
    // `V::LANES`, so each vector access stays in its pixel.
    unsafe {
        for cell in &plan.cells {
            let own = cell.pixel as usize * c;
            let d = dst.add(own);
            match cell.kind {
                CellKind::Copy => {
                    let s = src.add(cell.taps[0] as usize * c);
                    for b in (0..c).step_by(V::LANES) {
                        V::store(d.add(b), V::load(s.add(b)));
                    }
                }
                CellKind::Initial => {
                    let s = initial.add(own);
                    for b in (0..c).step_by(V::LANES) {
                        V::store(d.add(b), V::load(s.add(b)));
                    }
                }
                CellKind::Blend => {
                    let s0 = src.add(cell.taps[0] as usize * c);
                    let s1 = src.add(cell.taps[1] as usize * c);
                    let s2 = src.add(cell.taps[2] as usize * c);
                    let s3 = src.add(cell.taps[3] as usize * c);
                    let w0 = V::splat(cell.weights[0]);
                    let w1 = V::splat(cell.weights[1]);
                    let w2 = V::splat(cell.weights[2]);
                    let w3 = V::splat(cell.weights[3]);
                    let wi = V::splat(cell.initial);
                    let i = initial.add(own);
                    let edge = cell.initial != 0.0;
                    for b in (0..c).step_by(V::LANES) {
                        let mut acc = V::fmadd(w0, V::load(s0.add(b)), V::zero());
                        acc = V::fmadd(w1, V::load(s1.add(b)), acc);
                        acc = V::fmadd(w2, V::load(s2.add(b)), acc);
                        acc = V::fmadd(w3, V::load(s3.add(b)), acc);
                        if edge {
                            acc = V::fmadd(wi, V::load(i.add(b)), acc);
                        }
                        V::store(d.add(b), acc);
                    }
                }
            }
        }
    }
}

/// `p[b] += w · g[b]` for the `c` floats of one pixel.
///
/// # Safety
/// The CPU runs `V`'s instructions; `p` and `g` hold `c` floats, a multiple
/// of `V::LANES`.
#[cfg(feature = "backward")]
#[inline(always)]
unsafe fn scatter<V: Vector>(p: *mut f32, w: V, g: *const f32, c: usize) {
    for b in (0..c).step_by(V::LANES) {
        // SAFETY: as documented, `b + LANES ≤ c`.
        unsafe { V::store(p.add(b), V::fmadd(w, V::load(g.add(b)), V::load(p.add(b)))) };
    }
}

/// [`WarpPlan::warp_adjoint`] for `C` channels (0: the runtime `c`);
/// `grad_initial` may be null (a fixed `b_0`).
///
/// # Safety
/// As for [`warp`], with `grad_dst`, `grad_src` and (if not null)
/// `grad_initial` for the buffers.
#[cfg(feature = "backward")]
#[inline(always)]
unsafe fn warp_adjoint<V: Vector, const C: usize>(
    plan: &WarpPlan,
    c: usize,
    grad_dst: *const f32,
    grad_src: *mut f32,
    grad_initial: *mut f32,
) {
    let c = if C == 0 { c } else { C };
    // SAFETY: as for `warp`: every pixel and tap indexes the buffers, and
    // `grad_initial` is only used when not null.
    unsafe {
        let one = V::splat(1.0);
        for cell in &plan.cells {
            let own = cell.pixel as usize * c;
            let g = grad_dst.add(own);
            match cell.kind {
                CellKind::Copy => {
                    scatter(grad_src.add(cell.taps[0] as usize * c), one, g, c);
                }
                CellKind::Initial => {
                    if !grad_initial.is_null() {
                        scatter(grad_initial.add(own), one, g, c);
                    }
                }
                CellKind::Blend => {
                    for k in 0..4 {
                        let w = V::splat(cell.weights[k]);
                        scatter(grad_src.add(cell.taps[k] as usize * c), w, g, c);
                    }
                    if !grad_initial.is_null() && cell.initial != 0.0 {
                        scatter(grad_initial.add(own), V::splat(cell.initial), g, c);
                    }
                }
            }
        }
    }
}

/// The warp's buffers as pointers: `(src, initial, dst)`.
fn pointers(
    src: &PaddedHwc,
    initial: &PaddedHwc,
    dst: &mut PaddedHwc,
) -> (*const f32, *const f32, *mut f32) {
    (
        src.as_slice().as_ptr(),
        initial.as_slice().as_ptr(),
        dst.as_mut_slice().as_mut_ptr(),
    )
}

/// The adjoint's buffers as pointers: `(grad_dst, grad_src, grad_initial
/// or null)`.
#[cfg(feature = "backward")]
fn adjoint_pointers(
    grad_dst: &PaddedHwc,
    grad_src: &mut PaddedHwc,
    grad_initial: Option<&mut PaddedHwc>,
) -> (*const f32, *mut f32, *mut f32) {
    (
        grad_dst.as_slice().as_ptr(),
        grad_src.as_mut_slice().as_mut_ptr(),
        grad_initial.map_or(std::ptr::null_mut(), |g| g.as_mut_slice().as_mut_ptr()),
    )
}

/// See [`WarpPlan::warp`].
///
/// # Safety
/// The CPU must support AVX2 and FMA; shapes as checked by `WarpPlan::warp`.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn warp_avx2(
    plan: &WarpPlan,
    src: &PaddedHwc,
    initial: &PaddedHwc,
    dst: &mut PaddedHwc,
) {
    let c = dst.channels();
    if !c.is_multiple_of(8) {
        return portable::warp(plan, src, initial, dst);
    }
    let (s, i, d) = pointers(src, initial, dst);
    // SAFETY: forwarded from the caller; `c` is a multiple of 8 lanes.
    unsafe {
        match c {
            16 => warp::<__m256, 16>(plan, c, s, i, d),
            _ => warp::<__m256, 0>(plan, c, s, i, d),
        }
    }
}

/// See [`WarpPlan::warp`].
///
/// # Safety
/// The CPU must support AVX-512F/VL, AVX2 and FMA; shapes as checked by
/// `WarpPlan::warp`.
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
pub(super) unsafe fn warp_avx512(
    plan: &WarpPlan,
    src: &PaddedHwc,
    initial: &PaddedHwc,
    dst: &mut PaddedHwc,
) {
    let c = dst.channels();
    if !c.is_multiple_of(8) {
        return portable::warp(plan, src, initial, dst);
    }
    let (s, i, d) = pointers(src, initial, dst);
    // SAFETY: forwarded from the caller; `c` is a multiple of each arm's lanes.
    unsafe {
        match c {
            16 => warp::<__m512, 16>(plan, c, s, i, d),
            _ if c.is_multiple_of(16) => warp::<__m512, 0>(plan, c, s, i, d),
            _ => warp::<__m256, 0>(plan, c, s, i, d),
        }
    }
}

/// See [`WarpPlan::warp_adjoint`].
///
/// # Safety
/// The CPU must support AVX2 and FMA; shapes as checked by
/// `WarpPlan::warp_adjoint`.
#[cfg(feature = "backward")]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn warp_adjoint_avx2(
    plan: &WarpPlan,
    grad_dst: &PaddedHwc,
    grad_src: &mut PaddedHwc,
    grad_initial: Option<&mut PaddedHwc>,
) {
    let c = grad_dst.channels();
    if !c.is_multiple_of(8) {
        return portable::warp_adjoint(plan, grad_dst, grad_src, grad_initial);
    }
    let (g, s, i) = adjoint_pointers(grad_dst, grad_src, grad_initial);
    // SAFETY: forwarded from the caller; `c` is a multiple of 8 lanes.
    unsafe {
        match c {
            16 => warp_adjoint::<__m256, 16>(plan, c, g, s, i),
            _ => warp_adjoint::<__m256, 0>(plan, c, g, s, i),
        }
    }
}

/// See [`WarpPlan::warp_adjoint`].
///
/// # Safety
/// The CPU must support AVX-512F/VL, AVX2 and FMA; shapes as checked by
/// `WarpPlan::warp_adjoint`.
#[cfg(feature = "backward")]
#[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
pub(super) unsafe fn warp_adjoint_avx512(
    plan: &WarpPlan,
    grad_dst: &PaddedHwc,
    grad_src: &mut PaddedHwc,
    grad_initial: Option<&mut PaddedHwc>,
) {
    let c = grad_dst.channels();
    if !c.is_multiple_of(8) {
        return portable::warp_adjoint(plan, grad_dst, grad_src, grad_initial);
    }
    let (g, s, i) = adjoint_pointers(grad_dst, grad_src, grad_initial);
    // SAFETY: forwarded from the caller; `c` is a multiple of each arm's lanes.
    unsafe {
        match c {
            16 => warp_adjoint::<__m512, 16>(plan, c, g, s, i),
            _ if c.is_multiple_of(16) => warp_adjoint::<__m512, 0>(plan, c, g, s, i),
            _ => warp_adjoint::<__m256, 0>(plan, c, g, s, i),
        }
    }
}
