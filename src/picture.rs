//! What every picture the tools write shares: the font text is drawn with,
//! PNG encoding, and atomic writing.
//!
//! Text goes through plotters' `ab_glyph` backend with Noto Sans Regular
//! embedded in the binary (crate `ttf-noto-sans`), so pictures render the
//! same on a headless machine without any system font.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use image::ImageEncoder;
use image::codecs::png::PngEncoder;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use runtime::atomic_file::write_atomically;
use thiserror::Error;

/// The font family name every picture uses for its text.
pub const FONT: &str = "sans-serif";

/// Why a picture cannot be made or written.
#[derive(Debug, Error)]
pub enum PictureError {
    /// The embedded font does not parse (a broken build).
    #[error("Unable to draw text since the embedded font does not parse")]
    Font,
    /// Drawing failed.
    #[error("Unable to draw the picture since {0}")]
    Draw(String),
    /// PNG encoding failed.
    #[error("Unable to encode the PNG since {0}")]
    Png(#[from] image::ImageError),
    /// GIF encoding failed.
    #[error("Unable to encode the GIF since {0}")]
    Gif(#[from] gif::EncodingError),
    /// The file cannot be written.
    #[error("Unable to write {} since {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Registers the embedded font as [`FONT`] (once per process).
pub fn register_font() -> Result<(), PictureError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, ttf_noto_sans::REGULAR).is_ok()
    });
    if ok { Ok(()) } else { Err(PictureError::Font) }
}

/// Any plotters drawing error, in words.
pub fn draw_error(e: impl std::fmt::Display) -> PictureError {
    PictureError::Draw(e.to_string())
}

/// A chart as PNG bytes: `draw` paints on a white canvas of `size` pixels
/// (the font registered), which is then encoded. What every plot shares.
pub fn plot_png(
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), PictureError>,
) -> Result<Vec<u8>, PictureError> {
    register_font()?;
    let (width, height) = size;
    let mut rgb = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        draw(&root)?;
        root.present().map_err(draw_error)?;
    }
    png_bytes(&rgb, width, height)
}

/// The legend box of every plot: at `position`, text `font_size` px.
pub fn draw_legend<'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    position: SeriesLabelPosition,
    font_size: u32,
) -> Result<(), PictureError> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, font_size))
        .draw()
        .map_err(draw_error)
}

