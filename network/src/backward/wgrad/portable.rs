//! The weight-gradient kernels in plain Rust: the fallback on any CPU and
//! the definition the SIMD paths are tested against. The innermost loops
//! run over a compile-time number of output channels (or a contiguous run of
//! taps), which LLVM vectorises for the compilation target.

use super::{KernelShape, PixelGrid};

/// Per-output-channel form, see [`super::weight_gradient`]: `OC` output
/// channels per gradient pixel.
pub(super) fn by_output_channel<const OC: usize>(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    let c = input.channels;
    let row = shape.cols * c;
    for ky in 0..shape.rows {
        let acc_row = &mut acc[ky * row * OC..(ky + 1) * row * OC];
        for y in 0..grad.height {
            let g_row = grad.pixel(y, 0);
            let in_row = input.tap_row_start(y, ky, shape);
            for x in 0..grad.width {
                let g: &[f32; OC] = grad.data[g_row + x * OC..][..OC]
                    .try_into()
                    .expect("OC floats");
                let taps = &input.data[in_row + x * c..][..row];
                for (a, &v) in acc_row.chunks_exact_mut(OC).zip(taps) {
                    for o in 0..OC {
                        a[o] += v * g[o];
                    }
                }
            }
        }
    }
}

/// Single-output-channel form, see [`super::weight_gradient`].
pub(super) fn single_output(
    grad: &PixelGrid,
    input: &PixelGrid,
    shape: KernelShape,
    acc: &mut [f32],
) {
    let row = shape.cols * input.channels;
    for ky in 0..shape.rows {
        let acc_row = &mut acc[ky * row..(ky + 1) * row];
        for y in 0..grad.height {
            let g_row = grad.pixel(y, 0);
            let in_row = input.tap_row_start(y, ky, shape);
            for x in 0..grad.width {
                let g = grad.data[g_row + x];
                let taps = &input.data[in_row + x * input.channels..][..row];
                for (a, &v) in acc_row.iter_mut().zip(taps) {
                    *a += g * v;
                }
            }
        }
    }
}
