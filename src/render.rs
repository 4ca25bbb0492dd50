//! `deeptrack render`: a simulated sequence filtered by a weight file, as
//! one PNG per step and an animated GIF, laid out like the paper's figures:
//! observation | prediction | truth, with the step number and whether the
//! network's input was dropped at that step.
//!
//! The observation panel shows what the network was fed: on a dropped
//! frame that is nothing (all unseen), which is the point of the picture —
//! the prediction panel then shows what the network still believes.

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};
use clap::Args;
use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use plotters::prelude::*;
use simulator::EVAL_SEED_BASE;

use crate::eval::{Episode, ModelPredictor, Predictor};
use crate::panels::{DROPPED, NAMED_COLOURS, NO_DATA, Panel, Rgb, TITLES};
use crate::picture::{
    FONT, GifWriter, PictureError, draw_error, png_bytes, register_font, write_file,
};
use crate::scenario::ScenarioArgs;
use crate::weights_source;

/// Flags of `deeptrack render`.
#[derive(Debug, Clone, Args)]
pub struct RenderArgs {
    /// Weights: a built-in name or a safetensors file [default: the shipped
    /// weights/default.safetensors].
    #[arg(long, value_name = "default|people-indoor|PATH")]
    pub weights: Option<PathBuf>,
    /// Simulator seed of the sequence (default: the first held-out evaluation seed).
    #[arg(long, default_value_t = EVAL_SEED_BASE)]
    pub seed: u64,
    /// Steps to render.
    #[arg(long, default_value_t = 60)]
    pub steps: usize,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Side of one grid cell in the pictures, pixels (1..=32).
    #[arg(long, default_value_t = 6)]
    pub scale: u32,
    /// GIF frame duration, milliseconds (GIFs count in 10 ms units).
    #[arg(long, default_value_t = 100)]
    pub frame_ms: u32,
    /// Output directory (created if missing): frame_NNNN.png per step and sequence.gif.
    #[arg(long)]
    pub out: PathBuf,
}

/// Pixel geometry of one frame: a caption line, a title line, then the
/// three panels side by side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLayout {
    /// Side of a cell, pixels.
    pub scale: u32,
    /// Panel size, pixels.
    pub panel: (u32, u32),
}

const MARGIN: u32 = 8;
const GAP: u32 = 8;
const CAPTION_HEIGHT: u32 = 28;
const TITLE_HEIGHT: u32 = 22;
/// Dark grey, so that the black (free) cells of the panels show their edges.
const BACKGROUND: Rgb = [48, 48, 48];

impl FrameLayout {
    pub fn new(grid: &GridSpec, scale: u32) -> Self {
        Self {
            scale,
            panel: (grid.width as u32 * scale, grid.height as u32 * scale),
        }
    }

    /// Width and height of a frame, pixels.
    pub fn size(&self) -> (u32, u32) {
        (
            2 * MARGIN + 3 * self.panel.0 + 2 * GAP,
            CAPTION_HEIGHT + TITLE_HEIGHT + self.panel.1 + MARGIN,
        )
    }

    /// Top-left pixel of panel `i`.
    pub fn panel_origin(&self, i: u32) -> (u32, u32) {
        (
            MARGIN + i * (self.panel.0 + GAP),
            CAPTION_HEIGHT + TITLE_HEIGHT,
        )
    }
}

/// What the caption line says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Caption {
    pub step: usize,
    /// `Some((k, blanked))`: the k-th dropped frame of `blanked`.
    pub dropped: Option<(usize, usize)>,
}

/// Draws one frame: returns row-major RGB pixels of [`FrameLayout::size`].
pub fn draw_frame(
    layout: &FrameLayout,
    grid: &GridSpec,
    panels: [Panel; 3],
    caption: &Caption,
) -> Result<Vec<u8>, PictureError> {
    register_font()?;
    let (width, height) = layout.size();
    let mut rgb = vec![0u8; width as usize * height as usize * 3];
    for px in rgb.chunks_exact_mut(3) {
        px.copy_from_slice(&BACKGROUND);
    }
    for (i, panel) in panels.iter().enumerate() {
        let (x0, y0) = layout.panel_origin(i as u32);
        for row in 0..grid.height {
            for col in 0..grid.width {
                let colour = panel.colour(grid.index(row, col)).unwrap_or(NO_DATA);
                for dy in 0..layout.scale {
                    let y = y0 + row as u32 * layout.scale + dy;
                    let x = x0 + col as u32 * layout.scale;
                    let start = (y as usize * width as usize + x as usize) * 3;
                    for px in rgb[start..start + layout.scale as usize * 3].chunks_exact_mut(3) {
                        px.copy_from_slice(&colour);
                    }
                }
            }
        }
    }
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        let white = (FONT, 17).into_font().color(&WHITE);
        root.draw(&Text::new(
            format!("step {}", caption.step),
            (MARGIN as i32, 5),
            white.clone(),
        ))
        .map_err(draw_error)?;
        let (status, colour) = match caption.dropped {
            Some((k, of)) => (format!("INPUT DROPPED ({k}/{of})"), DROPPED),
            None => ("input shown".to_string(), [170, 170, 170]),
        };
        let style = (FONT, 17)
            .into_font()
            .color(&RGBColor(colour[0], colour[1], colour[2]));
        root.draw(&Text::new(
            status,
            (layout.panel_origin(1).0 as i32, 5),
            style,
        ))
        .map_err(draw_error)?;
        let title = (FONT, 15).into_font().color(&RGBColor(200, 200, 200));
        for (i, (text, panel)) in TITLES.iter().zip(&panels).enumerate() {
            let (x0, y0) = layout.panel_origin(i as u32);
            root.draw(&Text::new(
                *text,
                (x0 as i32, (y0 - TITLE_HEIGHT + 2) as i32),
                title.clone(),
            ))
            .map_err(draw_error)?;
            if let Panel::Missing(why) = panel {
                root.draw(&Text::new(
                    *why,
                    (
                        (x0 + layout.panel.0 / 2) as i32 - 30,
                        (y0 + layout.panel.1 / 2) as i32 - 8,
                    ),
                    white.clone(),
                ))
                .map_err(draw_error)?;
            }
        }
        root.present().map_err(draw_error)?;
    }
    Ok(rgb)
}

