//! The portable path: plain Rust, no intrinsics, correct on any CPU.
//!
//! Written in the same strip-and-vector shape as the SIMD paths, with the
//! vectors as `[f32; 8]` arrays so that LLVM vectorises the lane loops for
//! whatever the compilation target offers (SSE2 on baseline x86-64). It uses
//! separate multiplies and adds: `f32::mul_add` without a hardware FMA
//! target feature is a slow library call.

use super::exp_consts::*;
use super::winograd::{
    self, ALPHA, MRow, WINOGRAD_KERNEL, WinogradPath, WinogradScratch, WinogradWeights,
};
use super::{Activation, ConvWeights, PAD, PaddedHwc};

/// Output channels per vector.
const LANES: usize = 8;
/// Output pixels per strip (4 × 8 accumulators fit SSE2's 16 registers).
const STRIP: usize = 4;

/// Logistic sigmoid with the same clamped Cephes `exp` as the SIMD paths,
/// branch-free so that it vectorises inside lane loops.
#[inline(always)]
pub(crate) fn sigmoid(x: f32) -> f32 {
    /// `1.5 · 2^23`: adding and subtracting it rounds to the nearest integer
    /// without SSE4.1's `roundps`.
    const ROUND: f32 = 12_582_912.0;
    let t = (-x).clamp(-CLAMP, CLAMP);
    let n = (t * LOG2E + ROUND) - ROUND;
    let r = t - n * LN2_HI - n * LN2_LO;
    let p = ((((P0 * r + P1) * r + P2) * r + P3) * r + P4) * r + P5;
    let e = p * (r * r) + r + 1.0;
    // 2^n by building the exponent field (|n| ≤ 116 after the clamp).
    let scale = f32::from_bits(((n as i32 + 127) as u32) << 23);
    1.0 / (1.0 + e * scale)
}

#[inline(always)]
fn activate(v: f32, activation: Activation) -> f32 {
    match activation {
        Activation::Identity => v,
        Activation::Sigmoid => sigmoid(v),
    }
}

/// `acc[n] += w · x[n]` lane-wise: the one inner operation of the portable
/// kernels, on fixed-size arrays so that LLVM keeps it in vector registers.
#[inline(always)]
fn multiply_add(acc: &mut [[f32; LANES]; STRIP], w: &[f32; LANES], x: [f32; STRIP]) {
    for (a, x) in acc.iter_mut().zip(x) {
        for (a, &w) in a.iter_mut().zip(w) {
            *a += w * x;
        }
    }
}

/// Stores the first `valid` of a strip's accumulators, `stride` floats
/// apart, then activates them in memory. (A loop over the accumulators
/// containing the sigmoid is not unrolled, and an accumulator array indexed
/// by a loop variable is kept on the stack through the whole hot loop.)
///
/// # Safety
/// `dst` must hold `valid` vectors of `LANES` floats, `stride` apart.
#[inline(always)]
unsafe fn store_strip(
    acc: &[[f32; LANES]; STRIP],
    dst: *mut f32,
    stride: usize,
    valid: usize,
    activation: Activation,
) {
    for (n, a) in acc.iter().enumerate() {
        if n < valid {
            // SAFETY: as documented.
            unsafe {
                dst.add(n * stride)
                    .cast::<[f32; LANES]>()
                    .write_unaligned(*a)
            };
        }
    }
    if activation == Activation::Sigmoid {
        for n in 0..valid {
            // SAFETY: as documented.
            let v = unsafe { std::slice::from_raw_parts_mut(dst.add(n * stride), LANES) };
            v.iter_mut().for_each(|v| *v = sigmoid(*v));
        }
    }
}

/// See [`super::Kernels::conv`].
pub(super) fn conv(
    weights: &ConvWeights,
    inputs: &[&PaddedHwc],
    out: &mut PaddedHwc,
    activation: Activation,
) {
    let (height, width, oc) = out.dim();
    let k = weights.kernel();
    let off = PAD - k / 2;
    let bias = weights.padded_bias();
    for ob in (0..oc).step_by(LANES) {
        let b: [f32; LANES] = bias[ob..ob + LANES].try_into().expect("LANES floats");
        for y in 0..height {
            for x0 in (0..width).step_by(STRIP) {
                let valid = (width - x0).min(STRIP);
                let mut acc = [b; STRIP];
                for (input, seg) in inputs.iter().zip(weights.segments()) {
                    let c = seg.channels;
                    let kc = k * c;
                    let w = weights.segment_weights(seg).as_ptr();
                    for ky in 0..k {
                        let start = input.padded_offset(y + off + ky, x0 + off);
                        // SAFETY: the checked shapes keep every tap of an
                        // in-grid pixel inside the buffer; a strip's surplus
                        // pixels read the next row or the zero slack.
                        unsafe {
                            let row = input.as_slice().as_ptr().add(start);
                            let w_row = w.add(ky * kc * oc + ob);
                            for j in 0..kc {
                                let wv = w_row.add(j * oc).cast::<[f32; LANES]>().read_unaligned();
                                let x = std::array::from_fn(|n| *row.add(n * c + j));
                                multiply_add(&mut acc, &wv, x);
                            }
                        }
                    }
                }
                let o = out.offset(y, x0) + ob;
                // SAFETY: pixels x0 .. x0 + valid of row y are in the grid.
                unsafe {
                    store_strip(
                        &acc,
                        out.as_mut_slice().as_mut_ptr().add(o),
                        oc,
                        valid,
                        activation,
                    )
                };
            }
        }
    }
}

