//! `deeptrack render`: a simulated sequence filtered by a weight file, as
//! one PNG per step and an animated GIF, laid out like the paper's figures:
//! observation | prediction | truth, with the step number and whether the
//! network's input was dropped at that step.
//!
//! The observation panel shows what the network was fed: on a dropped
//! frame that is nothing (all unseen), which is the point of the picture —
//! the prediction panel then shows what the network still believes.
//!
//! With `--recording FILE` the sequence is a recording's real scans (the
//! filter's decoding, each scan's pose from the file or `--odom-topic` /
//! `--tf-frames`) and the third panel is the real scan of the frame, which
//! the network was not shown when the frame is dropped: on a driving robot,
//! whether the walls stay put in the prediction while it turns.

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};
use clap::Args;
use common::cli::EgoMotionMode;
use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use plotters::prelude::*;
use simulator::EVAL_SEED_BASE;

use crate::eval::recorded::load_sequence;
use crate::eval::{Episode, ModelPredictor, Predictor};
use crate::panels::{
    DROPPED, LEGEND, NAMED_COLOURS, NO_DATA, Panel, ROBOT, Rgb, TITLES, metres_label, scale_bar,
};
use crate::picture::{
    FONT, GifWriter, PictureError, draw_error, png_bytes, register_font, write_file,
};
use crate::scenario::ScenarioArgs;
use crate::weights_source;
use network::warp::{SensorMotion, StepMotion};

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
    /// On a driving robot (`--robot-motion drive`, or a recording with
    /// poses): whether the network's belief follows the robot's odometry, as
    /// the filter's; `off` renders the same weights as if it stood still.
    #[arg(long, value_enum, default_value_t = EgoMotionMode::On)]
    pub ego_motion: EgoMotionMode,
    /// Render a recording's real scans instead of a simulated sequence (MCAP,
    /// ROS 1 bag or CARMEN log); the third panel is each frame's real scan.
    #[arg(long, value_name = "FILE")]
    pub recording: Option<PathBuf>,
    /// With --recording: its LaserScan topic (default: its only one).
    #[arg(long, requires = "recording")]
    pub topic: Option<String>,
    /// With --recording: start this many seconds after its first scan.
    #[arg(long, requires = "recording", default_value_t = 0.0)]
    pub start: f64,
    /// With --recording: where a ROS recording's poses come from.
    #[command(flatten)]
    pub poses: recording::cli::PoseArgs,
}

/// One frame to draw: what the scanner saw, the third panel, the motion
/// into it.
struct RenderFrame<'a> {
    observation: &'a Observation,
    third: Panel<'a>,
    motion: Option<&'a SensorMotion>,
}

/// Pixel geometry of one frame: a caption line, a title line, the three
/// panels side by side, then the legend (as many rows as its items need
/// at the frame's width).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameLayout {
    /// Side of a cell, pixels.
    pub scale: u32,
    /// Panel size, pixels.
    pub panel: (u32, u32),
    /// Each legend item's top-left pixel (the colours of
    /// [`panels::LEGEND`](crate::panels::LEGEND), then the scale bar); its
    /// swatch is [`SWATCH`] pixels square there.
    pub legend: Vec<(u32, u32)>,
    /// The scale bar: its length in metres and in pixels.
    pub scale_bar: (f64, u32),
}

const MARGIN: u32 = 8;
const GAP: u32 = 8;
const CAPTION_HEIGHT: u32 = 28;
const TITLE_HEIGHT: u32 = 22;
/// Height of one legend row, pixels.
const LEGEND_ROW: u32 = 20;
/// Side of a legend swatch, pixels.
pub const SWATCH: u32 = 12;
/// Text height of the legend, pixels.
const LEGEND_FONT: u32 = 14;
/// Dark grey, so that the black (free) cells of the panels show their edges.
const BACKGROUND: Rgb = [48, 48, 48];
/// The scale bar's colour.
const SCALE_BAR: Rgb = [220, 220, 220];

