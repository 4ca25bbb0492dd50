//! Weight-gradient kernels: the correlation of a layer's output gradient
//! with its input, summed over every pixel, for a `kh × kw` kernel,
//!
//! ```text
//! acc[ky][kx][ic][oc] += Σ_{y,x} grad[y, x][oc] · input[y + ky − kh/2, x + kx − kw/2][ic]
//! ```
//!
//! in the packed `[ky][kx][ic][oc]` order of
//! [`crate::kernels::ConvWeights`] (for a fixed `ky`, `j = kx·C + ic`
//! indexes a contiguous run of the input around a pixel in a
//! [`PaddedHwc`]).
//!
//! Two forms, by the number of output channels:
//! * **per output channel** (16: the tracker's Winograd products, 8: the
//!   encoder): the gradient of a pixel is a vector over `oc`, multiplied by
//!   broadcast input values; blocks of taps stay in registers while the
//!   pixels stream past.
//! * **single output** (the decoder): the scalar gradient is broadcast and
//!   multiplies input vectors along `j`.
//!
//! The kernels are not in [`crate::kernels`] because nothing but
//! training needs them; they use its buffers and its [`Kernels`] token for
//! dispatch.

mod portable;
#[cfg(target_arch = "x86_64")]
mod x86;

use crate::kernels::{KernelPath, Kernels, PaddedHwc};

/// Rows and columns of a (not necessarily square) odd kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct KernelShape {
    pub(crate) rows: usize,
    pub(crate) cols: usize,
}

impl KernelShape {
    pub(crate) fn square(k: usize) -> Self {
        Self { rows: k, cols: k }
    }
}

/// A grid of pixels in a flat channels-last buffer: channel `c` of pixel
/// `(y, x)` is at `data[origin + y·row_stride + x·channels + c]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PixelGrid<'a> {
    data: &'a [f32],
    origin: usize,
    row_stride: usize,
    channels: usize,
    height: usize,
    width: usize,
}

impl<'a> PixelGrid<'a> {
    /// The interior of a padded buffer.
    pub(crate) fn of(buffer: &'a PaddedHwc) -> Self {
        Self {
            data: buffer.as_slice(),
            origin: buffer.offset(0, 0),
            row_stride: buffer.row_stride(),
            channels: buffer.channels(),
            height: buffer.height(),
            width: buffer.width(),
        }
    }

    /// A grid in any flat buffer: `height × width` pixels of `channels`
    /// floats, pixel `(y, x)` at `origin + y·row_stride + x·channels`.
    pub(crate) fn new(
        data: &'a [f32],
        origin: usize,
        row_stride: usize,
        channels: usize,
        height: usize,
        width: usize,
    ) -> Self {
        Self {
            data,
            origin,
            row_stride,
            channels,
            height,
            width,
        }
    }

    /// Index of channel 0 of pixel `(y, x)`.
    #[inline]
    fn pixel(&self, y: usize, x: usize) -> usize {
        self.origin + y * self.row_stride + x * self.channels
    }

    /// Index of channel 0 of the tap `(ky, kx = 0)` of a kernel of `shape`
    /// centred on pixel `(y, 0)`, i.e. of pixel `(y + ky − kh/2, −kw/2)`.
    #[inline]
    fn tap_row_start(&self, y: usize, ky: usize, shape: KernelShape) -> usize {
        self.origin - (shape.rows / 2) * self.row_stride - (shape.cols / 2) * self.channels
            + (y + ky) * self.row_stride
    }

    /// Every tap of a kernel of `shape` centred on any pixel of the grid
    /// lies inside `data` (what makes the SIMD kernels' unchecked loads sound).
    fn assert_taps_inside(&self, shape: KernelShape) {
        let (ry, rx) = (shape.rows / 2, shape.cols / 2);
        assert!(
            self.origin >= ry * self.row_stride + rx * self.channels,
            "kernel taps reach before the buffer"
        );
        let last = self.origin
            + (self.height - 1 + ry) * self.row_stride
            + (self.width - 1 + rx) * self.channels
            + self.channels;
        assert!(last <= self.data.len(), "kernel taps reach past the buffer");
        assert!(
            self.width * self.channels <= self.row_stride,
            "rows overlap"
        );
    }
}