/// An 8-bit RGB image, row-major, as PNG bytes.
pub fn png_bytes(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, PictureError> {
    let mut out = Vec::new();
    PngEncoder::new(&mut out).write_image(rgb, width, height, image::ExtendedColorType::Rgb8)?;
    Ok(out)
}

/// Writes `bytes` to `path` atomically.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), PictureError> {
    write_atomically(path, bytes).map_err(|source| PictureError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// Grey levels in the GIF palette; the rest of its 256 entries hold the
/// named colours.
const GIF_GREYS: usize = 240;

/// An animated GIF with one fixed global palette: `GIF_GREYS` evenly
/// spaced grey levels plus a few named colours. The pictures are greys plus
/// those colours, so every pixel maps exactly or to its nearest entry
/// (anti-aliased text edges) — no per-frame quantisation, and the same
/// pixel always gets the same index.
pub struct GifWriter {
    encoder: gif::Encoder<Vec<u8>>,
    palette: Vec<[u8; 3]>,
    width: u16,
    height: u16,
    indices: Vec<u8>,
}

impl GifWriter {
    /// A looping GIF of `width × height` pixels; `named` are the non-grey
    /// colours frames use (at most `256 − GIF_GREYS`).
    pub fn new(width: u16, height: u16, named: &[[u8; 3]]) -> Result<Self, PictureError> {
        assert!(
            named.len() <= 256 - GIF_GREYS,
            "the palette has room for {} named colours",
            256 - GIF_GREYS
        );
        let mut palette: Vec<[u8; 3]> = (0..GIF_GREYS)
            .map(|i| {
                let g = (i * 255 / (GIF_GREYS - 1)) as u8;
                [g, g, g]
            })
            .collect();
        palette.extend_from_slice(named);
        let flat: Vec<u8> = palette.iter().flatten().copied().collect();
        let mut encoder = gif::Encoder::new(Vec::new(), width, height, &flat)?;
        encoder.set_repeat(gif::Repeat::Infinite)?;
        Ok(Self {
            encoder,
            palette,
            width,
            height,
            indices: vec![0; usize::from(width) * usize::from(height)],
        })
    }

    /// The palette index of a colour: exact for greys and named colours,
    /// nearest (squared RGB distance) otherwise.
    fn index_of(&self, [r, g, b]: [u8; 3]) -> u8 {
        if r == g && g == b {
            // Nearest of the evenly spaced greys.
            return ((usize::from(r) * (GIF_GREYS - 1) + 127) / 255) as u8;
        }
        let distance = |c: &[u8; 3]| {
            c.iter()
                .zip([r, g, b])
                .map(|(&a, b)| (i32::from(a) - i32::from(b)).pow(2))
                .sum::<i32>()
        };
        (0..self.palette.len())
            .min_by_key(|&i| distance(&self.palette[i]))
            .expect("the palette is not empty") as u8
    }

    /// Appends a frame of row-major RGB pixels shown for `delay_cs` hundredths of a second.
    pub fn add_frame(&mut self, rgb: &[u8], delay_cs: u16) -> Result<(), PictureError> {
        debug_assert_eq!(rgb.len(), self.indices.len() * 3);
        let mut indices = std::mem::take(&mut self.indices);
        for (index, px) in indices.iter_mut().zip(rgb.chunks_exact(3)) {
            *index = self.index_of([px[0], px[1], px[2]]);
        }
        let frame = gif::Frame {
            width: self.width,
            height: self.height,
            delay: delay_cs,
            buffer: std::borrow::Cow::Borrowed(&indices),
            ..gif::Frame::default()
        };
        let written = self.encoder.write_frame(&frame);
        self.indices = indices;
        written?;
        Ok(())
    }

    /// The finished file's bytes.
    pub fn finish(self) -> Result<Vec<u8>, PictureError> {
        Ok(self.encoder.into_inner()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gif_palette_maps_greys_and_named_colours_exactly() {
        let named = [[255, 0, 0], [0, 0, 255]];
        let mut gif = GifWriter::new(4, 1, &named).unwrap();
        let frame = [0, 0, 0, 255, 255, 255, 255, 0, 0, 250, 10, 5];
        gif.add_frame(&frame, 10).unwrap();
        assert_eq!(gif.index_of([0, 0, 0]), 0);
        assert_eq!(gif.index_of([255, 255, 255]), (GIF_GREYS - 1) as u8);
        assert_eq!(gif.index_of([255, 0, 0]), GIF_GREYS as u8);
        assert_eq!(gif.index_of([250, 10, 5]), GIF_GREYS as u8);
        assert_eq!(gif.index_of([0, 0, 250]), GIF_GREYS as u8 + 1);
        let bytes = gif.finish().unwrap();
        let frames = decode_gif(&bytes);
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0].dimensions(), (4, 1));
        let px: Vec<[u8; 3]> = frames[0].pixels().map(|p| [p[0], p[1], p[2]]).collect();
        assert_eq!(px, [[0, 0, 0], [255, 255, 255], [255, 0, 0], [255, 0, 0]]);
    }

    fn decode_gif(bytes: &[u8]) -> Vec<image::RgbaImage> {
        use image::AnimationDecoder;
        image::codecs::gif::GifDecoder::new(std::io::Cursor::new(bytes))
            .unwrap()
            .into_frames()
            .map(|f| f.unwrap().into_buffer())
            .collect()
    }

    #[test]
    fn png_round_trips() {
        let rgb: Vec<u8> = (0..2 * 3 * 3).map(|i| i as u8 * 10).collect();
        let png = png_bytes(&rgb, 3, 2).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (3, 2));
        assert_eq!(img.into_raw(), rgb);
    }

    #[test]
    fn the_embedded_font_registers() {
        register_font().unwrap();
        register_font().unwrap();
    }
}