/// The file of step `t`'s frame.
pub fn frame_file(t: usize) -> String {
    format!("frame_{t:04}.png")
}

/// The animated GIF's file name.
pub const GIF_FILE: &str = "sequence.gif";

pub fn run(args: RenderArgs) -> Result<()> {
    anyhow::ensure!(
        (1..=32).contains(&args.scale),
        "Unable to render with --scale {} since a cell must be 1..=32 pixels",
        args.scale
    );
    anyhow::ensure!(args.steps > 0, "Unable to render 0 steps");
    let (params, source) = weights_source::load(args.weights.as_deref())?;
    let grid = source.meta.grid;
    let sim = args
        .scenario
        .sim_config(grid)
        .map_err(|e| anyhow!("Unable to set up the scenario since {e}"))?;
    let schedule = args.scenario.schedule()?;
    let layout = FrameLayout::new(&grid, args.scale);
    let (width, height) = layout.size();
    let (gif_w, gif_h) = (u16::try_from(width).ok(), u16::try_from(height).ok());
    let (Some(gif_w), Some(gif_h)) = (gif_w, gif_h) else {
        anyhow::bail!(
            "Unable to write a {width}x{height} GIF since GIFs are at most 65535 pixels a side: lower --scale"
        );
    };
    std::fs::create_dir_all(&args.out).with_context(|| {
        format!(
            "Unable to create the output directory {}",
            args.out.display()
        )
    })?;

    let episode = Episode::simulate(&sim, args.seed, args.steps)?;
    let mut model = ModelPredictor::new(&params)?;
    model.reset();
    let empty = Observation::empty(&grid);
    let mut prediction = Occupancy::zeros(&grid);
    let mut gif = GifWriter::new(gif_w, gif_h, &NAMED_COLOURS)?;
    let delay_cs = u16::try_from(args.frame_ms.div_ceil(10)).unwrap_or(u16::MAX);
    for (t, frame) in episode.frames().iter().enumerate() {
        let blind = schedule.blind_step(t);
        let input = if blind.is_some() {
            &empty
        } else {
            &frame.observation
        };
        model.step(input, &mut prediction)?;
        let caption = Caption {
            step: t,
            dropped: blind.map(|k| (k, schedule.blanked())),
        };
        let rgb = draw_frame(
            &layout,
            &grid,
            [
                Panel::Observation(input),
                Panel::Prediction(prediction.as_slice()),
                Panel::Truth(&frame.truth),
            ],
            &caption,
        )?;
        write_file(
            &args.out.join(frame_file(t)),
            &png_bytes(&rgb, width, height)?,
        )?;
        gif.add_frame(&rgb, delay_cs)?;
    }
    let gif_path = args.out.join(GIF_FILE);
    write_file(&gif_path, &gif.finish()?)?;
    runtime::log_line!(
        "render: {} frames of {width}x{height} px (seed {}, weights {}) in {}: {}..{} and {}",
        args.steps,
        args.seed,
        source.name(),
        args.out.display(),
        frame_file(0),
        frame_file(args.steps - 1),
        GIF_FILE
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::panels;

    #[test]
    fn frames_have_the_layouts_size_and_the_panels_colours() {
        let grid = GridSpec {
            width: 4,
            height: 3,
            resolution: 1.0,
            robot_row: 2,
            robot_col: 2,
        };
        let layout = FrameLayout::new(&grid, 5);
        let (w, h) = layout.size();
        assert_eq!((w, h), (2 * 8 + 3 * 20 + 2 * 8, 28 + 22 + 15 + 8));
        let mut obs = Observation::empty(&grid);
        obs.visible_mut().fill(1.0);
        let p = vec![0.5; 12];
        let truth = vec![1u8; 12];
        let rgb = draw_frame(
            &layout,
            &grid,
            [
                Panel::Observation(&obs),
                Panel::Prediction(&p),
                Panel::Truth(&truth),
            ],
            &Caption {
                step: 3,
                dropped: Some((2, 10)),
            },
        )
        .unwrap();
        assert_eq!(rgb.len(), (w * h * 3) as usize);
        let at = |x: u32, y: u32| {
            let i = ((y * w + x) * 3) as usize;
            [rgb[i], rgb[i + 1], rgb[i + 2]]
        };
        for (i, expected) in [panels::SEEN_FREE, [128; 3], [255; 3]].iter().enumerate() {
            let (x0, y0) = layout.panel_origin(i as u32);
            // Bottom-right cell of each panel (away from any text).
            assert_eq!(at(x0 + 19, y0 + 14), *expected, "panel {i}");
        }
        // The caption drew some text pixels into the caption line.
        assert!((0..w).any(|x| (0..CAPTION_HEIGHT).any(|y| at(x, y) != BACKGROUND)));
    }
}