impl FrameLayout {
    /// The layout of `grid` at `scale` pixels a cell (the legend's words
    /// measured in the embedded font).
    pub fn new(grid: &GridSpec, scale: u32) -> Result<Self, PictureError> {
        register_font()?;
        let panel = (grid.width as u32 * scale, grid.height as u32 * scale);
        let width = 2 * MARGIN + 3 * panel.0 + 2 * GAP;
        let font = (FONT, LEGEND_FONT).into_font();
        let text = |t: &str| font.box_size(t).map(|(w, _)| w).map_err(draw_error);
        let (metres, bar) = scale_bar(f64::from(scale) / f64::from(grid.resolution), 40);
        let bar = bar as u32;
        let mut widths = Vec::new();
        for (_, words) in LEGEND {
            widths.push(SWATCH + 4 + text(words)?);
        }
        widths.push(bar + 6 + text(&metres_label(metres))?);
        // Items flow left to right, onto a new row when one would overflow.
        let (mut x, mut row, mut legend) = (MARGIN, 0, Vec::new());
        for w in widths {
            if x > MARGIN && x + w > width - MARGIN {
                (x, row) = (MARGIN, row + 1);
            }
            legend.push((x, row));
            x += w + 14;
        }
        let top = CAPTION_HEIGHT + TITLE_HEIGHT + panel.1 + MARGIN;
        Ok(Self {
            scale,
            panel,
            legend: legend
                .into_iter()
                .map(|(x, row)| (x, top + row * LEGEND_ROW))
                .collect(),
            scale_bar: (metres, bar),
        })
    }

    /// Width and height of a frame, pixels.
    pub fn size(&self) -> (u32, u32) {
        let last = self.legend.last().map_or(0, |&(_, y)| y + LEGEND_ROW);
        (2 * MARGIN + 3 * self.panel.0 + 2 * GAP, last + MARGIN / 2)
    }

