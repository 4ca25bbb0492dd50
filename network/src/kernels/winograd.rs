//! The 5×5 convolution by 1-D Winograd minimal filtering along rows,
//! F(4, 5): the tracker's kernel (86% of the step's FLOPs).
//!
//! # Why
//! The direct tracker convolution already runs at ~97% of this core's
//! measured FMA peak (114 GFLOP/s on the Zen 4 it was tuned on), which puts
//! the whole step at ≥ 0.49 ms. Only fewer multiplications can go below
//! that. F(4, 5) computes 4 outputs of a 5-tap row correlation from 8
//! products instead of 20, so the tracker's inner products drop to 40% of
//! the direct count (plus cheap transforms).
//!
//! # Accuracy
//! Winograd transforms amplify rounding: with the interpolation points
//! {0, ±1, ±2, ±½, ∞} (the same 8-point transform as the common F(6, 3))
//! the pre-activation error measured in NumPy is 2–3× that of an f32 direct
//! convolution (e.g. 1.3e-5 vs 5e-6 with weights 16× PyTorch's init scale,
//! pre-activations up to ±19), far inside the 1e-5 bound *after* the
//! sigmoid (slope ≤ ¼). The weight transform is done in f64. The tests hold
//! every path to ≤ 1e-5 against the reference with weights up to 16× init
//! scale.
//!
//! # Algorithm
//! With `d` the 8 input pixels `x0 − 2 .. x0 + 6` of a tile of 4 outputs
//! starting at `x0`, and `g` one kernel row (`kx = 0..5`):
//! `y = Aᵀ[(G g) ⊙ (Bᵀ d)]`. Per output row `y` and transformed index `ξ`:
//! `M[t][ξ][oc] = Σ_{ky, ic} U[ξ][ky][ic][oc] · V[y + ky][t][ξ][ic]`, where
//! `U = G·w` (repacked once, [`WinogradWeights`]) and `V = Bᵀ·d` (computed
//! once per input row into a ring of 5 rows, [`WinogradScratch`]). The
//! `M` step is the same register-blocked broadcast-FMA loop as the direct
//! kernels with tiles in place of pixels; each path supplies it. Then
//! `out[4t + j] = σ(bias + (Aᵀ M[t])[j])`.
//!
//! Tiles past the right edge read at most 3 pixels beyond the row's border,
//! i.e. the next row's zero left border (or the buffer's zero slack), so
//! they compute zeros there and only in-grid outputs are stored.

use ndarray::{ArrayView1, ArrayView4};

use super::buffer::{AlignedVec, SLACK_PIXELS};
use super::{Activation, PAD, PaddedHwc, Segment};

/// Outputs per tile (`m` of F(m, r)).
pub(crate) const TILE: usize = 4;
/// Transformed values per tile (`m + r − 1`).
pub(crate) const ALPHA: usize = 8;
/// The kernel side this algorithm is built for.
pub const WINOGRAD_KERNEL: usize = 5;
/// Input rows one output row reads, and the ring of transformed rows.
const RING: usize = WINOGRAD_KERNEL;

/// `G` (8 × 5) of F(4, 5) for the points 0, 1, −1, 2, −2, ½, −½, ∞, with the
/// interpolation's normalisation folded in, so `Bᵀ` and `Aᵀ` have small
/// exactly representable entries.
const G: [[f64; 5]; ALPHA] = [
    [-1.0, 0.0, 0.0, 0.0, 0.0],
    [-2.0 / 9.0, -2.0 / 9.0, -2.0 / 9.0, -2.0 / 9.0, -2.0 / 9.0],
    [-2.0 / 9.0, 2.0 / 9.0, -2.0 / 9.0, 2.0 / 9.0, -2.0 / 9.0],
    [1.0 / 90.0, 1.0 / 45.0, 2.0 / 45.0, 4.0 / 45.0, 8.0 / 45.0],
    [1.0 / 90.0, -1.0 / 45.0, 2.0 / 45.0, -4.0 / 45.0, 8.0 / 45.0],
    [32.0 / 45.0, 16.0 / 45.0, 8.0 / 45.0, 4.0 / 45.0, 2.0 / 45.0],
    [
        32.0 / 45.0,
        -16.0 / 45.0,
        8.0 / 45.0,
        -4.0 / 45.0,
        2.0 / 45.0,
    ],
    [0.0, 0.0, 0.0, 0.0, 1.0],
];

