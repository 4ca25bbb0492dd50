//! Drawing the three panels into a terminal with 24-bit colour: each text
//! cell is an upper half block "▀" whose foreground is one grid row and
//! background the next, so one text row shows two grid rows and cells stay
//! roughly square. A frame is built as one string and written at once;
//! colour codes are only emitted when the colour changes.

use std::fmt::Write as _;

use common::geometry::GridSpec;

use crate::panels::{NO_DATA, Panel, Rgb, TITLES};

/// Columns between two panels.
const GAP: usize = 2;

/// Enter the alternate screen, hide the cursor, clear.
pub const ENTER: &str = "\x1b[?1049h\x1b[?25l\x1b[2J";
/// Reset colours, show the cursor, leave the alternate screen.
pub const LEAVE: &str = "\x1b[0m\x1b[?25h\x1b[?1049l";

/// Tracks the colours last emitted so unchanged ones are not repeated.
struct Pen {
    fg: Option<Rgb>,
    bg: Option<Rgb>,
}

impl Pen {
    fn reset(&mut self, out: &mut String) {
        out.push_str("\x1b[0m");
        self.fg = None;
        self.bg = None;
    }

    fn fg(&mut self, out: &mut String, c: Rgb) {
        if self.fg != Some(c) {
            let _ = write!(out, "\x1b[38;2;{};{};{}m", c[0], c[1], c[2]);
            self.fg = Some(c);
        }
    }

    fn bg(&mut self, out: &mut String, c: Rgb) {
        if self.bg != Some(c) {
            let _ = write!(out, "\x1b[48;2;{};{};{}m", c[0], c[1], c[2]);
            self.bg = Some(c);
        }
    }
}

/// One frame: a title row, `ceil(H / 2)` rows of half blocks, the status
/// line. Starts at the top-left corner and clears each line's remainder, so
/// it overwrites the previous frame in place.
pub fn draw(grid: &GridSpec, panels: &[Panel; 3], status: &str, out: &mut String) {
    out.clear();
    let mut pen = Pen { fg: None, bg: None };
    out.push_str("\x1b[H");
    for (i, title) in TITLES.iter().enumerate() {
        let width = grid.width + if i < 2 { GAP } else { 0 };
        let _ = write!(out, "{title:<width$.width$}");
    }
    out.push_str("\x1b[K\r\n");
    for pair in 0..grid.height.div_ceil(2) {
        let (upper, lower) = (2 * pair, 2 * pair + 1);
        for (i, panel) in panels.iter().enumerate() {
            let message = match panel {
                Panel::Missing(why) if pair == grid.height / 4 => Some(*why),
                _ => None,
            };
            for col in 0..grid.width {
                if let Some(text) = message {
                    // A missing panel's reason, written across its middle row.
                    let start = grid.width.saturating_sub(text.len()) / 2;
                    if let Some(ch) = col.checked_sub(start).and_then(|j| text.chars().nth(j)) {
                        pen.fg(out, [255; 3]);
                        pen.bg(out, NO_DATA);
                        out.push(ch);
                        continue;
                    }
                }
                let top = panel.colour(grid.index(upper, col)).unwrap_or(NO_DATA);
                pen.fg(out, top);
                if lower < grid.height {
                    let bottom = panel.colour(grid.index(lower, col)).unwrap_or(NO_DATA);
                    pen.bg(out, bottom);
                } else if pen.bg.is_some() {
                    // Odd height: the last row's lower half is the terminal's own.
                    out.push_str("\x1b[49m");
                    pen.bg = None;
                }
                out.push('▀');
            }
            pen.reset(out);
            if i < 2 {
                out.push_str(&" ".repeat(GAP));
            }
        }
        out.push_str("\x1b[K\r\n");
    }
    out.push_str(status);
    out.push_str("\x1b[K");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::panels::{SEEN_OCCUPIED, UNSEEN};
    use common::grid::Observation;

    #[test]
    fn two_grid_rows_share_one_text_row() {
        let grid = GridSpec {
            width: 12,
            height: 3,
            resolution: 1.0,
            robot_row: 2,
            robot_col: 6,
        };
        let mut obs = Observation::empty(&grid);
        obs.visible_mut()[[0, 0]] = 1.0;
        obs.occupied_mut()[[0, 0]] = 1.0;
        let mut p = [0.0; 36];
        p[1] = 1.0;
        let panels = [
            Panel::Observation(&obs),
            Panel::Prediction(&p),
            Panel::Missing("no truth"),
        ];
        let mut out = String::new();
        draw(&grid, &panels, "STATUS", &mut out);
        let lines: Vec<&str> = out.split("\r\n").collect();
        // Title row, ceil(3 / 2) = 2 block rows, status.
        assert_eq!(lines.len(), 4);
        assert!(lines[0].contains("observation"));
        assert!(lines[0].contains("truth"));
        assert!(lines[3].starts_with("STATUS"));
        // 3 panels × 12 columns of half blocks on each row, except where the
        // missing panel's reason is written (its middle row).
        assert_eq!(lines[1].matches('▀').count(), 36 - 8, "{:?}", lines[1]);
        assert!(lines[1].contains("no truth"));
        assert_eq!(lines[2].matches('▀').count(), 36, "{:?}", lines[2]);
        // Cell (0, 0) seen occupied over cell (1, 0) unseen.
        let [r, g, b] = SEEN_OCCUPIED;
        let [ur, ug, ub] = UNSEEN;
        assert!(lines[1].contains(&format!("\x1b[38;2;{r};{g};{b}m\x1b[48;2;{ur};{ug};{ub}m▀")));
        // Prediction cell (0, 1) = 1 → white foreground.
        assert!(lines[1].contains("\x1b[38;2;255;255;255m"));
        // The odd last row has no lower cells: no background colour.
        assert!(!lines[2].contains("\x1b[48;2;"));
        assert!(out.ends_with("STATUS\x1b[K"));
    }

    /// The people-indoor world's 80x80 grid draws like any other: 40 block
    /// rows of 3 × 80 half blocks (a terminal of 3 × 80 + 2 gaps columns
    /// shows it whole).
    #[test]
    fn the_people_indoor_grid_draws_whole() {
        let grid = simulator::PEOPLE_INDOOR_GRID;
        let obs = Observation::empty(&grid);
        let p = vec![0.5; grid.cells()];
        let truth = vec![0u8; grid.cells()];
        let panels = [
            Panel::Observation(&obs),
            Panel::Prediction(&p),
            Panel::Truth(&truth),
        ];
        let mut out = String::new();
        draw(&grid, &panels, "STATUS", &mut out);
        let lines: Vec<&str> = out.split("\r\n").collect();
        assert_eq!(lines.len(), 1 + grid.height / 2 + 1);
        for line in &lines[1..=grid.height / 2] {
            assert_eq!(line.matches('▀').count(), 3 * grid.width);
        }
        assert_eq!(
            lines[0].chars().count() - "\x1b[H\x1b[K".chars().count(),
            3 * grid.width + 2 * GAP
        );
    }
}