    /// The centre pixel of the robot's cell in panel `i`, where its marker is.
    pub fn robot_centre(&self, grid: &GridSpec, i: u32) -> (u32, u32) {
        let (x0, y0) = self.panel_origin(i);
        (
            x0 + grid.robot_col as u32 * self.scale + self.scale / 2,
            y0 + grid.robot_row as u32 * self.scale + self.scale / 2,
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
    /// The third panel's title: [`TITLES`]' "truth", or what stands in
    /// for it.
    pub third_title: &'static str,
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
    let mut fill = |x: u32, y: u32, w: u32, h: u32, colour: Rgb| {
        for y in y..(y + h).min(height) {
            let start = (y as usize * width as usize + x as usize) * 3;
            let end = (y as usize * width as usize + (x + w).min(width) as usize) * 3;
            for px in rgb[start..end].chunks_exact_mut(3) {
                px.copy_from_slice(&colour);
            }
        }
    };
    let s = layout.scale;
    for (i, panel) in panels.iter().enumerate() {
        let (x0, y0) = layout.panel_origin(i as u32);
        for row in 0..grid.height {
            for col in 0..grid.width {
                let colour = panel.colour(grid.index(row, col)).unwrap_or(NO_DATA);
                fill(x0 + col as u32 * s, y0 + row as u32 * s, s, s, colour);
            }
        }
        // The robot: a square of at least 5 pixels centred on its cell.
        let (cx, cy) = layout.robot_centre(grid, i as u32);
        let r = (s / 2).max(2);
        fill(
            cx.saturating_sub(r),
            cy.saturating_sub(r),
            2 * r + 1,
            2 * r + 1,
            ROBOT,
        );
    }
    // The legend's swatches and the scale bar (their words come below).
    for ((colour, _), &(x, y)) in LEGEND.iter().zip(&layout.legend) {
        fill(x, y + 3, SWATCH, SWATCH, *colour);
    }
    let &(bar_x, bar_y) = layout.legend.last().expect("the legend has the scale bar");
    let bar = layout.scale_bar.1;
    fill(bar_x, bar_y + 9, bar, 2, SCALE_BAR);
    for x in [bar_x, bar_x + bar.saturating_sub(2)] {
        fill(x, bar_y + 5, 2, 10, SCALE_BAR);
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
        let titles = [TITLES[0], TITLES[1], caption.third_title];
        for (i, (text, panel)) in titles.iter().zip(&panels).enumerate() {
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
        let legend = (FONT, LEGEND_FONT)
            .into_font()
            .color(&RGBColor(220, 220, 220));
        let label = metres_label(layout.scale_bar.0);
        let words = LEGEND
            .iter()
            .map(|(_, words)| (*words, SWATCH + 4))
            .chain([(label.as_str(), bar + 6)]);
        for ((text, dx), &(x, y)) in words.zip(&layout.legend) {
            root.draw(&Text::new(
                text,
                ((x + dx) as i32, y as i32 + 1),
                legend.clone(),
            ))
            .map_err(draw_error)?;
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
    let layout = FrameLayout::new(&grid, args.scale)?;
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

    let episode;
    let recorded;
    let (frames, third_title): (Vec<RenderFrame>, &'static str) = match &args.recording {
        None => {
            episode = Episode::simulate(&sim, args.seed, args.steps)?;
            let frames = episode
                .frames()
                .iter()
                .map(|f| RenderFrame {
                    observation: &f.observation,
                    third: Panel::Truth(&f.truth),
                    motion: f.motion.as_ref(),
                })
                .collect();
            (frames, TITLES[2])
        }
        Some(path) => {
            let source = args.poses.source();
            let seq = load_sequence(
                path,
                args.topic.as_deref(),
                source.as_ref(),
                (Some(args.start), None),
                &grid,
            )?;
            let motions = seq.motions(&grid);
            recorded = (seq, motions);
            let frames = recorded
                .0
                .frames
                .iter()
                .zip(&recorded.1)
                .take(args.steps)
                .map(|(f, m)| RenderFrame {
                    observation: f,
                    third: Panel::Observation(f),
                    motion: match m {
                        StepMotion::Moved(motion) => Some(motion),
                        StepMotion::Still | StepMotion::Jumped(_) => None,
                    },
                })
                .collect();
            (frames, "real scan")
        }
    };
    anyhow::ensure!(
        !frames.is_empty(),
        "Unable to render since the recording has no scan after --start"
    );
    let mut model = ModelPredictor::new(&params)?;
    model.reset();
    let empty = Observation::empty(&grid);
    let mut prediction = Occupancy::zeros(&grid);
    let mut gif = GifWriter::new(gif_w, gif_h, &NAMED_COLOURS)?;
    let delay_cs = u16::try_from(args.frame_ms.div_ceil(10)).unwrap_or(u16::MAX);
    for (t, frame) in frames.iter().enumerate() {
        let blind = schedule.blind_step(t);
        let input = if blind.is_some() {
            &empty
        } else {
            frame.observation
        };
        if let (Some(motion), EgoMotionMode::On) = (frame.motion, args.ego_motion) {
            model.moved(motion);
        }
        model.step(input, &mut prediction)?;
        let caption = Caption {
            step: t,
            dropped: blind.map(|k| (k, schedule.blanked())),
            third_title,
        };
        let rgb = draw_frame(
            &layout,
            &grid,
            [
                Panel::Observation(input),
                Panel::Prediction(prediction.as_slice()),
                frame.third,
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
        "render: {} frames of {width}x{height} px ({}, weights {}) in {}: {}..{} and {}",
        frames.len(),
        match &args.recording {
            Some(path) => path.display().to_string(),
            None => format!("seed {}", args.seed),
        },
        source.name(),
        args.out.display(),
        frame_file(0),
        frame_file(frames.len() - 1),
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
        let layout = FrameLayout::new(&grid, 5).unwrap();
        let (w, h) = layout.size();
        // A narrow frame: the legend takes one row per item or so.
        let rows = {
            let mut ys: Vec<u32> = layout.legend.iter().map(|&(_, y)| y).collect();
            ys.dedup();
            ys.len() as u32
        };
        assert!(rows >= 3, "{layout:?}");
        assert_eq!(
            (w, h),
            (2 * 8 + 3 * 20 + 2 * 8, 28 + 22 + 15 + 8 + rows * 20 + 4)
        );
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
                third_title: TITLES[2],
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
        // The robot's marker at its cell's centre in every panel.
        for i in 0..3 {
            let (x, y) = layout.robot_centre(&grid, i);
            assert_eq!(
                (x, y),
                (layout.panel_origin(i).0 + 12, layout.panel_origin(i).1 + 12)
            );
            assert_eq!(at(x, y), panels::ROBOT, "panel {i}");
        }
        // Each legend swatch in its colour, and every item inside the frame.
        for ((colour, _), &(x, y)) in panels::LEGEND.iter().zip(&layout.legend) {
            assert_eq!(at(x + SWATCH / 2, y + 3 + SWATCH / 2), *colour);
        }
        assert!(
            layout
                .legend
                .iter()
                .all(|&(x, y)| x < w && y + LEGEND_ROW <= h)
        );
        // The caption drew some text pixels into the caption line.
        assert!((0..w).any(|x| (0..CAPTION_HEIGHT).any(|y| at(x, y) != BACKGROUND)));
    }
}
