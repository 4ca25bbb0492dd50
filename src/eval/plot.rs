//! The evaluation's plots, as PNG: `eval --plot` (F1 against prediction
//! horizon for the model and both baselines) and `validate --plot` (the
//! validation curves of a training run).

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::EvalReport;
use super::validate::{SELECT_K, Validation, blind_at_k};
use crate::picture::{FONT, PictureError, draw_error, draw_legend, plot_png};

/// Plot size, pixels.
pub const PLOT_SIZE: (u32, u32) = (800, 500);

/// Line colours of the model, observation-only and last-seen curves.
const COLOURS: [RGBColor; 3] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
];

type Chart<'a> = ChartContext<'a, BitMapBackend<'a>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A chart of `x` against F1 (0..1) with the mesh both plots share.
fn chart<'a>(
    root: &DrawingArea<BitMapBackend<'a>, Shift>,
    title: &str,
    x: std::ops::Range<f64>,
    x_desc: &str,
    y_desc: &str,
    x_labels: usize,
) -> Result<Chart<'a>, PictureError> {
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FONT, 20))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(x, 0f64..1f64)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_labels(x_labels)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(draw_error)?;
    Ok(chart)
}

/// A curve in the legend as `label`: a line through `points`, a dot of
/// `radius` px at each.
fn labelled_curve(
    chart: &mut Chart<'_>,
    points: Vec<(f64, f64)>,
    colour: RGBColor,
    label: &str,
    radius: u32,
) -> Result<(), PictureError> {
    chart
        .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))
        .map_err(draw_error)?
        .label(label)
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], colour.stroke_width(2)));
    chart
        .draw_series(PointSeries::of_element(
            points,
            radius,
            colour.filled(),
            &|c, s, st| Circle::new(c, s, st),
        ))
        .map_err(draw_error)?;
    Ok(())
}

/// The horizon plot of `report` as PNG bytes, titled `title`.
pub fn horizon_plot_png(report: &EvalReport, title: &str) -> Result<Vec<u8>, PictureError> {
    plot_png(PLOT_SIZE, |root| {
        let last = report.model.horizon.len().saturating_sub(1).max(1);
        let mut chart = chart(
            root,
            title,
            0.0..last as f64,
            "steps ahead n (empty input after the last shown frame)",
            "F1 at p >= 0.5, all cells",
            last + 1,
        )?;
        for ((name, scores), colour) in report.systems().into_iter().zip(COLOURS) {
            let points = scores
                .horizon_f1()
                .into_iter()
                .enumerate()
                .map(|(n, f1)| (n as f64, f1))
                .collect();
            labelled_curve(&mut chart, points, colour, name, 4)?;
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight, 15)
    })
}

/// One figure of a predictor's scores.
type Figure = fn(&super::Scores) -> f64;

/// `validate --plot`: occluded F1, blind F1 at k = [`SELECT_K`] and the
/// recall of fully hidden objects against iteration, each beside the
/// last-seen baseline's value (a thin line of the same colour), the
/// selected checkpoint circled.
pub fn validation_plot_png(v: &Validation, title: &str) -> Result<Vec<u8>, PictureError> {
    plot_png(PLOT_SIZE, |root| {
        let first = v.checkpoints.first().map_or(0, |s| s.iteration) as f64;
        let last = v.checkpoints.last().map_or(0, |s| s.iteration) as f64;
        let pad = ((last - first) * 0.02).max(1.0);
        let (from, to) = (first - pad, last + pad);
        let mut chart = chart(
            root,
            title,
            from..to,
            "training iteration",
            "F1 at p >= 0.5 / recall",
            10,
        )?;
        let blind_label = format!("blind F1, k = {SELECT_K}");
        let figures: [(&str, Figure); 3] = [
            ("occluded F1", |s| s.occluded.f1()),
            (&blind_label, blind_at_k),
            ("hidden objects recalled", |s| s.hidden.recall()),
        ];
        for ((name, figure), colour) in figures.into_iter().zip(COLOURS) {
            let points = v
                .checkpoints
                .iter()
                .map(|s| (s.iteration as f64, figure(&s.scores)))
                .collect();
            labelled_curve(&mut chart, points, colour, name, 3)?;
            let baseline = figure(&v.last_seen);
            chart
                .draw_series(LineSeries::new(
                    [(from, baseline), (to, baseline)],
                    colour.mix(0.5).stroke_width(1),
                ))
                .map_err(draw_error)?;
        }
        if let Some(s) = v.selected.map(|i| &v.checkpoints[i]) {
            let at = (s.iteration as f64, s.blind_at_k());
            chart
                .draw_series(std::iter::once(Circle::new(at, 8, BLACK.stroke_width(2))))
                .map_err(draw_error)?
                .label("selected (thin lines: last seen)")
                .legend(|(x, y)| Circle::new((x + 12, y), 6, BLACK.stroke_width(2)));
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperLeft, 15)
    })
}