/// `acc[((ky·kw + kx)·C + ic)·OC + oc] += Σ_{y,x} grad[y,x][oc] · input[y+ky−kh/2, x+kx−kw/2][ic]`
/// for `OC = grad`'s channels ∈ {1, 8, 16} and `C = input`'s channels.
///
/// # Panics
/// If the grids differ in size, `acc` has the wrong length, the output
/// channels are not 1, 8 or 16, or a tap would fall outside a buffer.
pub(crate) fn weight_gradient(
    kernels: &Kernels,
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    assert_eq!(
        (grad.height, grad.width),
        (input.height, input.width),
        "gradient and input grids differ"
    );
    assert_eq!(
        acc.len(),
        shape.rows * shape.cols * input.channels * grad.channels,
        "weight-gradient accumulator length"
    );
    assert!(
        shape.rows % 2 == 1 && shape.cols % 2 == 1,
        "odd kernels only"
    );
    input.assert_taps_inside(shape);
    grad.assert_taps_inside(KernelShape::square(1));
    match (kernels.path(), grad.channels) {
        (KernelPath::Portable, 16) => portable::by_output_channel::<16>(grad, input, shape, acc),
        (KernelPath::Portable, 8) => portable::by_output_channel::<8>(grad, input, shape, acc),
        (KernelPath::Portable, 1) => portable::single_output(grad, input, shape, acc),
        #[cfg(target_arch = "x86_64")]
        (KernelPath::Avx512, 16) => {
            // SAFETY: `Kernels` holds the AVX-512 path only on a CPU that has it
            // (`Kernels::new` detects it), and the taps of `grad` and `input` were checked
            // inside their buffers above.
            unsafe { x86::by_output_channel_16_avx512(grad, input, shape, acc) }
        }
        #[cfg(target_arch = "x86_64")]
        (KernelPath::Avx512, 1) => {
            // SAFETY: `Kernels` holds the AVX-512 path only on a CPU that has it, and the taps
            // were checked above.
            unsafe { x86::single_output_avx512(grad, input, shape, acc) }
        }
        #[cfg(target_arch = "x86_64")]
        (KernelPath::Avx2, 16) => {
            // SAFETY: `Kernels` holds the AVX2 path only on a CPU with AVX2 + FMA, and the taps
            // were checked above.
            unsafe { x86::by_output_channel_16_avx2(grad, input, shape, acc) }
        }
        #[cfg(target_arch = "x86_64")]
        (KernelPath::Avx2 | KernelPath::Avx512, 8) => {
            // SAFETY: both paths imply AVX2 + FMA (AVX-512 is only chosen on a CPU that also
            // has them), which this 8-channel kernel needs, and the taps were checked above.
            unsafe { x86::by_output_channel_8_avx2(grad, input, shape, acc) }
        }
        #[cfg(target_arch = "x86_64")]
        (KernelPath::Avx2, 1) => {
            // SAFETY: `Kernels` holds the AVX2 path only on a CPU with AVX2 + FMA, and the taps
            // were checked above.
            unsafe { x86::single_output_avx2(grad, input, shape, acc) }
        }
        (_, oc) => panic!("weight gradients need 1, 8 or 16 output channels, got {oc}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backward::reference::conv2d_same_backward;
    use ndarray::{Array1, Array3, Array4};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn random(shape: (usize, usize, usize), rng: &mut Pcg64Mcg) -> Array3<f32> {
        Array3::from_shape_fn(shape, |_| rng.random_range(-1.0..1.0))
    }

    /// The reference's weight gradient (PyTorch layout) in the packed order.
    /// `conv2d_same_backward` takes square kernels only, so a `kh × 1`
    /// kernel is computed as the middle column of a `kh × kh` one.
    fn reference_packed(input: &Array3<f32>, grad: &Array3<f32>, shape: KernelShape) -> Vec<f32> {
        let (c, oc) = (input.dim().0, grad.dim().0);
        let k = shape.rows.max(shape.cols);
        let weight = Array4::<f32>::zeros((oc, c, k, k));
        let mut dw = Array4::<f32>::zeros((oc, c, k, k));
        let mut db = Array1::<f32>::zeros(oc);
        conv2d_same_backward(
            input.view(),
            weight.view(),
            grad.view(),
            dw.view_mut(),
            db.view_mut(),
            None,
        );
        let (oy, ox) = ((k - shape.rows) / 2, (k - shape.cols) / 2);
        let mut packed = vec![0.0; shape.rows * shape.cols * c * oc];
        for ky in 0..shape.rows {
            for kx in 0..shape.cols {
                for i in 0..c {
                    for o in 0..oc {
                        packed[((ky * shape.cols + kx) * c + i) * oc + o] =
                            dw[[o, i, ky + oy, kx + ox]];
                    }
                }
            }
        }
        packed
    }

    #[test]
    fn every_path_matches_the_reference_weight_gradient() {
        let mut rng = Pcg64Mcg::seed_from_u64(4);
        // (output channels, input channels, kernel rows, columns): the
        // tracker's Winograd products, the encoder, the decoder, and shapes
        // the SIMD blocks do not divide (the portable fallback).
        let shapes = [
            (16, 24, 5, 1),
            (8, 2, 7, 7),
            (1, 16, 7, 7),
            (16, 3, 3, 3),
            (8, 3, 1, 3),
            (1, 3, 5, 5),
        ];
        for (h, w) in [(1, 1), (5, 7), (13, 29), (50, 50)] {
            for &(oc, c, kh, kw) in &shapes {
                let shape = KernelShape { rows: kh, cols: kw };
                let input = random((c, h, w), &mut rng);
                let grad = random((oc, h, w), &mut rng);
                let expected = reference_packed(&input, &grad, shape);
                let (ib, gb) = (
                    PaddedHwc::from_chw(input.view()),
                    PaddedHwc::from_chw(grad.view()),
                );
                let scale = expected.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1.0);
                for path in KernelPath::available() {
                    let kernels = Kernels::new(path).unwrap();
                    // Start from a non-zero accumulator: the kernels add.
                    let mut acc: Vec<f32> = (0..expected.len()).map(|i| i as f32 * 1e-3).collect();
                    weight_gradient(
                        &kernels,
                        &PixelGrid::of(&gb),
                        &PixelGrid::of(&ib),
                        shape,
                        &mut acc,
                    );
                    // Sums of up to 2500 products of values in ±1, in
                    // another order than the reference: a few ε_f32 of the
                    // largest sum (measured ≤ 1.1e-6 of it; the bound leaves 10×).
                    for (i, (a, e)) in acc.iter().zip(&expected).enumerate() {
                        let e = e + i as f32 * 1e-3;
                        assert!(
                            (a - e).abs() <= 1e-5 * scale,
                            "{path} {h}x{w} oc {oc} c {c} k {kh}x{kw} index {i}: {a} vs {e}"
                        );
                    }
                }
            }
        }
    }
}
