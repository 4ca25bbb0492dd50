//! Convolution weights repacked into the kernels' layout.

use ndarray::{ArrayView1, ArrayView4};

use super::buffer::{AlignedVec, MAX_KERNEL};

/// Floats per cache line; every segment of packed weights starts on one.
const LINE_FLOATS: usize = 16;

/// One input of a convolution whose inputs are several buffers with their
/// channels concatenated (the tracker reads `concat[e, b_{t−1}]` as two).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    /// Channels of this input.
    pub channels: usize,
    /// First input channel of this input within the PyTorch weight tensor.
    pub first_channel: usize,
    /// Index of this segment's first float in the packed weights.
    offset: usize,
}

impl Segment {
    /// The segments for inputs of `channels[i]` channels whose packed
    /// weights take `floats_per_channel` floats per input channel, each
    /// starting on a cache line; and the total packed length.
    pub(crate) fn layout(channels: &[usize], floats_per_channel: usize) -> (Vec<Segment>, usize) {
        let mut layout = Vec::with_capacity(channels.len());
        let (mut offset, mut first_channel) = (0, 0);
        for &c in channels {
            layout.push(Segment {
                channels: c,
                first_channel,
                offset,
            });
            first_channel += c;
            offset += (c * floats_per_channel).next_multiple_of(LINE_FLOATS);
        }
        (layout, offset)
    }

    /// Index of this segment's first float in the packed weights.
    #[inline]
    pub(crate) fn offset(&self) -> usize {
        self.offset
    }
}

/// The weights and bias of one `k × k` convolution, repacked from PyTorch's
/// `[out, in, k, k]` into the layout the kernels stream through.
///
/// Layout: for each input segment `s` (its own block, cache-line aligned),
/// `[ky][kx][ic][oc]` with `ic` running over that segment's channels only.
/// For a fixed `ky` the `(kx, ic)` pairs then form one flat index
/// `j = kx · C + ic`, and the input value a tap multiplies is at `j` floats
/// past the strip's row pointer in a [`super::PaddedHwc`] — so the kernels'
/// inner loop is one weight-vector load and one broadcast per step, both at
/// pointer increments.
#[derive(Debug, Clone)]
pub struct ConvWeights {
    kernel: usize,
    out_channels: usize,
    in_channels: usize,
    segments: Vec<Segment>,
    packed: AlignedVec,
    /// `out_channels` biases, zero-padded to a whole vector of 16.
    bias: AlignedVec,
}

impl ConvWeights {
    /// Repacks `weight` (`[out, in, k, k]`, any strides — a flipped or
    /// transposed view works) and `bias` (`[out]`, or zeros if `None`), for
    /// inputs arriving as separate buffers with `segments[i]` channels each
    /// (in weight order; their sum must be `in`).
    ///
    /// # Panics
    /// If `k` is even or larger than [`MAX_KERNEL`], the kernel is not
    /// square, `segments` does not add up to the input channels, or the bias
    /// length differs from the output channels.
    pub fn new(weight: ArrayView4<f32>, bias: Option<ArrayView1<f32>>, segments: &[usize]) -> Self {
        let (out_channels, in_channels, kh, kw) = weight.dim();
        assert!(
            kh == kw && kh % 2 == 1 && kh <= MAX_KERNEL,
            "kernels must be square, odd and at most {MAX_KERNEL} wide, got {kh}x{kw}"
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
        let (layout, offset) = Segment::layout(segments, kh * kh * out_channels);
        let mut out = Self {
            kernel: kh,
            out_channels,
            in_channels,
            segments: layout,
            packed: AlignedVec::zeros(offset),
            bias: AlignedVec::zeros(out_channels.next_multiple_of(LINE_FLOATS)),
        };
        out.repack(weight, bias);
        out
    }

    /// Overwrites the weights with new values of the same shape, without
    /// allocating (the filter swaps weight snapshots between steps).
    ///
    /// # Panics
    /// If the shapes differ from the ones this was built with.
    pub fn repack(&mut self, weight: ArrayView4<f32>, bias: Option<ArrayView1<f32>>) {
        assert_eq!(
            weight.dim(),
            (
                self.out_channels,
                self.in_channels,
                self.kernel,
                self.kernel
            ),
            "repack with a weight of a different shape"
        );
        let (k, oc) = (self.kernel, self.out_channels);
        let packed = self.packed.as_mut_slice();
        for seg in &self.segments {
            let c = seg.channels;
            for ky in 0..k {
                for kx in 0..k {
                    for ic in 0..c {
                        let dst = seg.offset() + ((ky * k + kx) * c + ic) * oc;
                        for o in 0..oc {
                            packed[dst + o] = weight[[o, seg.first_channel + ic, ky, kx]];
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

    /// Side of the square kernel.
    #[inline]
    pub fn kernel(&self) -> usize {
        self.kernel
    }

    #[inline]
    pub fn out_channels(&self) -> usize {
        self.out_channels
    }

    #[inline]
    pub fn in_channels(&self) -> usize {
        self.in_channels
    }

    /// The input segments, in weight order.
    #[inline]
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// Packed `[ky][kx][ic][oc]` weights of one segment, cache-line aligned.
    #[inline]
    pub fn segment_weights(&self, segment: &Segment) -> &[f32] {
        let len = self.kernel * self.kernel * segment.channels * self.out_channels;
        &self.packed.as_slice()[segment.offset()..segment.offset() + len]
    }

    /// The biases, zero-padded to a multiple of 16 (so a vector load of the
    /// last block never reads past the end), cache-line aligned.
    #[inline]
    pub fn padded_bias(&self) -> &[f32] {
        self.bias.as_slice()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array1, Array4};

    #[test]
    fn packing_follows_the_documented_layout() {
        let w = Array4::from_shape_fn((4, 3, 5, 5), |(o, i, ky, kx)| {
            (1000 * o + 100 * i + 10 * ky + kx) as f32
        });
        let b = Array1::from_vec(vec![1.0, 2.0, 3.0, 4.0]);
        let cw = ConvWeights::new(w.view(), Some(b.view()), &[1, 2]);
        let [s0, s1] = cw.segments() else {
            panic!("two segments")
        };
        assert_eq!((s0.channels, s0.first_channel), (1, 0));
        assert_eq!((s1.channels, s1.first_channel), (2, 1));
        let p1 = cw.segment_weights(s1);
        assert_eq!(p1.as_ptr() as usize % 64, 0);
        // ky = 2, kx = 3, ic = 1 (weight channel 2), oc = 3.
        assert_eq!(p1[((2 * 5 + 3) * 2 + 1) * 4 + 3], 3223.0);
        assert_eq!(&cw.padded_bias()[..5], &[1.0, 2.0, 3.0, 4.0, 0.0]);
        let mut again = cw.clone();
        again.repack(w.view(), None);
        assert!(again.padded_bias().iter().all(|&v| v == 0.0));
    }
}
