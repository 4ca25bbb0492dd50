//! Cache-line-aligned storage and the padded channels-last activation buffer
//! every kernel reads and writes.

use ndarray::{Array3, ArrayView3, ArrayViewMut3};

/// Width of the zero border around every activation buffer, in pixels. Three
/// covers the widest kernel of the network (7×7), so a kernel never tests
/// whether a tap falls outside the grid.
pub const PAD: usize = 3;

/// Widest kernel a [`PaddedHwc`] border supports (`2 · PAD + 1`).
pub const MAX_KERNEL: usize = 2 * PAD + 1;

/// Zeroed pixels after the last padded row. A register-blocked kernel
/// computes whole strips of output pixels and stores only the ones inside the
/// grid; the strip's surplus pixels read past the end of their row — into
/// the next row, or at the bottom into this slack — so the slack must cover
/// the widest strip any kernel uses (plus nothing else: the rows below the
/// grid are already the border).
pub const SLACK_PIXELS: usize = 32;

/// Floats per 64-byte cache line: buffers start on a line so that a 16-float
/// vector at any pixel of a 16-channel buffer never straddles two lines.
const LINE_FLOATS: usize = 16;

/// A zero-initialised `f32` buffer whose first element is 64-byte aligned.
///
/// `Vec<f32>` only guarantees 4-byte alignment; over-allocating one cache
/// line and starting at the first aligned element avoids a custom allocator.
#[derive(Debug)]
pub(crate) struct AlignedVec {
    storage: Vec<f32>,
    start: usize,
    len: usize,
}

impl AlignedVec {
    pub(crate) fn zeros(len: usize) -> Self {
        let storage = vec![0.0f32; len + LINE_FLOATS];
        let misalignment = (storage.as_ptr() as usize / std::mem::size_of::<f32>()) % LINE_FLOATS;
        let start = (LINE_FLOATS - misalignment) % LINE_FLOATS;
        Self {
            storage,
            start,
            len,
        }
    }

    #[inline]
    pub(crate) fn as_slice(&self) -> &[f32] {
        &self.storage[self.start..self.start + self.len]
    }

    #[inline]
    pub(crate) fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.storage[self.start..self.start + self.len]
    }
}

impl Clone for AlignedVec {
    /// A fresh allocation may have a different misalignment, so the start
    /// offset is recomputed rather than copied.
    fn clone(&self) -> Self {
        let mut out = Self::zeros(self.len);
        out.as_mut_slice().copy_from_slice(self.as_slice());
        out
    }
}

/// An activation tensor of `height × width × channels` stored channels-last
/// (HWC: the channels of one pixel are contiguous) inside a zero border of
/// [`PAD`] pixels on every side, followed by [`SLACK_PIXELS`] zero pixels.
///
/// Why this layout: a convolution then computes one output pixel's channels
/// as one vector (16 channels = one AVX-512 register), each input value is a
/// broadcast from a fixed offset, and the border makes every tap of every
/// output pixel readable without bounds checks. Padded pixel `(py, px)`
/// (`0 ≤ py < height + 2·PAD`) starts at `(py · (width + 2·PAD) + px) ·
/// channels`; interior pixel `(y, x)` is padded pixel `(y + PAD, x + PAD)`.
///
/// The border must stay zero: kernels only ever write interior pixels, and
/// code using [`PaddedHwc::as_mut_slice`] must do the same.
#[derive(Debug, Clone)]
pub struct PaddedHwc {
    height: usize,
    width: usize,
    channels: usize,
    data: AlignedVec,
}

impl PaddedHwc {
    /// An all-zero buffer.
    ///
    /// # Panics
    /// If `channels` is zero.
    pub fn zeros(height: usize, width: usize, channels: usize) -> Self {
        assert!(channels > 0, "a PaddedHwc needs at least one channel");
        let len = ((height + 2 * PAD) * (width + 2 * PAD) + SLACK_PIXELS) * channels;
        Self {
            height,
            width,
            channels,
            data: AlignedVec::zeros(len),
        }
    }

    /// A buffer holding a `[channels, height, width]` tensor.
    pub fn from_chw(chw: ArrayView3<f32>) -> Self {
        let (c, h, w) = chw.dim();
        let mut out = Self::zeros(h, w, c);
        out.fill_from_chw(chw);
        out
    }

    #[inline]
    pub fn height(&self) -> usize {
        self.height
    }

    #[inline]
    pub fn width(&self) -> usize {
        self.width
    }

    #[inline]
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// `(height, width, channels)`.
    #[inline]
    pub fn dim(&self) -> (usize, usize, usize) {
        (self.height, self.width, self.channels)
    }

    /// Pixels per padded row, `width + 2·PAD`.
    #[inline]
    pub fn padded_width(&self) -> usize {
        self.width + 2 * PAD
    }

    /// Floats between vertically adjacent pixels.
    #[inline]
    pub fn row_stride(&self) -> usize {
        self.padded_width() * self.channels
    }

    /// Index into [`PaddedHwc::as_slice`] of channel 0 of *padded* pixel `(py, px)`.
    #[inline]
    pub fn padded_offset(&self, py: usize, px: usize) -> usize {
        (py * self.padded_width() + px) * self.channels
    }

    /// Index into [`PaddedHwc::as_slice`] of channel 0 of interior pixel `(y, x)`.
    #[inline]
    pub fn offset(&self, y: usize, x: usize) -> usize {
        self.padded_offset(y + PAD, x + PAD)
    }

