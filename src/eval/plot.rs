//! `eval --plot`: F1 against prediction horizon for the model and both
//! baselines, as a PNG.

use plotters::prelude::*;

use super::EvalReport;
use crate::picture::{FONT, PictureError, draw_error, png_bytes, register_font};

/// Plot size, pixels.
pub const PLOT_SIZE: (u32, u32) = (800, 500);

/// Line colours of the model, observation-only and last-seen curves.
const COLOURS: [RGBColor; 3] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
];

/// The horizon plot of `report` as PNG bytes, titled `title`.
pub fn horizon_plot_png(report: &EvalReport, title: &str) -> Result<Vec<u8>, PictureError> {
    register_font()?;
    let (width, height) = PLOT_SIZE;
    let mut rgb = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        let last = report.model.horizon.len().saturating_sub(1).max(1) as i32;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 20))
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(0..last, 0f64..1f64)
            .map_err(draw_error)?;
        chart
            .configure_mesh()
            .x_desc("steps ahead n (empty input after the last shown frame)")
            .y_desc("F1 at p >= 0.5, all cells")
            .x_labels(last as usize + 1)
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .draw()
            .map_err(draw_error)?;
        for ((name, scores), colour) in report.systems().into_iter().zip(COLOURS) {
            let points: Vec<(i32, f64)> = scores
                .horizon_f1()
                .into_iter()
                .enumerate()
                .map(|(n, f1)| (n as i32, f1))
                .collect();
            chart
                .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))
                .map_err(draw_error)?
                .label(name)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 24, y)], colour.stroke_width(2))
                });
            chart
                .draw_series(PointSeries::of_element(
                    points,
                    4,
                    colour.filled(),
                    &|c, s, st| Circle::new(c, s, st),
                ))
                .map_err(draw_error)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 15))
            .draw()
            .map_err(draw_error)?;
        root.present().map_err(draw_error)?;
    }
    png_bytes(&rgb, width, height)
}
