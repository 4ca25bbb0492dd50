//! The tracker's weight gradient by 1-D Winograd minimal filtering along
//! rows: the dual of the forward pass's F(4, 5).
//!
//! # Why
//! The tracker's weight gradient, `dW[ky][kx][ic][oc] = Σ_{y,x} δ[y, x][oc] ·
//! in[y + ky − 2, x + kx − 2][ic]`, is as much arithmetic as its forward
//! convolution (24·16·25 multiply-adds per pixel), and the direct kernel
//! already runs at the FMA peak. Along a row it is, for 4 gradient pixels
//! `x0 … x0 + 3` and the 8 inputs `d_l = in[x0 − 2 + l]` they touch, the
//! correlation `w_k = Σ_{i<4} δ_i · d_{i+k}` (`k < 5`): Winograd F(5, 4)
//! computes it from 8 products instead of 20.
//!
//! # Algorithm
//! Transposing the Toom-Cook convolution `c = V⁻¹[(V_r δ) ⊙ (V_m h)]` (points
//! 0, ±1, ±2, ±½, ∞; `V_r`, `V_m`, `V` evaluate polynomials of 4, 5 and 8
//! coefficients there) gives the correlation `w = V_mᵀ[(V_r δ) ⊙ (V⁻ᵀ d)]`.
//! Per row `y`, tile `t` and transformed index `ξ`:
//!
//! ```text
//! U[ξ][y][t][oc] = Σ_i V_r[ξ][i] · δ[y][4t + i][oc]                  gradient transform
//! V[ξ][r][t][ic] = Σ_l B[ξ][l] · in[r − 2][4t − 2 + l][ic]            input transform, every input row
//! M[ξ][ky][ic][oc] += Σ_{y,t} V[ξ][y + ky][t][ic] · U[ξ][y][t][oc]     products (the wgrad kernel)
//! dW[ky][kx][ic][oc] = Σ_ξ F[kx][ξ] · M[ξ][ky][ic][oc]                 output transform, once per batch
//! ```
//!
//! The products are a 5×1 weight gradient of "pixels" `(y, t)` per `ξ` — the
//! same register-blocked kernel as the direct gradients, with 40% of their
//! multiplications (8 per 4 pixels and 5 taps instead of 20). `M` is linear
//! in every term, so it accumulates over all steps and sequences of a batch
//! and the output transform runs once per batch, in `f64`.
//!
//! # Precision
//! `V_r` holds powers of the points and `B = diag(N_ξ(p_ξ))·V⁻ᵀ` the
//! coefficients of `N_ξ(x) = Π_{l≠ξ}(x − p_l)` (row ∞: of `Π_l(x − p_l)`),
//! all dyadic rationals exact in `f32`; the divisions by `N_ξ(p_ξ)` are
//! folded into `F`, applied in `f64`. The transforms amplify rounding a
//! little (the same 8-point transform as the forward F(4, 5)); the fast path
//! stays within a few 1e-6 of the reference gradient (`tests/backward_fast.rs`).

use ndarray::ArrayViewMut4;

use super::wgrad::{KernelShape, PixelGrid, weight_gradient};
use crate::kernels::{KernelPath, Kernels, PAD, PaddedHwc};
use crate::model::{BELIEF_CHANNELS, ENCODER_CHANNELS, TRACKER_INPUT_CHANNELS, TRACKER_KERNEL};

/// Gradient pixels per tile (the "filter" length of F(5, 4)).
const TILE: usize = 4;
/// Transformed values per tile.
const ALPHA: usize = TILE + TRACKER_KERNEL - 1;
/// Input channels of a product row: the encoder's 8, then the belief's 16.
const IC: usize = TRACKER_INPUT_CHANNELS;
const OC: usize = BELIEF_CHANNELS;
/// Rows of the tracker kernel, and how far a tap reaches above or below.
const KH: usize = TRACKER_KERNEL;
const REACH: usize = KH / 2;
/// The finite interpolation points (the last is ∞).
const POINTS: [f64; ALPHA - 1] = [0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5];

/// Coefficients (constant term first) of `Π (x − r)` over `roots`.
fn poly_from_roots(roots: impl Iterator<Item = f64>) -> [f64; ALPHA] {
    let mut c = [0.0; ALPHA];
    c[0] = 1.0;
    for (degree, r) in roots.enumerate() {
        for i in (0..=degree).rev() {
            c[i + 1] += c[i];
            c[i] *= -r;
        }
    }
    c
}

/// The three transforms (see the module docs).
#[derive(Debug, Clone)]
struct Transforms {
    /// `B[ξ][l]`, applied to the 8 inputs of a tile.
    input: [[f32; ALPHA]; ALPHA],
    /// `V_r[ξ][i]`, applied to the 4 gradient pixels of a tile.
    gradient: [[f32; TILE]; ALPHA],
    /// `F[kx][ξ]`, applied to the accumulated products.
    output: [[f64; ALPHA]; KH],
}