/// See [`super::Kernels::conv_to_plane`]. Any input channel count: each tap
/// row `(ky, 0..k·C)` is one contiguous dot product, summed in 8 lanes.
pub(super) fn conv_to_plane(
    weights: &ConvWeights,
    input: &PaddedHwc,
    out: &mut [f32],
    activation: Activation,
) {
    let (height, width, c) = input.dim();
    let k = weights.kernel();
    let off = PAD - k / 2;
    let kc = k * c;
    let w = weights.segment_weights(&weights.segments()[0]);
    let bias = weights.padded_bias()[0];
    let data = input.as_slice();
    for y in 0..height {
        for x in 0..width {
            let mut lanes = [0.0f32; LANES];
            let mut tail = 0.0f32;
            for ky in 0..k {
                let start = input.padded_offset(y + off + ky, x + off);
                let row = &data[start..start + kc];
                let w_row = &w[ky * kc..(ky + 1) * kc];
                let mut rc = row.chunks_exact(LANES);
                let mut wc = w_row.chunks_exact(LANES);
                for (r, w) in (&mut rc).zip(&mut wc) {
                    for ((l, &r), &w) in lanes.iter_mut().zip(r).zip(w) {
                        *l += r * w;
                    }
                }
                for (&r, &w) in rc.remainder().iter().zip(wc.remainder()) {
                    tail += r * w;
                }
            }
            let sum = ((lanes[0] + lanes[4]) + (lanes[1] + lanes[5]))
                + ((lanes[2] + lanes[6]) + (lanes[3] + lanes[7]));
            out[y * width + x] = activate(bias + sum + tail, activation);
        }
    }
}

/// See [`super::Kernels::conv5x5_winograd`].
pub(super) fn conv5x5_winograd(
    weights: &WinogradWeights,
    inputs: &[&PaddedHwc],
    out: &mut PaddedHwc,
    addend: Option<&PaddedHwc>,
    activation: Activation,
    scratch: &mut WinogradScratch,
) {
    // SAFETY: shapes checked by the caller; plain Rust needs no CPU features.
    unsafe { winograd::drive::<Portable>(weights, inputs, addend, out, scratch, activation) }
}

/// The portable [`WinogradPath`].
struct Portable;

impl WinogradPath for Portable {
    #[inline(always)]
    unsafe fn input_tile(src: *const f32, dst: *mut f32, c: usize) {
        // SAFETY: `WinogradPath::input_tile`'s contract (`src` readable for 8 pixels of `c`
        // channels, `dst` writable for `[ξ][c]`) is all the scalar transform needs.
        unsafe { winograd::input_tile_scalar(src, dst, c) }
    }
    #[inline(always)]
    unsafe fn output_tile(
        m: *const f32,
        bias: *const f32,
        dst: *mut f32,
        oc: usize,
        pixels: usize,
    ) {
        // SAFETY: `WinogradPath::output_tile`'s contract (`m` readable for `[ξ][oc]`,
        // `bias` for `oc` floats, `dst` writable for `pixels` outputs `oc` floats apart) is
        // all the scalar transform needs.
        unsafe { winograd::output_tile_scalar(m, bias, dst, oc, pixels) }
    }
    #[inline(always)]
    unsafe fn m_row(row: &MRow) {
        winograd_m_row(row)
    }
    #[inline(always)]
    unsafe fn activate(p: *mut f32, len: usize, activation: Activation) {
        if activation == Activation::Sigmoid {
            // SAFETY: `drive` passes one output row of `len` floats.
            unsafe { std::slice::from_raw_parts_mut(p, len) }
                .iter_mut()
                .for_each(|v| *v = sigmoid(*v));
        }
    }
}

/// The M step of one output row in strips of [`STRIP`] tiles × 8 channels.
fn winograd_m_row(row: &MRow) {
    let oc = row.out_channels;
    for ob in (0..oc).step_by(LANES) {
        for xi in 0..ALPHA {
            for t0 in (0..row.tiles).step_by(STRIP) {
                let valid = (row.tiles - t0).min(STRIP);
                let mut acc = [[0.0f32; LANES]; STRIP];
                for seg in row.segments {
                    let c = seg.channels;
                    for ky in 0..WINOGRAD_KERNEL {
                        // SAFETY: `drive` hands out its ring rows
                        // ([tile][ξ][ic], with slack past the last tile for
                        // a strip's surplus tiles) and the packed weights
                        // ([ξ][ky][ic][oc]).
                        unsafe {
                            let v = seg.rows[ky].add((t0 * ALPHA + xi) * c);
                            let u = seg.weights.add((xi * WINOGRAD_KERNEL + ky) * c * oc + ob);
                            for ic in 0..c {
                                let wv = u.add(ic * oc).cast::<[f32; LANES]>().read_unaligned();
                                let x = std::array::from_fn(|n| *v.add(n * ALPHA * c + ic));
                                multiply_add(&mut acc, &wv, x);
                            }
                        }
                    }
                }
                // SAFETY: `m` holds tiles × ALPHA × oc values.
                unsafe {
                    store_strip(
                        &acc,
                        row.m.add((t0 * ALPHA + xi) * oc + ob),
                        ALPHA * oc,
                        valid,
                        Activation::Identity,
                    )
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigmoid_is_accurate_and_finite_everywhere() {
        let mut worst = 0.0f64;
        let mut x = -120.0f32;
        while x < 120.0 {
            let exact = 1.0 / (1.0 + (-(x as f64)).exp());
            worst = worst.max((sigmoid(x) as f64 - exact).abs());
            x += 0.001_3;
        }
        assert!(worst < 2e-7, "worst abs error {worst}");
        for x in [
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
        ] {
            let s = sigmoid(x);
            assert!((0.0..=1.0).contains(&s), "σ({x}) = {s}");
            assert!(s == 0.0 || s.is_normal(), "σ({x}) = {s} is subnormal");
        }
    }
}