/// A 5×5 convolution's weights transformed to `U = G·w` and packed
/// `[segment][ξ][ky][ic][oc]` (each segment cache-line aligned), so that for
/// a fixed `ξ` the `(ky, ic)` loop of the M step streams contiguous weight
/// vectors.
#[derive(Debug, Clone)]
pub struct WinogradWeights {
    out_channels: usize,
    in_channels: usize,
    segments: Vec<Segment>,
    packed: AlignedVec,
    bias: AlignedVec,
}

impl WinogradWeights {
    /// Transforms `weight` (`[out, in, 5, 5]`) and `bias` for inputs arriving
    /// as separate buffers of `segments[i]` channels (see
    /// [`super::ConvWeights::new`]).
    ///
    /// # Panics
    /// If the kernel is not 5×5, the output channels are not a multiple of
    /// 8, or `segments` does not add up to the input channels.
    pub fn new(weight: ArrayView4<f32>, bias: Option<ArrayView1<f32>>, segments: &[usize]) -> Self {
        let (out_channels, in_channels, kh, kw) = weight.dim();
        assert!(
            kh == WINOGRAD_KERNEL && kw == WINOGRAD_KERNEL,
            "the Winograd kernel is 5x5 only"
        );
        assert!(
            out_channels.is_multiple_of(8) && out_channels > 0,
            "the Winograd kernel needs a multiple of 8 output channels"
        );
        assert_eq!(
            segments.iter().sum::<usize>(),
            in_channels,
            "input segments must add up to the weight's input channels"
        );
        assert!(
            segments.iter().all(|&c| c > 0),
            "input segments must have at least one channel"
        );
        let (segments, len) = Segment::layout(segments, ALPHA * WINOGRAD_KERNEL * out_channels);
        let mut out = Self {
            out_channels,
            in_channels,
            segments,
            packed: AlignedVec::zeros(len),
            bias: AlignedVec::zeros(out_channels.next_multiple_of(16)),
        };
        out.repack(weight, bias);
        out
    }

    /// Overwrites the weights with new values of the same shape, without
    /// allocating.
    ///
    /// # Panics
    /// If the shapes differ from the ones this was built with.
    pub fn repack(&mut self, weight: ArrayView4<f32>, bias: Option<ArrayView1<f32>>) {
        assert_eq!(
            weight.dim(),
            (
                self.out_channels,
                self.in_channels,
                WINOGRAD_KERNEL,
                WINOGRAD_KERNEL
            ),
            "repack with a weight of a different shape"
        );
        let oc = self.out_channels;
        let packed = self.packed.as_mut_slice();
        for seg in &self.segments {
            let c = seg.channels;
            for (xi, g) in G.iter().enumerate() {
                for ky in 0..WINOGRAD_KERNEL {
                    for ic in 0..c {
                        let dst = seg.offset() + ((xi * WINOGRAD_KERNEL + ky) * c + ic) * oc;
                        for o in 0..oc {
                            let u: f64 = (0..WINOGRAD_KERNEL)
                                .map(|kx| {
                                    g[kx] * f64::from(weight[[o, seg.first_channel + ic, ky, kx]])
                                })
                                .sum();
                            packed[dst + o] = u as f32;
                        }
                    }
                }
            }
        }
        let b = self.bias.as_mut_slice();
        match bias {
            Some(bias) => {
                assert_eq!(bias.len(), oc, "bias length differs from output channels");
                for (dst, &v) in b.iter_mut().zip(bias) {
                    *dst = v;
                }
            }
            None => b.fill(0.0),
        }
    }

