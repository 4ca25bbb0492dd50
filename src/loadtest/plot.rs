//! `loadtest --plot`: end-to-end latency percentiles against the achieved
//! scan rate, with and without the trainer, as a PNG (log-log).

use plotters::prelude::*;

use super::Row;
use crate::picture::{FONT, PictureError, draw_error, draw_legend, plot_png};

/// Plot size, pixels.
pub const PLOT_SIZE: (u32, u32) = (900, 560);

/// The percentiles drawn, their names and colours.
const CURVES: [(&str, RGBColor); 4] = [
    ("p50", RGBColor(31, 119, 180)),
    ("p99", RGBColor(255, 127, 14)),
    ("p99.9", RGBColor(214, 39, 40)),
    ("max", RGBColor(110, 110, 110)),
];

fn value(row: &Row, curve: usize) -> f64 {
    let p = &row.e2e_us;
    [p.p50, p.p99, p.p999, p.max][curve]
}

/// The plot of `rows` as PNG bytes. Rows with trainer are solid lines with
/// filled dots, rows without are thin lines with hollow dots; each row sits
/// at its achieved rate.
pub fn latency_plot_png(rows: &[Row], budget_us: f64) -> Result<Vec<u8>, PictureError> {
    // Invalid rows' latencies are a backlog's, not the pipeline's.
    let usable =
        |r: &&Row| r.achieved_hz > 0.0 && r.e2e_us.count > 0 && r.invalid_reasons().is_empty();
    let x_max = rows
        .iter()
        .filter(usable)
        .map(|r| r.achieved_hz)
        .fold(10.0, f64::max)
        * 1.5;
    let y_max = rows
        .iter()
        .filter(usable)
        .map(|r| r.e2e_us.max)
        .fold(budget_us, f64::max)
        * 2.0;
    plot_png(PLOT_SIZE, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(
                "scan -> occupancy latency against scan rate (filter pinned)",
                (FONT, 20),
            )
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d((5f64..x_max).log_scale(), (10f64..y_max).log_scale())
            .map_err(draw_error)?;
        chart
            .configure_mesh()
            .x_desc("achieved rate, Hz")
            .y_desc("end-to-end latency, us")
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .draw()
            .map_err(draw_error)?;
        chart
            .draw_series(LineSeries::new(
                [(5.0, budget_us), (x_max, budget_us)],
                BLACK.mix(0.5).stroke_width(1),
            ))
            .map_err(draw_error)?
            .label(format!("budget {:.0} us", budget_us))
            .legend(|(x, y)| PathElement::new([(x, y), (x + 24, y)], BLACK.mix(0.5)));
        for trainer in [true, false] {
            let mut these: Vec<&Row> = rows
                .iter()
                .filter(usable)
                .filter(|r| r.trainer == trainer)
                .collect();
            these.sort_by(|a, b| a.achieved_hz.total_cmp(&b.achieved_hz));
            for (i, (name, colour)) in CURVES.into_iter().enumerate() {
                let points: Vec<(f64, f64)> = these
                    .iter()
                    .map(|r| (r.achieved_hz, value(r, i).max(10.0)))
                    .collect();
                let style = colour.stroke_width(if trainer { 2 } else { 1 });
                let label = format!("{name}, trainer {}", if trainer { "on" } else { "off" });
                chart
                    .draw_series(LineSeries::new(points.clone(), style))
                    .map_err(draw_error)?
                    .label(label)
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], style));
                chart
                    .draw_series(points.into_iter().map(|c| {
                        let dot = if trainer {
                            colour.filled()
                        } else {
                            colour.stroke_width(1)
                        };
                        Circle::new(c, 4, dot)
                    }))
                    .map_err(draw_error)?;
            }
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperLeft, 13)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loadtest::tests::test_row;

    /// Pixels that are not white.
    fn inked(png: &[u8]) -> usize {
        let image = image::load_from_memory(png).expect("a PNG").to_rgb8();
        assert_eq!(image.dimensions(), PLOT_SIZE);
        image.pixels().filter(|p| p.0 != [255, 255, 255]).count()
    }

    #[test]
    fn rows_with_and_without_the_trainer_are_drawn_as_curves() {
        let empty = inked(&latency_plot_png(&[], 10_000.0).unwrap());
        let rows = [
            test_row(Some(100.0), true, 600.0),
            test_row(Some(1000.0), true, 900.0),
            test_row(Some(100.0), false, 500.0),
            test_row(Some(1000.0), false, 700.0),
        ];
        let one = inked(&latency_plot_png(&rows[..2], 10_000.0).unwrap());
        let both = inked(&latency_plot_png(&rows, 10_000.0).unwrap());
        assert!(
            one > empty && both > one,
            "{empty} < {one} < {both} inked pixels"
        );
        let invalid = crate::loadtest::Row {
            dropped: 5,
            ..rows[0].clone()
        };
        assert_eq!(
            inked(&latency_plot_png(&[invalid], 10_000.0).unwrap()),
            empty,
            "an invalid row's latencies are not drawn"
        );
    }
}
