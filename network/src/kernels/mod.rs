//! The fast layer kernels of the network, with explicit SIMD and runtime
//! dispatch.
//!
//! # Paths
//! [`KernelPath`] names one implementation of every kernel:
//! [`KernelPath::Portable`] (plain Rust that LLVM auto-vectorises, correct on
//! any CPU), [`KernelPath::Avx2`] (AVX2 + FMA) and [`KernelPath::Avx512`]
//! (AVX-512F/VL). All of them match [`crate::reference`] to ≤ 1e-5 on
//! every output; they differ from each other only in rounding (summation
//! order, fused or separate multiply-add).
//!
//! The kernels are methods of [`Kernels`], a token that can only be made for
//! a path the CPU supports ([`Kernels::new`] checks it once). That check is
//! what makes calling the `#[target_feature]` functions sound, so dispatch
//! is a single `match` per kernel call and nothing is re-detected per pixel.
//!
//! # Layout
//! Activations live in [`PaddedHwc`] buffers: channels-last with a zero
//! border of [`PAD`] = 3 pixels (enough for 7×7), 64-byte aligned. Weights
//! are repacked once into [`ConvWeights`] (`[ky][kx][ic][oc]` per input
//! segment). See those types for the details and the reasons.
//!
//! # Kernels
//! * [`Kernels::conv`]: `k × k` convolution, `k ∈ {1, 3, 5, 7}`, over one or
//!   more input buffers whose channels are concatenated (any channel count
//!   each), output channels a multiple of 8, bias, then an [`Activation`].
//!   Used for the encoder (2→8, 7×7) and the tracker (8+16→16, 5×5); also
//!   what a backward pass needs for transposed convolutions (e.g. 16→24).
//! * [`Kernels::conv_to_plane`]: the same with one output channel, written to
//!   a plain row-major `H × W` plane: the decoder (16→1, 7×7).
//! * [`Kernels::conv5x5_winograd`]: a 5×5 convolution by Winograd F(4, 5)
//!   along rows ([`WinogradWeights`], [`WinogradScratch`]), output channels
//!   a multiple of 8: the tracker. It needs 40% of the direct method's
//!   multiplications, which is the only way below the direct method's
//!   floor: on the Zen 4 this was tuned on, one core peaks at 114 GFLOP/s
//!   (3.57 G zmm FMA/s, `examples/fma_peak.rs`), so the step's 55.8 MFLOP
//!   take ≥ 0.49 ms directly, and the direct tracker already ran at ~97% of
//!   that peak. Its rounding error is 2–3× the direct method's, far inside
//!   the bound (see `winograd.rs`). A backward pass can use it for the
//!   transposed tracker convolution too (16 → 24 channels is tested).
//!
//! # How the fast paths are built
//! The output vector is a block of output channels of one pixel (16 = one
//! zmm or two ymm; 8 = one ymm). A strip of `N` pixels along a row is
//! register-blocked (N accumulators); for each `(ky, j = kx·C + ic)` the
//! kernel loads one weight vector and does `N` FMAs, each with a broadcast of
//! one input value at a constant offset from a moving pointer (AVX-512 folds
//! the broadcast into the FMA). The number of pixels per strip is a compile-
//! time constant chosen per grid width from a short list (`strip_width`);
//! a strip that runs past the right edge computes its surplus pixels from
//! whatever follows in memory (the next row, or the buffer's zero slack) and
//! stores only the pixels inside the grid. The one-channel decoder instead
//! multiplies whole 16-channel pixel vectors by weight vectors and reduces
//! 16 pixels' accumulators together with a shuffle tree. The sigmoid is a
//! vectorised Cephes-style `exp` (range reduction + degree-5 polynomial)
//! and a reciprocal refined by one Newton step (SIMD paths), applied in
//! each kernel's epilogue, with its input clamped so that no value produces
//! NaN or infinity; its largest absolute error is below 2e-7 on every path
//! (unit-tested against f64).
//!
//! Each SIMD kernel exists once, in `x86.rs`, generic over the vector
//! width (`vector::Vector`, implemented for `__m256` and `__m512`: load,
//! store, broadcast, FMA, sigmoid, lane reduction) and over the vectors per
//! pixel of an output-channel block; `avx2.rs` and `avx512.rs` are thin
//! `#[target_feature]` entry points that pick the instances and strip
//! widths for their register files. The generic code is `#[inline(always)]`
//! so that it is compiled with the entry point's features. A closure has
//! no target features of its own, so LLVM may leave it — and the intrinsics
//! in it — out of line: the first generic decoder's reduction closures and
//! `array::from_fn` calls became real calls and halved its speed. Hot code
//! therefore uses `#[inline(always)]` functions and loops; after editing,
//! `nm -C` on a bench binary should list no `core_arch` function but
//! `_xgetbv` (feature detection).
//!
//! Two code-generation traps shaped the epilogues and loops, and are worth
//! keeping in mind when editing them: an accumulator array indexed by a
//! loop variable that LLVM does not unroll (e.g. a loop containing the
//! sigmoid) is kept on the stack through the whole hot loop, so accumulators
//! are stored first and activated in memory; and with only 16 registers
//! (AVX2) a fully unrolled channel loop hoists loads and spills an
//! accumulator, so that loop's trip count is kept opaque.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod buffer;
mod packed;
mod portable;
#[cfg(target_arch = "x86_64")]
pub(crate) mod vector;
pub mod warm;
mod winograd;
#[cfg(target_arch = "x86_64")]
mod x86;