    #[inline]
    pub fn out_channels(&self) -> usize {
        self.out_channels
    }

    #[inline]
    pub fn in_channels(&self) -> usize {
        self.in_channels
    }

    #[inline]
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// Packed `U` of one segment, `[ξ][ky][ic][oc]`.
    #[inline]
    pub(crate) fn segment_weights(&self, segment: &Segment) -> &[f32] {
        let len = ALPHA * WINOGRAD_KERNEL * segment.channels * self.out_channels;
        &self.packed.as_slice()[segment.offset()..segment.offset() + len]
    }

    #[inline]
    pub(crate) fn padded_bias(&self) -> &[f32] {
        self.bias.as_slice()
    }
}

/// The buffers one Winograd convolution needs for a given row width: a ring
/// of 5 transformed input rows per segment (`[slot][tile][ξ][ic]`) and the
/// M values of one output row (`[tile][ξ][oc]`). Allocate once (e.g. in a
/// workspace) and reuse.
#[derive(Debug, Clone)]
pub struct WinogradScratch {
    width: usize,
    out_channels: usize,
    channels: Vec<usize>,
    v: Vec<AlignedVec>,
    m: AlignedVec,
}

impl WinogradScratch {
    /// Scratch for `weights` on rows of `width` pixels.
    pub fn new(weights: &WinogradWeights, width: usize) -> Self {
        let tiles = tiles(width);
        let channels: Vec<usize> = weights.segments().iter().map(|s| s.channels).collect();
        Self {
            width,
            out_channels: weights.out_channels(),
            // A strip of tiles past the row's end reads up to
            // SLACK_PIXELS tiles beyond the last slot; never stored.
            v: channels
                .iter()
                .map(|&c| AlignedVec::zeros((RING * tiles + SLACK_PIXELS) * ALPHA * c))
                .collect(),
            channels,
            m: AlignedVec::zeros(tiles * ALPHA * weights.out_channels()),
        }
    }

    /// True if this scratch was made for `weights`' shapes and `width`.
    pub fn fits(&self, weights: &WinogradWeights, width: usize) -> bool {
        self.width == width
            && self.out_channels == weights.out_channels()
            && self.channels.len() == weights.segments().len()
            && self
                .channels
                .iter()
                .zip(weights.segments())
                .all(|(&c, s)| c == s.channels)
    }
}

/// Tiles per row of `width` outputs.
#[inline]
pub(crate) fn tiles(width: usize) -> usize {
    width.div_ceil(TILE)
}

/// One input segment as the M step sees it for one output row.
#[derive(Clone, Copy)]
pub(crate) struct MSegment {
    /// Channels.
    pub channels: usize,
    /// Transformed input rows `y + ky`, `ky = 0..5`, each `[tile][ξ][ic]`.
    pub rows: [*const f32; WINOGRAD_KERNEL],
    /// `U` of this segment, `[ξ][ky][ic][oc]`.
    pub weights: *const f32,
}

/// What the M step computes for one output row: for every `ξ` and output
/// channel, `m[(t · ALPHA + ξ) · oc + o] = Σ_{seg, ky, ic} U · V`.
pub(crate) struct MRow<'a> {
    pub segments: &'a [MSegment],
    pub tiles: usize,
    pub out_channels: usize,
    pub m: *mut f32,
}