    /// The whole storage: border, interior and slack, 64-byte aligned.
    #[inline]
    pub fn as_slice(&self) -> &[f32] {
        self.data.as_slice()
    }

    /// The whole storage, mutable. Keep the border and the slack zero.
    #[inline]
    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        self.data.as_mut_slice()
    }

    /// The channels of interior pixel `(y, x)`.
    #[inline]
    pub fn pixel(&self, y: usize, x: usize) -> &[f32] {
        let o = self.offset(y, x);
        &self.as_slice()[o..o + self.channels]
    }

    /// The channels of interior pixel `(y, x)`, mutable.
    #[inline]
    pub fn pixel_mut(&mut self, y: usize, x: usize) -> &mut [f32] {
        let o = self.offset(y, x);
        let c = self.channels;
        &mut self.as_mut_slice()[o..o + c]
    }

    /// True if `other` has the same height, width and channels.
    #[inline]
    pub fn same_shape(&self, other: &PaddedHwc) -> bool {
        self.dim() == other.dim()
    }

    /// Copies `other` into `self` without allocating.
    ///
    /// # Panics
    /// If the shapes differ.
    pub fn copy_from(&mut self, other: &PaddedHwc) {
        assert!(
            self.same_shape(other),
            "copy between PaddedHwc buffers of different shapes"
        );
        self.as_mut_slice().copy_from_slice(other.as_slice());
    }

    /// Sets every value (interior included) to zero.
    pub fn clear(&mut self) {
        self.as_mut_slice().fill(0.0);
    }

    /// Overwrites the interior with a `[channels, height, width]` tensor,
    /// without allocating.
    ///
    /// # Panics
    /// If the tensor's shape differs from this buffer's.
    pub fn fill_from_chw(&mut self, chw: ArrayView3<f32>) {
        let (c, h, w) = chw.dim();
        assert_eq!(
            (h, w, c),
            self.dim(),
            "CHW tensor shape differs from the PaddedHwc buffer"
        );
        let stride = self.row_stride();
        let base = self.offset(0, 0);
        let data = self.as_mut_slice();
        match chw.as_slice() {
            // The common case (observations, ndarray-owned tensors): walk
            // each channel plane row by row, no index arithmetic per element.
            Some(src) => {
                for (ch, plane) in src.chunks_exact(h * w).enumerate() {
                    for (y, src_row) in plane.chunks_exact(w).enumerate() {
                        let dst_row = &mut data[base + y * stride..][..w * c];
                        for (dst, &v) in dst_row.chunks_exact_mut(c).zip(src_row) {
                            dst[ch] = v;
                        }
                    }
                }
            }
            None => {
                for ((ch, y, x), &v) in chw.indexed_iter() {
                    data[base + y * stride + x * c + ch] = v;
                }
            }
        }
    }

    /// Writes the interior into a `[channels, height, width]` tensor.
    ///
    /// # Panics
    /// If the tensor's shape differs from this buffer's.
    pub fn write_chw(&self, mut chw: ArrayViewMut3<f32>) {
        let (c, h, w) = chw.dim();
        assert_eq!(
            (h, w, c),
            self.dim(),
            "CHW tensor shape differs from the PaddedHwc buffer"
        );
        for ((ch, y, x), v) in chw.indexed_iter_mut() {
            *v = self.pixel(y, x)[ch];
        }
    }

    /// The interior as a new `[channels, height, width]` tensor.
    pub fn to_chw(&self) -> Array3<f32> {
        let mut out = Array3::zeros((self.channels, self.height, self.width));
        self.write_chw(out.view_mut());
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aligned_vec_starts_on_a_cache_line_and_survives_clone() {
        for len in [1, 17, 1000] {
            let a = AlignedVec::zeros(len);
            assert_eq!(a.as_slice().as_ptr() as usize % 64, 0);
            assert_eq!(a.as_slice().len(), len);
            let b = a.clone();
            assert_eq!(b.as_slice().as_ptr() as usize % 64, 0);
        }
    }

    #[test]
    fn chw_round_trips_and_the_border_stays_zero() {
        let chw = Array3::from_shape_fn((3, 4, 5), |(c, y, x)| (100 * c + 10 * y + x) as f32 + 1.0);
        let buf = PaddedHwc::from_chw(chw.view());
        assert_eq!(buf.to_chw(), chw);
        assert_eq!(buf.pixel(2, 3), &[24.0, 124.0, 224.0]);
        let interior: f32 = chw.sum();
        let total: f32 = buf.as_slice().iter().sum();
        assert_eq!(total, interior, "only the interior is non-zero");
        // A non-contiguous view takes the general path.
        let transposed = chw.view().reversed_axes();
        let mut t = PaddedHwc::zeros(4, 3, 5);
        t.fill_from_chw(transposed);
        assert_eq!(t.to_chw(), transposed);
    }

    #[test]
    fn offsets_follow_the_documented_layout() {
        let buf = PaddedHwc::zeros(2, 3, 4);
        assert_eq!(buf.padded_width(), 9);
        assert_eq!(buf.row_stride(), 36);
        assert_eq!(buf.offset(0, 0), (3 * 9 + 3) * 4);
        assert_eq!(buf.offset(1, 2), (4 * 9 + 5) * 4);
        assert_eq!(buf.as_slice().len(), (8 * 9 + SLACK_PIXELS) * 4);
    }
}