use std::fmt;
use std::str::FromStr;

use thiserror::Error;

pub use buffer::{MAX_KERNEL, PAD, PaddedHwc, SLACK_PIXELS};
pub use packed::{ConvWeights, Segment};
pub use warm::WarmUp;
pub use winograd::{WINOGRAD_KERNEL, WinogradScratch, WinogradWeights};

/// One implementation of every kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum KernelPath {
    /// Plain Rust, auto-vectorised for the compilation target; any CPU.
    Portable,
    /// AVX2 + FMA (256-bit vectors, 16 registers).
    Avx2,
    /// AVX-512F + AVX-512VL (512-bit vectors, 32 registers).
    Avx512,
}

impl KernelPath {
    /// Every path, slowest first.
    pub const ALL: [KernelPath; 3] = [KernelPath::Portable, KernelPath::Avx2, KernelPath::Avx512];

    /// True if this CPU can run the path.
    pub fn is_available(self) -> bool {
        match self {
            KernelPath::Portable => true,
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => {
                KernelPath::Avx2.is_available()
                    && is_x86_feature_detected!("avx512f")
                    && is_x86_feature_detected!("avx512vl")
            }
            #[cfg(not(target_arch = "x86_64"))]
            KernelPath::Avx2 | KernelPath::Avx512 => false,
        }
    }

    /// The fastest path this CPU can run.
    pub fn detect() -> KernelPath {
        Self::ALL
            .into_iter()
            .rev()
            .find(|p| p.is_available())
            .unwrap_or(KernelPath::Portable)
    }

    /// Every path this CPU can run, slowest first (tests run each one).
    pub fn available() -> Vec<KernelPath> {
        Self::ALL.into_iter().filter(|p| p.is_available()).collect()
    }

    /// The short name used in benchmark output (`simd`) and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            KernelPath::Portable => "portable",
            KernelPath::Avx2 => "avx2",
            KernelPath::Avx512 => "avx512",
        }
    }
}

impl fmt::Display for KernelPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a string names no [`KernelPath`].
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error(
    "Unable to select the kernel path {0:?} since the known ones are portable, avx2 and avx512"
)]
pub struct UnknownKernelPath(pub String);

impl FromStr for KernelPath {
    type Err = UnknownKernelPath;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| UnknownKernelPath(s.to_owned()))
    }
}

/// Why [`Kernels::new`] refused a path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("Unable to use the {0} kernels since this CPU lacks the instructions they need")]
pub struct PathUnavailable(pub KernelPath);

/// What a kernel applies to its pre-activations before storing them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// Store the pre-activation (bias + weighted sum) itself.
    Identity,
    /// Store the logistic sigmoid of it.
    Sigmoid,
}

/// Proof that the CPU runs a [`KernelPath`]; every kernel is a method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Kernels {
    path: KernelPath,
}

impl Kernels {
    /// The kernels of `path`, if this CPU can run them.
    pub fn new(path: KernelPath) -> Result<Self, PathUnavailable> {
        if path.is_available() {
            Ok(Self { path })
        } else {
            Err(PathUnavailable(path))
        }
    }

