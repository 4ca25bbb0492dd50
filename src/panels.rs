//! The three grids every picture shows side by side, laid out like the
//! paper's figures — observation | prediction | truth — and their colours,
//! shared by the PNG/GIF renderer and the terminal view so that both read
//! the same way.
//!
//! * observation: three colours, unseen / seen free / seen occupied;
//! * prediction: the probability as a grey level (black 0, white 1);
//! * truth: black free, white occupied (so a perfect prediction looks like it).

use common::grid::Observation;

/// An 8-bit sRGB colour.
pub type Rgb = [u8; 3];

/// Observation: the scanner does not see the cell.
pub const UNSEEN: Rgb = [28, 30, 44];
/// Observation: the scanner sees the cell free.
pub const SEEN_FREE: Rgb = [70, 120, 180];
/// Observation: a beam ends in the cell.
pub const SEEN_OCCUPIED: Rgb = [255, 200, 40];
/// Background of a panel that has no data (e.g. no truth from a real scanner).
pub const NO_DATA: Rgb = [60, 60, 60];
/// Accent for "the input is dropped".
pub const DROPPED: Rgb = [230, 60, 50];

/// The robot's marker on every panel: a colour no cell takes.
pub const ROBOT: Rgb = [255, 60, 220];

/// Every non-grey colour the panels and labels use (greys come from
/// probabilities and the truth).
pub const NAMED_COLOURS: [Rgb; 6] = [UNSEEN, SEEN_FREE, SEEN_OCCUPIED, NO_DATA, DROPPED, ROBOT];

/// The legend of every picture: each colour and what it means, in order.
pub const LEGEND: [(Rgb, &str); 5] = [
    (UNSEEN, "unseen"),
    (SEEN_FREE, "seen free"),
    (SEEN_OCCUPIED, "seen hit"),
    ([255; 3], "black free…white occupied"),
    (ROBOT, "robot"),
];

/// The pixel `(row, col)` the robot's cell falls on in a panel of `width`
/// × `height` pixels showing `grid`.
pub fn robot_pixel(
    grid: &common::geometry::GridSpec,
    width: usize,
    height: usize,
) -> (usize, usize) {
    (
        grid.robot_row * height / grid.height,
        grid.robot_col * width / grid.width,
    )
}

/// The colour of an observation cell.
#[inline]
pub fn observation_colour(visible: f32, occupied: f32) -> Rgb {
    if occupied >= 0.5 {
        SEEN_OCCUPIED
    } else if visible >= 0.5 {
        SEEN_FREE
    } else {
        UNSEEN
    }
}

/// The grey level of a probability (clamped to 0..1; NaN is black).
#[inline]
pub fn probability_colour(p: f32) -> Rgb {
    let g = (p.clamp(0.0, 1.0) * 255.0).round() as u8;
    [g, g, g]
}

/// The colour of a truth cell.
#[inline]
pub fn truth_colour(occupied: bool) -> Rgb {
    if occupied { [255; 3] } else { [0; 3] }
}

/// One panel's content.
#[derive(Debug, Clone, Copy)]
pub enum Panel<'a> {
    /// A `[2, H, W]` observation.
    Observation(&'a Observation),
    /// Row-major probabilities.
    Prediction(&'a [f32]),
    /// Row-major truth, nonzero = occupied.
    Truth(&'a [u8]),
    /// Nothing to show; the text says why.
    Missing(&'static str),
}

impl Panel<'_> {
    /// The colour of row-major cell `index`, `None` for a missing panel.
    #[inline]
    pub fn colour(&self, index: usize) -> Option<Rgb> {
        match self {
            Panel::Observation(o) => {
                let cells = o.height() * o.width();
                let s = o.as_slice();
                Some(observation_colour(s[index], s[cells + index]))
            }
            Panel::Prediction(p) => Some(probability_colour(p[index])),
            Panel::Truth(t) => Some(truth_colour(t[index] != 0)),
            Panel::Missing(_) => None,
        }
    }
}

/// The metre scale of a picture of `pixels_per_metre`: the first round
/// length (0.1, 0.2, 0.5, 1, 2, 5 … m) at least `min_pixels` long, and that
/// length in pixels.
pub fn scale_bar(pixels_per_metre: f64, min_pixels: usize) -> (f64, usize) {
    const ROUND: [f64; 13] = [
        0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0,
    ];
    let metres = ROUND
        .into_iter()
        .find(|m| m * pixels_per_metre >= min_pixels as f64)
        .unwrap_or(ROUND[ROUND.len() - 1]);
    (metres, (metres * pixels_per_metre).round() as usize)
}

/// A length in metres as a scale bar labels it ("0.5 m", "2 m").
pub fn metres_label(metres: f64) -> String {
    format!("{metres} m")
}

/// The panel titles, in order.
pub const TITLES: [&str; 3] = ["observation", "prediction", "truth"];

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;

    #[test]
    fn colours_of_each_panel() {
        let grid = GridSpec {
            width: 3,
            height: 1,
            resolution: 1.0,
            robot_row: 0,
            robot_col: 1,
        };
        let mut o = Observation::empty(&grid);
        o.visible_mut()[[0, 1]] = 1.0;
        o.visible_mut()[[0, 2]] = 1.0;
        o.occupied_mut()[[0, 2]] = 1.0;
        let panel = Panel::Observation(&o);
        assert_eq!(
            (0..3).map(|i| panel.colour(i).unwrap()).collect::<Vec<_>>(),
            [UNSEEN, SEEN_FREE, SEEN_OCCUPIED]
        );
        let p = Panel::Prediction(&[0.0, 0.5, 1.5]);
        assert_eq!(p.colour(1), Some([128; 3]));
        assert_eq!(p.colour(2), Some([255; 3]));
        assert_eq!(Panel::Truth(&[0, 1]).colour(1), Some([255; 3]));
        assert_eq!(Panel::Missing("no truth").colour(0), None);
        assert_eq!(probability_colour(f32::NAN), [0; 3]);
    }

    #[test]
    fn the_scale_bar_is_a_round_length_of_a_few_pixels() {
        assert_eq!(scale_bar(1.0, 4), (5.0, 5));
        assert_eq!(scale_bar(5.0, 4), (1.0, 5));
        assert_eq!(scale_bar(10.0, 4), (0.5, 5));
        assert_eq!(scale_bar(0.5, 4), (10.0, 5));
        assert_eq!(scale_bar(6.0, 40), (10.0, 60));
        assert_eq!(metres_label(0.5), "0.5 m");
    }

    #[test]
    fn the_robot_pixel_scales_with_the_panel() {
        let grid = GridSpec::default();
        assert_eq!(robot_pixel(&grid, 50, 50), (45, 25));
        assert_eq!(robot_pixel(&grid, 25, 25), (22, 12));
        assert_eq!(robot_pixel(&grid, 300, 300), (270, 150));
    }
}