/// What a kernel path supplies to [`drive`]: the two transforms for one
/// tile, the M step of one output row and the activation. The methods are
/// `#[inline(always)]` wrappers, so the path's `#[target_feature]` function
/// that calls [`drive`] compiles them with its features.
pub(crate) trait WinogradPath {
    /// `V = Bᵀ d` for one tile: `src` holds its 8 input pixels of `c`
    /// channels (contiguous), `dst` receives `[ξ][c]`.
    unsafe fn input_tile(src: *const f32, dst: *mut f32, c: usize);
    /// `y = bias + Aᵀ M` for one tile: `m` holds `[ξ][oc]`; the first
    /// `pixels` of the 4 outputs go to `dst`, `oc` floats apart.
    unsafe fn output_tile(m: *const f32, bias: *const f32, dst: *mut f32, oc: usize, pixels: usize);
    /// The M step of one output row.
    unsafe fn m_row(row: &MRow);
    /// Applies `activation` to `len` contiguous floats (a multiple of 8).
    unsafe fn activate(p: *mut f32, len: usize, activation: Activation);
}

/// [`WinogradPath::input_tile`] in plain Rust, for any channel count (the
/// portable path, and the SIMD paths' fallback for channel counts that are
/// not a multiple of their vector).
#[inline(always)]
pub(crate) unsafe fn input_tile_scalar(src: *const f32, dst: *mut f32, c: usize) {
    for i in 0..c {
        // SAFETY: the caller guarantees 8 pixels of `c` channels at `src`
        // and 8 × `c` floats at `dst`.
        unsafe {
            let d = |l: usize| *src.add(l * c + i);
            let (d0, d1, d2, d3, d4, d5, d6, d7) = (d(0), d(1), d(2), d(3), d(4), d(5), d(6), d(7));
            let a12 = d2 + d6 - 4.25 * d4;
            let b12 = d1 + d5 - 4.25 * d3;
            let a34 = 0.25 * d2 - 1.25 * d4 + d6;
            let b34 = 0.5 * d1 - 2.5 * d3 + 2.0 * d5;
            let a56 = 4.0 * d2 - 5.0 * d4 + d6;
            let b56 = 2.0 * d1 - 2.5 * d3 + 0.5 * d5;
            let v = [
                (d6 - d0) + 5.25 * (d2 - d4),
                a12 + b12,
                a12 - b12,
                a34 + b34,
                a34 - b34,
                a56 + b56,
                a56 - b56,
                (d7 - d1) + 5.25 * (d3 - d5),
            ];
            for (xi, v) in v.into_iter().enumerate() {
                *dst.add(xi * c + i) = v;
            }
        }
    }
}

/// [`WinogradPath::output_tile`] in plain Rust (the portable path).
#[inline(always)]
pub(crate) unsafe fn output_tile_scalar(
    m: *const f32,
    bias: *const f32,
    dst: *mut f32,
    oc: usize,
    pixels: usize,
) {
    for o in 0..oc {
        // SAFETY: the caller guarantees `m` holds ALPHA × oc values, `bias`
        // oc values and `dst` `pixels` pixels of oc channels.
        unsafe {
            let mm = |xi: usize| *m.add(xi * oc + o);
            let (s12, d12) = (mm(1) + mm(2), mm(1) - mm(2));
            let (s34, d34) = (mm(3) + mm(4), mm(3) - mm(4));
            let (s56, d56) = (mm(5) + mm(6), mm(5) - mm(6));
            let b = *bias.add(o);
            let y = [
                b + ((mm(0) + s12) + (s34 + s56)),
                b + (d12 + 2.0 * d34 + 0.5 * d56),
                b + (s12 + 4.0 * s34 + 0.25 * s56),
                b + ((d12 + 8.0 * d34 + 0.125 * d56) + mm(7)),
            ];
            for (j, v) in y.into_iter().enumerate().take(pixels) {
                *dst.add(j * oc + o) = v;
            }
        }
    }
}