    /// The fastest kernels this CPU can run.
    pub fn best() -> Self {
        Self {
            path: KernelPath::detect(),
        }
    }

    #[inline]
    pub fn path(&self) -> KernelPath {
        self.path
    }

    /// Runs `rounds` rounds of the warm-up burst on `state`'s lanes in
    /// this path's widest vectors (the [`warm`] module says why): a filter
    /// waiting for a scan it expects soon keeps the core's vector units at
    /// speed with it. About 2.5 ns a round on AVX2 (16 FMAs of 8 lanes).
    pub fn warm_up(&self, state: &mut WarmUp, rounds: u32) {
        let lanes = state.lanes_mut();
        match self.path {
            KernelPath::Portable => warm::portable(lanes, rounds),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Kernels::new` chooses the AVX2 path only on a CPU with AVX2 + FMA.
            KernelPath::Avx2 => unsafe { warm::avx2(lanes, rounds) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the AVX-512 path only on a CPU with AVX-512F.
            KernelPath::Avx512 => unsafe { warm::avx512(lanes, rounds) },
            #[cfg(not(target_arch = "x86_64"))]
            KernelPath::Avx2 | KernelPath::Avx512 => {
                unreachable!("Kernels::new refuses x86 paths elsewhere")
            }
        }
    }

    /// `out = act(bias + conv(concat(inputs), weights))`: a `k × k`, stride
    /// 1, zero-padded ("same") cross-correlation as PyTorch's `conv2d`. Input
    /// `i` supplies `weights.segments()[i]` channels. Only `out`'s interior
    /// is written.
    ///
    /// # Panics
    /// If the output channels are not a multiple of 8, the number or channels
    /// of `inputs` differ from the weights' segments, or any buffer's height
    /// and width differ from `out`'s. (Shape errors are programming errors
    /// here; [`crate::forward::Network`] checks user-facing shapes and
    /// returns errors instead.)
    pub fn conv(
        &self,
        weights: &ConvWeights,
        inputs: &[&PaddedHwc],
        out: &mut PaddedHwc,
        activation: Activation,
    ) {
        assert!(
            weights.out_channels().is_multiple_of(8),
            "conv needs a multiple of 8 output channels, got {}",
            weights.out_channels()
        );
        assert_eq!(
            out.channels(),
            weights.out_channels(),
            "conv output buffer channels"
        );
        assert_eq!(
            inputs.len(),
            weights.segments().len(),
            "conv needs one input buffer per weight segment"
        );
        for (input, seg) in inputs.iter().zip(weights.segments()) {
            assert_eq!(input.channels(), seg.channels, "conv input buffer channels");
            assert_eq!(
                (input.height(), input.width()),
                (out.height(), out.width()),
                "conv input and output grids differ"
            );
        }
        match self.path {
            KernelPath::Portable => portable::conv(weights, inputs, out, activation),
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => {
                // SAFETY: `Kernels::new` chooses the AVX2 path only on a CPU with AVX2 + FMA,
                // and the shapes of `weights`, `inputs` and `out` were checked above.
                unsafe { avx2::conv(weights, inputs, out, activation) }
            }
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => {
                // SAFETY: `Kernels::new` chooses the AVX-512 path only on a CPU that has it,
                // and the shapes were checked above.
                unsafe { avx512::conv(weights, inputs, out, activation) }
            }
            #[cfg(not(target_arch = "x86_64"))]
            KernelPath::Avx2 | KernelPath::Avx512 => {
                unreachable!("Kernels::new refuses x86 paths elsewhere")
            }
        }
    }

    /// `out[y·W + x] = act(bias + conv(input, weights))` for a convolution
    /// with one output channel, written to a row-major `height × width`
    /// plane (the decoder writes straight into an
    /// [`common::grid::Occupancy`]). The SIMD paths are specialised for 16
    /// input channels (the belief); other channel counts use the portable
    /// kernel on every path.
    ///
    /// # Panics
    /// If the weights do not have one output channel and one input segment
    /// with `input`'s channels, or `out.len()` is not `height · width`.
    pub fn conv_to_plane(
        &self,
        weights: &ConvWeights,
        input: &PaddedHwc,
        out: &mut [f32],
        activation: Activation,
    ) {
        assert_eq!(
            weights.out_channels(),
            1,
            "conv_to_plane needs one output channel"
        );
        assert_eq!(
            weights.segments().len(),
            1,
            "conv_to_plane reads one input buffer"
        );
        assert_eq!(
            weights.in_channels(),
            input.channels(),
            "conv_to_plane input channels"
        );
        assert_eq!(
            out.len(),
            input.height() * input.width(),
            "conv_to_plane output plane size"
        );
        match self.path {
            KernelPath::Portable => portable::conv_to_plane(weights, input, out, activation),
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => {
                // SAFETY: `Kernels::new` chooses the AVX2 path only on a CPU with AVX2 + FMA,
                // and the shapes of `weights`, `input` and the plane `out` were checked above.
                unsafe { avx2::conv_to_plane(weights, input, out, activation) }
            }
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => {
                // SAFETY: `Kernels::new` chooses the AVX-512 path only on a CPU that has it,
                // and the shapes were checked above.
                unsafe { avx512::conv_to_plane(weights, input, out, activation) }
            }
            #[cfg(not(target_arch = "x86_64"))]
            KernelPath::Avx2 | KernelPath::Avx512 => {
                unreachable!("Kernels::new refuses x86 paths elsewhere")
            }
        }
    }
}

impl Kernels {
    /// The same convolution as [`Kernels::conv`] for a 5×5 kernel, computed
    /// by Winograd F(4, 5) along rows (see [`WinogradWeights`]'s module for
    /// the reasons and the accuracy): 40% of the direct method's
    /// multiplications. `scratch` must come from
    /// [`WinogradScratch::new`] for these weights and `out`'s width.
    ///
    /// # Panics
    /// On the shape mismatches [`Kernels::conv`] rejects, or a scratch made
    /// for other weights or another width.
    pub fn conv5x5_winograd(
        &self,
        weights: &WinogradWeights,
        inputs: &[&PaddedHwc],
        out: &mut PaddedHwc,
        activation: Activation,
        scratch: &mut WinogradScratch,
    ) {
        self.winograd(weights, inputs, None, out, activation, scratch);
    }

    /// [`Kernels::conv5x5_winograd`] with a per-pixel map added to the
    /// pre-activation: `out = act(addend + bias + conv(concat(inputs)))`.
    /// A convolution whose other inputs are constant is this with the
    /// constant inputs' share computed once into `addend` (the network's
    /// prediction ahead: the tracker on the belief alone plus the empty
    /// frame's share). `addend` has `out`'s shape; its border is not read.
    ///
    /// # Panics
    /// On the mismatches [`Kernels::conv5x5_winograd`] rejects, or an
    /// `addend` of another shape than `out`.
    pub fn conv5x5_winograd_add(
        &self,
        weights: &WinogradWeights,
        inputs: &[&PaddedHwc],
        addend: &PaddedHwc,
        out: &mut PaddedHwc,
        activation: Activation,
        scratch: &mut WinogradScratch,
    ) {
        assert!(
            addend.same_shape(out),
            "conv5x5_winograd_add addend and output shapes differ"
        );
        self.winograd(weights, inputs, Some(addend), out, activation, scratch);
    }

    fn winograd(
        &self,
        weights: &WinogradWeights,
        inputs: &[&PaddedHwc],
        addend: Option<&PaddedHwc>,
        out: &mut PaddedHwc,
        activation: Activation,
        scratch: &mut WinogradScratch,
    ) {
        assert_eq!(
            out.channels(),
            weights.out_channels(),
            "conv5x5_winograd output buffer channels"
        );
        assert_eq!(
            inputs.len(),
            weights.segments().len(),
            "conv5x5_winograd needs one input buffer per weight segment"
        );
        for (input, seg) in inputs.iter().zip(weights.segments()) {
            assert_eq!(
                input.channels(),
                seg.channels,
                "conv5x5_winograd input channels"
            );
            assert_eq!(
                (input.height(), input.width()),
                (out.height(), out.width()),
                "conv5x5_winograd input and output grids differ"
            );
        }
        assert!(
            scratch.fits(weights, out.width()),
            "conv5x5_winograd scratch made for other weights or another width"
        );
        match self.path {
            KernelPath::Portable => {
                portable::conv5x5_winograd(weights, inputs, out, addend, activation, scratch)
            }
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => {
                // SAFETY: `Kernels::new` chooses the AVX2 path only on a CPU with AVX2 + FMA,
                // and the shapes of `weights`, `inputs`, `out` and `scratch` were checked
                // above.
                unsafe { avx2::conv5x5_winograd(weights, inputs, out, addend, activation, scratch) }
            }
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => {
                // SAFETY: `Kernels::new` chooses the AVX-512 path only on a CPU that has it,
                // and the shapes were checked above.
                unsafe {
                    avx512::conv5x5_winograd(weights, inputs, out, addend, activation, scratch)
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            KernelPath::Avx2 | KernelPath::Avx512 => {
                unreachable!("Kernels::new refuses x86 paths elsewhere")
            }
        }
    }
}

/// Pixels per strip for a row of `width` pixels: the candidate (each one a
/// compiled register-blocking width) that minimises the strips' cost,
/// modelled as `strips · (N + 2)` — computed pixels plus a fixed per-strip
/// cost (bias load, epilogue, pointer setup) of about two pixels.
pub(crate) fn strip_width(width: usize, candidates: &[usize]) -> usize {
    candidates
        .iter()
        .copied()
        .min_by_key(|&n| width.div_ceil(n) * (n + 2))
        .expect("at least one strip width")
}

/// Calls `$f::<V, R, N>($args)` — a kernel generic over its vector type
/// `V`, vectors per pixel `R` and strip width `N` — for the runtime strip
/// width `$n`, which must be one of the listed literals (what
/// [`strip_width`] picked from the same list).
#[cfg(target_arch = "x86_64")]
macro_rules! with_strip_width {
    ($n:expr, [$($c:literal),+], $f:ident::<$v:ty, $r:literal> $args:tt) => {
        match $n {
            $($c => $f::<$v, $r, $c> $args,)+
            _ => unreachable!("strip width not among the compiled ones"),
        }
    };
}
#[cfg(target_arch = "x86_64")]
pub(crate) use with_strip_width;

/// The constants of the vectorised `exp` every path's sigmoid uses (Cephes
/// `expf`): `exp(t) = 2^n · exp(r)`, `n = round(t · log2 e)`, `r = t − n·ln 2`
/// in two parts for precision, `exp(r) ≈ 1 + r + r²·P(r)`.
pub(crate) mod exp_consts {
    /// |t| is clamped to this: `exp(80)` = 5.5e34 is finite, σ(±80)
    /// equals 0 or 1 to far better than 1e-5, and the smallest output,
    /// σ(−80) = 1.8e−35, is still a normal float — no activation is ever
    /// subnormal, which would cost microcode assists on some CPUs and make
    /// the step's time depend on the scene.
    pub const CLAMP: f32 = 80.0;
    pub const LOG2E: f32 = std::f32::consts::LOG2_E;
    pub const LN2_HI: f32 = 0.693_359_4;
    pub const LN2_LO: f32 = -2.121_944_4e-4;
    pub const P0: f32 = 1.987_569_1e-4;
    pub const P1: f32 = 1.398_199_9e-3;
    pub const P2: f32 = 8.333_452e-3;
    pub const P3: f32 = 4.166_579_6e-2;
    pub const P4: f32 = 1.666_666_5e-1;
    /// Cephes gives 5.0000001201e-1, which rounds to exactly 0.5 in f32.
    pub const P5: f32 = 0.5;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_detection_is_consistent() {
        for p in KernelPath::ALL {
            assert_eq!(p.name().parse::<KernelPath>(), Ok(p));
        }
        assert!("sse9".parse::<KernelPath>().is_err());
        let available = KernelPath::available();
        assert!(available.contains(&KernelPath::Portable));
        assert_eq!(*available.last().unwrap(), KernelPath::detect());
        assert_eq!(Kernels::best().path(), KernelPath::detect());
        for p in KernelPath::ALL {
            assert_eq!(Kernels::new(p).is_ok(), p.is_available());
        }
    }

    #[test]
    fn strip_width_prefers_exact_fits() {
        let c = [1, 2, 3, 4, 6, 8, 12, 16, 20, 25];
        assert_eq!(strip_width(50, &c), 25);
        assert_eq!(strip_width(1, &c), 1);
        assert_eq!(strip_width(7, &c), 8);
        assert_eq!(strip_width(64, &c), 16);
    }
}