impl Transforms {
    fn new() -> Self {
        let mut t = Self {
            input: [[0.0; ALPHA]; ALPHA],
            gradient: [[0.0; TILE]; ALPHA],
            output: [[0.0; ALPHA]; KH],
        };
        for (xi, &p) in POINTS.iter().enumerate() {
            let others = POINTS.iter().copied().filter(|&q| q != p);
            let n = poly_from_roots(others.clone());
            let n_at_p: f64 = others.map(|q| p - q).product();
            for (b, &n) in t.input[xi].iter_mut().zip(&n) {
                *b = n as f32;
            }
            for i in 0..TILE {
                t.gradient[xi][i] = p.powi(i as i32) as f32;
            }
            for k in 0..KH {
                t.output[k][xi] = p.powi(k as i32) / n_at_p;
            }
        }
        // The point at infinity: leading coefficients.
        let inf = ALPHA - 1;
        let all = poly_from_roots(POINTS.iter().copied());
        for (b, &a) in t.input[inf].iter_mut().zip(&all) {
            *b = a as f32;
        }
        t.gradient[inf][TILE - 1] = 1.0;
        t.output[KH - 1][inf] = 1.0;
        t
    }
}

/// The tracker's weight gradient, accumulated in the Winograd domain.
/// Allocated once per grid; nothing is allocated per step.
#[derive(Debug, Clone)]
pub(crate) struct TrackerWeightGradient {
    transforms: Transforms,
    height: usize,
    tiles: usize,
    /// `V`, `[ξ][height + 4][tiles][24]`.
    inputs: Vec<f32>,
    /// `U`, `[ξ][height][tiles][16]`.
    gradients: Vec<f32>,
    /// `M`, `[ξ][ky][24][16]`.
    products: Vec<f32>,
}

impl TrackerWeightGradient {
    pub(crate) fn new(height: usize, width: usize) -> Self {
        let tiles = width.div_ceil(TILE);
        Self {
            transforms: Transforms::new(),
            height,
            tiles,
            inputs: vec![0.0; ALPHA * (height + 2 * REACH) * tiles * IC],
            gradients: vec![0.0; ALPHA * height * tiles * OC],
            products: vec![0.0; ALPHA * KH * IC * OC],
        }
    }