/// Transforms padded row `py` of `input` into ring slot `py % 5`.
#[inline(always)]
unsafe fn input_transform_row<P: WinogradPath>(
    input: &PaddedHwc,
    py: usize,
    ring: &mut AlignedVec,
    tiles: usize,
) {
    let c = input.channels();
    let slot_len = tiles * ALPHA * c;
    // Tile t's first input pixel is output pixel 4t − 2, padded column 4t + PAD − 2.
    let row = input.padded_offset(py, PAD - WINOGRAD_KERNEL / 2);
    // SAFETY: tile t reads padded columns 4t + 1 .. 4t + 8 ≤ width + 7: at
    // most 2 pixels into the next padded row (its zero border) or the slack.
    unsafe {
        let src = input.as_slice().as_ptr().add(row);
        let dst = ring.as_mut_slice().as_mut_ptr().add((py % RING) * slot_len);
        for t in 0..tiles {
            P::input_tile(src.add(t * TILE * c), dst.add(t * ALPHA * c), c);
        }
    }
}

/// The whole convolution: per output row, transform the input rows that
/// entered the window, run the path's M step, transform back, add the row
/// of `addend` (if any) and activate. Inlined into each path's
/// `#[target_feature]` function.
///
/// # Safety
/// Shapes as checked by [`super::Kernels::conv5x5_winograd`]; `P`'s
/// functions must be safe to run on this CPU.
#[inline(always)]
pub(crate) unsafe fn drive<P: WinogradPath>(
    weights: &WinogradWeights,
    inputs: &[&PaddedHwc],
    addend: Option<&PaddedHwc>,
    out: &mut PaddedHwc,
    scratch: &mut WinogradScratch,
    activation: Activation,
) {
    let (height, width, oc) = out.dim();
    let tiles = tiles(width);
    let segs = weights.segments();
    // At most a handful of input segments; a fixed array avoids allocating.
    const MAX_SEGMENTS: usize = 4;
    assert!(
        segs.len() <= MAX_SEGMENTS,
        "at most {MAX_SEGMENTS} input segments"
    );
    let mut m_segments = [MSegment {
        channels: 0,
        rows: [std::ptr::null(); WINOGRAD_KERNEL],
        weights: std::ptr::null(),
    }; MAX_SEGMENTS];
    let m = scratch.m.as_mut_slice().as_mut_ptr();
    let bias = weights.padded_bias().as_ptr();
    for y in 0..height {
        // Output row y reads input rows y − 2 ..= y + 2, i.e. padded rows
        // y + 1 ..= y + 5; the first row fills the whole ring.
        let first = if y == 0 { y + 1 } else { y + RING };
        for py in first..=y + RING {
            for (input, ring) in inputs.iter().zip(scratch.v.iter_mut()) {
                // SAFETY: shapes checked by the caller.
                unsafe { input_transform_row::<P>(input, py, ring, tiles) };
            }
        }
        for ((ms, seg), ring) in m_segments.iter_mut().zip(segs).zip(&scratch.v) {
            let slot_len = tiles * ALPHA * seg.channels;
            let base = ring.as_slice().as_ptr();
            ms.channels = seg.channels;
            ms.weights = weights.segment_weights(seg).as_ptr();
            for (ky, r) in ms.rows.iter_mut().enumerate() {
                // SAFETY: the slot index is < RING.
                *r = unsafe { base.add(((y + 1 + ky) % RING) * slot_len) };
            }
        }
        // SAFETY: as above; `m` holds tiles × ALPHA × oc values and only
        // the in-grid pixels of row `y` are written.
        unsafe {
            P::m_row(&MRow {
                segments: &m_segments[..segs.len()],
                tiles,
                out_channels: oc,
                m,
            });
            let row = out.as_mut_slice().as_mut_ptr().add(out.offset(y, 0));
            for t in 0..tiles {
                let pixels = (width - t * TILE).min(TILE);
                P::output_tile(
                    m.add(t * ALPHA * oc),
                    bias,
                    row.add(t * TILE * oc),
                    oc,
                    pixels,
                );
            }
            if let Some(addend) = addend {
                // A plain loop: inlined into the path's `#[target_feature]`
                // function, it vectorises with the path's instructions.
                let add = addend.as_slice().as_ptr().add(addend.offset(y, 0));
                for i in 0..width * oc {
                    *row.add(i) += *add.add(i);
                }
            }
            P::activate(row, width * oc, activation);
        }
    }
}
