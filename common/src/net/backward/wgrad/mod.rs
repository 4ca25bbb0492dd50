//! Weight-gradient kernels: the correlation of a layer's output gradient
//! with its input, summed over every pixel,
//!
//! ```text
//! acc[ky][kx][ic][oc] += Σ_{y,x} grad[y, x][oc] · input[y + ky − k/2, x + kx − k/2][ic]
//! ```
//!
//! in the packed `[ky][kx][ic][oc]` order of
//! [`crate::net::kernels::ConvWeights`] (for a fixed `ky`, `j = kx·C + ic`
//! indexes a contiguous run of the input around a pixel in a
//! [`PaddedHwc`]). This is the biggest part of a training step: the
//! tracker's 24·16·25 taps over every pixel, as much arithmetic as its
//! forward convolution.
//!
//! Two forms, by the number of output channels:
//! * **per output channel** (16: tracker, 8: encoder): the gradient of a
//!   pixel is a vector over `oc`, multiplied by broadcast input values;
//!   blocks of taps stay in registers while the pixels stream past.
//! * **single output** (the decoder): the scalar gradient is broadcast and
//!   multiplies input vectors along `j`.
//!
//! The kernels are not in [`crate::net::kernels`] because nothing but
//! training needs them; they use its buffers and its [`Kernels`] token for
//! dispatch.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod portable;

use crate::net::kernels::{KernelPath, Kernels, PaddedHwc};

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

    /// Index of channel 0 of pixel `(y, x)`.
    #[inline]
    fn pixel(&self, y: usize, x: usize) -> usize {
        self.origin + y * self.row_stride + x * self.channels
    }

    /// Index of channel 0 of the tap `(ky, kx = 0)` of a `k × k` kernel
    /// centred on pixel `(y, 0)`, i.e. of pixel `(y + ky − k/2, −k/2)`.
    #[inline]
    fn tap_row_start(&self, y: usize, ky: usize, k: usize) -> usize {
        let r = k / 2;
        self.origin - r * (self.row_stride + self.channels) + (y + ky) * self.row_stride
    }

    /// Every tap of a `k × k` kernel centred on any pixel of the grid lies
    /// inside `data` (what makes the SIMD kernels' unchecked loads sound).
    fn assert_taps_inside(&self, k: usize) {
        let r = k / 2;
        assert!(
            self.origin >= r * (self.row_stride + self.channels),
            "kernel taps reach before the buffer"
        );
        let last = self.origin
            + (self.height - 1 + r) * self.row_stride
            + (self.width - 1 + r) * self.channels
            + self.channels;
        assert!(last <= self.data.len(), "kernel taps reach past the buffer");
        assert!(
            self.width * self.channels <= self.row_stride,
            "rows overlap"
        );
    }
}

/// `acc[((ky·k + kx)·C + ic)·OC + oc] += Σ_{y,x} grad[y,x][oc] · input[y+ky−k/2, x+kx−k/2][ic]`
/// for `OC = grad`'s channels ∈ {1, 8, 16} and `C = input`'s channels.
///
/// # Panics
/// If the grids differ in size, `acc` has the wrong length, the output
/// channels are not 1, 8 or 16, or a tap would fall outside a buffer.
pub(crate) fn weight_gradient(
    kernels: &Kernels,
    grad: &PixelGrid,
    input: &PixelGrid,
    k: usize,
    acc: &mut [f32],
) {
    assert_eq!(
        (grad.height, grad.width),
        (input.height, input.width),
        "gradient and input grids differ"
    );
    assert_eq!(
        acc.len(),
        k * k * input.channels * grad.channels,
        "weight-gradient accumulator length"
    );
    assert!(k % 2 == 1, "odd kernels only");
    input.assert_taps_inside(k);
    grad.assert_taps_inside(1);
    match (kernels.path(), grad.channels) {
        (KernelPath::Portable, 16) => portable::by_output_channel::<16>(grad, input, k, acc),
        (KernelPath::Portable, 8) => portable::by_output_channel::<8>(grad, input, k, acc),
        (KernelPath::Portable, 1) => portable::single_output(grad, input, k, acc),
        // SAFETY (all arms below): `Kernels` exists only for paths the CPU
        // supports (AVX-512 implies AVX2 + FMA), and the taps were checked.
        #[cfg(target_arch = "x86_64")]
        (KernelPath::Avx512, 16) => unsafe { avx512::by_output_channel_16(grad, input, k, acc) },
        #[cfg(target_arch = "x86_64")]
        (KernelPath::Avx512, 1) => unsafe { avx512::single_output(grad, input, k, acc) },
        #[cfg(target_arch = "x86_64")]
        (KernelPath::Avx2, 16) => unsafe { avx2::by_output_channel_16(grad, input, k, acc) },
        #[cfg(target_arch = "x86_64")]
        (KernelPath::Avx2 | KernelPath::Avx512, 8) => unsafe {
            avx2::by_output_channel_8(grad, input, k, acc)
        },
        #[cfg(target_arch = "x86_64")]
        (KernelPath::Avx2, 1) => unsafe { avx2::single_output(grad, input, k, acc) },
        (_, oc) => panic!("weight gradients need 1, 8 or 16 output channels, got {oc}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::backward::reference::conv2d_same_backward;
    use ndarray::{Array1, Array3, Array4};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn random(shape: (usize, usize, usize), rng: &mut Pcg64Mcg) -> Array3<f32> {
        Array3::from_shape_fn(shape, |_| rng.random_range(-1.0..1.0))
    }

    /// The reference's weight gradient (PyTorch layout) in the packed order.
    fn reference_packed(input: &Array3<f32>, grad: &Array3<f32>, k: usize) -> Vec<f32> {
        let (c, oc) = (input.dim().0, grad.dim().0);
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
        let mut packed = vec![0.0; k * k * c * oc];
        for ((o, i, ky, kx), &v) in dw.indexed_iter() {
            packed[((ky * k + kx) * c + i) * oc + o] = v;
        }
        packed
    }

    #[test]
    fn every_path_matches_the_reference_weight_gradient() {
        let mut rng = Pcg64Mcg::seed_from_u64(4);
        // (output channels, input channels, kernel): tracker segments,
        // encoder, decoder, and a shape the SIMD blocks do not divide.
        let shapes = [
            (16, 8, 5),
            (16, 16, 5),
            (8, 2, 7),
            (1, 16, 7),
            (16, 3, 3),
            (1, 3, 5),
        ];
        for (h, w) in [(1, 1), (5, 7), (13, 29), (50, 50)] {
            for &(oc, c, k) in &shapes {
                let input = random((c, h, w), &mut rng);
                let grad = random((oc, h, w), &mut rng);
                let expected = reference_packed(&input, &grad, k);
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
                        k,
                        &mut acc,
                    );
                    for (i, (a, e)) in acc.iter().zip(&expected).enumerate() {
                        let e = e + i as f32 * 1e-3;
                        assert!(
                            (a - e).abs() <= 1e-5 * scale * (1.0 + ((h * w) as f32).sqrt()),
                            "{path} {h}x{w} oc {oc} c {c} k {k} index {i}: {a} vs {e}"
                        );
                    }
                }
            }
        }
    }
}