    /// Adds one step: `dtracker` is `δ` (16 channels), `encoded` and
    /// `belief` the tracker's inputs `e_t` and `b_{t−1}`.
    pub(crate) fn accumulate(
        &mut self,
        kernels: &Kernels,
        dtracker: &PaddedHwc,
        encoded: &PaddedHwc,
        belief: &PaddedHwc,
    ) {
        let width = dtracker.width();
        assert_eq!(self.tiles, width.div_ceil(TILE), "grid width");
        for (buffer, channels) in [(dtracker, OC), (encoded, ENCODER_CHANNELS), (belief, OC)] {
            assert_eq!(
                buffer.dim(),
                (self.height, width, channels),
                "tracker weight-gradient buffer shape"
            );
        }
        match kernels.path() {
            KernelPath::Portable => self.transform(dtracker, encoded, belief),
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => {
                // SAFETY: `Kernels` holds the AVX2 path only on a CPU with AVX2 + FMA, the
                // features `transform_avx2` enables.
                unsafe { self.transform_avx2(dtracker, encoded, belief) }
            }
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => {
                // SAFETY: `Kernels` holds the AVX-512 path only on a CPU that has it, the
                // features `transform_avx512` enables.
                unsafe { self.transform_avx512(dtracker, encoded, belief) }
            }
            #[cfg(not(target_arch = "x86_64"))]
            KernelPath::Avx2 | KernelPath::Avx512 => unreachable!("no x86 paths elsewhere"),
        }
        let (h, t) = (self.height, self.tiles);
        let u_len = h * t * OC;
        let v_rows = h + 2 * REACH;
        let v_len = v_rows * t * IC;
        let m_len = KH * IC * OC;
        for xi in 0..ALPHA {
            let u = PixelGrid::new(&self.gradients[xi * u_len..][..u_len], 0, t * OC, OC, h, t);
            // Row `r` of V is input row `r − 2`, so output row `y`'s tap
            // `ky` is V row `y + ky`: the grid starts REACH rows in.
            let v = PixelGrid::new(
                &self.inputs[xi * v_len..][..v_len],
                REACH * t * IC,
                t * IC,
                IC,
                h,
                t,
            );
            let shape = KernelShape { rows: KH, cols: 1 };
            weight_gradient(
                kernels,
                &u,
                &v,
                shape,
                &mut self.products[xi * m_len..][..m_len],
            );
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn transform_avx2(&mut self, d: &PaddedHwc, e: &PaddedHwc, b: &PaddedHwc) {
        self.transform(d, e, b);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
    unsafe fn transform_avx512(&mut self, d: &PaddedHwc, e: &PaddedHwc, b: &PaddedHwc) {
        self.transform(d, e, b);
    }

    /// `U` and `V` of one step. Written as plain loops over whole channel
    /// vectors and inlined into the `target_feature` wrappers above, so each
    /// path's compiler vectorises them with its own registers.
    #[inline(always)]
    fn transform(&mut self, dtracker: &PaddedHwc, encoded: &PaddedHwc, belief: &PaddedHwc) {
        let (h, t) = (self.height, self.tiles);
        let tr = &self.transforms;
        // V: every input row the kernel reaches, r = y_in + 2.
        let v_rows = h + 2 * REACH;
        for r in 0..v_rows {
            let py = r + PAD - REACH;
            for tile in 0..t {
                // Inputs 4t − 2 … 4t + 5 (padded columns from PAD − 2); the
                // last tile's may run into the next row's zero border.
                let mut d = [[0.0f32; IC]; ALPHA];
                for (l, dl) in d.iter_mut().enumerate() {
                    let px = TILE * tile + l + PAD - REACH;
                    let pe = encoded.padded_offset(py, px);
                    let pb = belief.padded_offset(py, px);
                    dl[..ENCODER_CHANNELS]
                        .copy_from_slice(&encoded.as_slice()[pe..pe + ENCODER_CHANNELS]);
                    dl[ENCODER_CHANNELS..].copy_from_slice(&belief.as_slice()[pb..pb + OC]);
                }
                for (xi, row) in tr.input.iter().enumerate() {
                    let mut out = [0.0f32; IC];
                    for (&coef, dl) in row.iter().zip(&d) {
                        for (o, &v) in out.iter_mut().zip(dl) {
                            *o += coef * v;
                        }
                    }
                    let at = ((xi * v_rows + r) * t + tile) * IC;
                    self.inputs[at..at + IC].copy_from_slice(&out);
                }
            }
        }
        // U: every gradient row; pixels past the grid are the zero border.
        for y in 0..h {
            for tile in 0..t {
                let mut g = [[0.0f32; OC]; TILE];
                for (i, gi) in g.iter_mut().enumerate() {
                    let p = dtracker.padded_offset(y + PAD, TILE * tile + i + PAD);
                    gi.copy_from_slice(&dtracker.as_slice()[p..p + OC]);
                }
                for (xi, row) in tr.gradient.iter().enumerate() {
                    let mut out = [0.0f32; OC];
                    for (&coef, gi) in row.iter().zip(&g) {
                        for (o, &v) in out.iter_mut().zip(gi) {
                            *o += coef * v;
                        }
                    }
                    let at = ((xi * h + y) * t + tile) * OC;
                    self.gradients[at..at + OC].copy_from_slice(&out);
                }
            }
        }
    }

    /// Writes `dW = F·M` into a PyTorch `[16, 24, 5, 5]` gradient (overwriting).
    pub(crate) fn write(&self, mut dst: ArrayViewMut4<f32>) {
        assert_eq!(dst.dim(), (OC, IC, KH, KH), "tracker weight gradient shape");
        let m = |xi: usize, ky: usize, ic: usize, oc: usize| {
            f64::from(self.products[((xi * KH + ky) * IC + ic) * OC + oc])
        };
        for ((oc, ic, ky, kx), v) in dst.indexed_iter_mut() {
            let sum: f64 = (0..ALPHA)
                .map(|xi| self.transforms.output[kx][xi] * m(xi, ky, ic, oc))
                .sum();
            *v = sum as f32;
        }
    }

    pub(crate) fn clear(&mut self) {
        self.products.fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The transforms reproduce the correlation `w_k = Σ_i δ_i d_{i+k}`
    /// exactly (in f64) for every basis pair.
    #[test]
    fn transforms_compute_the_row_correlation() {
        let t = Transforms::new();
        for i in 0..TILE {
            for l in 0..ALPHA {
                // δ = e_i, d = e_l: w_k = [l == i + k].
                for k in 0..KH {
                    let w: f64 = (0..ALPHA)
                        .map(|xi| {
                            t.output[k][xi]
                                * f64::from(t.gradient[xi][i])
                                * f64::from(t.input[xi][l])
                        })
                        .sum();
                    let expected = if l == i + k { 1.0 } else { 0.0 };
                    assert!((w - expected).abs() < 1e-12, "i {i} l {l} k {k}: {w}");
                }
            }
        }
    }
}
