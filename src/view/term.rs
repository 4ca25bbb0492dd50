//! Drawing the three panels into a terminal with 24-bit colour: each text
//! cell is an upper half block "▀" whose foreground is one pixel row and
//! background the next, so one text row shows two pixel rows and pixels
//! stay roughly square. A frame is built as one string and written at once;
//! colour codes are only emitted when the colour changes.
//!
//! **The frame fits the terminal it is drawn in** ([`Fit`]): the panels
//! are scaled to the columns and rows there are — up by whole cells when
//! there is room, down by any factor when there is not — and every line is
//! cut to the width, so nothing wraps. Scaling down keeps, of the cells a
//! pixel covers, the brightest: every panel's colours grow brighter with
//! occupancy, so a one-cell wall or leg survives it. A terminal too small
//! for any picture gets a line saying the size the view needs instead.
//!
//! Around the panels: a header line (what is being watched), the titles, a
//! legend of the colours with the robot's marker and a metre scale, and the
//! status text wrapped on up to [`STATUS_ROWS`] lines.

use std::fmt::Write as _;

use common::geometry::GridSpec;

use crate::panels::{
    LEGEND, NO_DATA, Panel, ROBOT, Rgb, TITLES, metres_label, robot_pixel, scale_bar,
};

/// Columns between two panels.
const GAP: usize = 2;
/// Lines the status text may take.
pub const STATUS_ROWS: usize = 2;
/// Lines besides the panels: header, titles, legend, status.
pub const CHROME_ROWS: usize = 3 + STATUS_ROWS;
/// The narrowest panel drawn: a missing panel's reason ("no occupancy") fits.
pub const MIN_PANEL: usize = 14;
/// The robot's marker, in [`ROBOT`] colour.
pub const ROBOT_MARK: char = '●';

/// Enter the alternate screen, hide the cursor, clear.
pub const ENTER: &str = "\x1b[?1049h\x1b[?25l\x1b[2J";
/// Reset colours, show the cursor, leave the alternate screen.
pub const LEAVE: &str = "\x1b[0m\x1b[?25h\x1b[?1049l";

/// A terminal's size in text cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TermSize {
    pub cols: usize,
    pub rows: usize,
}

impl TermSize {
    /// The size of the terminal on stdout; failing that (stdout is a pipe)
    /// `$COLUMNS` × `$LINES`, as shells and curses read them; failing that
    /// 80 × 24.
    pub fn of_stdout() -> Self {
        let mut ws = libc::winsize {
            ws_row: 0,
            ws_col: 0,
            ws_xpixel: 0,
            ws_ypixel: 0,
        };
        // SAFETY: TIOCGWINSZ writes one `winsize` into the struct we own;
        // on a non-terminal it fails and writes nothing.
        let r = unsafe { libc::ioctl(libc::STDOUT_FILENO, libc::TIOCGWINSZ, &mut ws) };
        if r == 0 && ws.ws_col > 0 && ws.ws_row > 0 {
            return Self {
                cols: ws.ws_col.into(),
                rows: ws.ws_row.into(),
            };
        }
        let env = |name: &str| {
            std::env::var(name)
                .ok()
                .and_then(|v| v.trim().parse::<usize>().ok())
                .filter(|&n| n > 0)
        };
        Self {
            cols: env("COLUMNS").unwrap_or(80),
            rows: env("LINES").unwrap_or(24),
        }
    }
}

/// How one grid is shown in a terminal: each panel is `width` columns by
/// `height` pixel rows (half text rows), `scale` pixels per grid cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub width: usize,
    pub height: usize,
    pub scale: f64,
}

impl Fit {
    /// The largest picture of `grid` that fits `size`: the smallest
    /// terminal it would fit is the error otherwise.
    pub fn new(grid: &GridSpec, size: TermSize) -> Result<Self, TermSize> {
        let (w, h) = (grid.width as f64, grid.height as f64);
        let across = size.cols.saturating_sub(2 * GAP) as f64 / (3.0 * w);
        let down = 2.0 * size.rows.saturating_sub(CHROME_ROWS) as f64 / h;
        let mut scale = across.min(down);
        if scale >= 1.0 {
            // Whole pixels per cell: crisp, every cell the same size.
            scale = scale.floor();
        }
        let fit = Self {
            width: (w * scale).floor() as usize,
            height: (h * scale).floor() as usize,
            scale,
        };
        let min_scale = MIN_PANEL as f64 / w;
        let legend = legend_width(grid, min_scale.max(scale));
        if fit.width < MIN_PANEL || fit.height == 0 || size.cols < legend {
            let height = (h * min_scale).ceil() as usize;
            return Err(TermSize {
                cols: (3 * MIN_PANEL + 2 * GAP).max(legend_width(grid, min_scale)),
                rows: CHROME_ROWS + height.div_ceil(2),
            });
        }
        Ok(fit)
    }

    /// The grid cells pixel `p` of a side of `pixels` covers, of `cells`.
    fn covers(p: usize, pixels: usize, cells: usize) -> std::ops::Range<usize> {
        let start = p * cells / pixels;
        start..((p + 1) * cells).div_ceil(pixels).clamp(start + 1, cells)
    }

    /// The colour of pixel `(row, col)` of a panel: its cell's, or the
    /// brightest of the cells it covers.
    fn colour(&self, grid: &GridSpec, panel: &Panel, row: usize, col: usize) -> Rgb {
        let mut best: Option<Rgb> = None;
        for r in Self::covers(row, self.height, grid.height) {
            for c in Self::covers(col, self.width, grid.width) {
                let colour = panel.colour(grid.index(r, c)).unwrap_or(NO_DATA);
                let bright = |c: Rgb| c.iter().map(|&v| u32::from(v)).sum::<u32>();
                if best.is_none_or(|b| bright(colour) > bright(b)) {
                    best = Some(colour);
                }
            }
        }
        best.unwrap_or(NO_DATA)
    }
}

/// The legend line: each colour's swatch and words, then the scale bar
/// `├──┤ N m`; returns its width in columns.
fn legend(grid: &GridSpec, scale: f64, out: &mut String, pen: &mut Pen) -> usize {
    let mut width = 0;
    for (colour, words) in LEGEND {
        pen.fg(out, colour);
        out.push(if colour == ROBOT { ROBOT_MARK } else { '■' });
        pen.reset(out);
        let _ = write!(out, "{words} ");
        width += 2 + words.chars().count();
    }
    let (metres, bar) = scale_bar(scale / f64::from(grid.resolution), 4);
    let label = metres_label(metres);
    let _ = write!(out, " ├{}┤ {label}", "─".repeat(bar.saturating_sub(2)));
    width + 1 + bar.max(2) + 1 + label.chars().count()
}

/// The legend line's width at `scale`.
fn legend_width(grid: &GridSpec, scale: f64) -> usize {
    legend(
        grid,
        scale,
        &mut String::new(),
        &mut Pen { fg: None, bg: None },
    )
}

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

/// `text` cut to `cols` characters.
fn cut(text: &str, cols: usize) -> String {
    text.chars().take(cols).collect()
}

/// `text` wrapped at spaces on at most `lines` lines of `cols` characters
/// (a word longer than a line is cut; what does not fit is dropped).
fn wrap(text: &str, cols: usize, lines: usize) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        let len = line.chars().count();
        if len > 0 && len + 1 + word.chars().count() > cols {
            out.push(std::mem::take(&mut line));
            if out.len() == lines {
                return out;
            }
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
        line = cut(&line, cols);
    }
    if !line.is_empty() && out.len() < lines {
        out.push(line);
    }
    out
}

/// One frame for a terminal of `size`: the header, the titles, the panels
/// in half blocks, the legend, the status. Starts at the top-left corner,
/// clears each line's remainder and what is below the frame, so it
/// overwrites the previous frame in place; never ends in a line feed (which
/// would scroll a full terminal).
pub fn draw(
    grid: &GridSpec,
    panels: &[Panel; 3],
    header: &str,
    status: &str,
    size: TermSize,
    out: &mut String,
) {
    out.clear();
    let mut pen = Pen { fg: None, bg: None };
    out.push_str("\x1b[H");
    let _ = write!(out, "{}\x1b[K", cut(header, size.cols));
    let fit = match Fit::new(grid, size) {
        Ok(fit) => fit,
        Err(needed) => {
            let _ = write!(
                out,
                "\r\n{}\x1b[K",
                cut(
                    &format!(
                        "terminal {}x{} too small: the view needs {}x{}",
                        size.cols, size.rows, needed.cols, needed.rows
                    ),
                    size.cols
                )
            );
            for line in wrap(status, size.cols, size.rows.saturating_sub(2)) {
                let _ = write!(out, "\r\n{line}\x1b[K");
            }
            out.push_str("\x1b[J");
            return;
        }
    };
    out.push_str("\r\n");
    for (i, title) in TITLES.iter().enumerate() {
        let width = fit.width + if i < 2 { GAP } else { 0 };
        let _ = write!(out, "{title:<width$.width$}");
    }
    out.push_str("\x1b[K");
    let (robot_row, robot_col) = robot_pixel(grid, fit.width, fit.height);
    let middle = fit.height / 4;
    for pair in 0..fit.height.div_ceil(2) {
        out.push_str("\r\n");
        let (upper, lower) = (2 * pair, 2 * pair + 1);
        for (i, panel) in panels.iter().enumerate() {
            let message: Option<Vec<char>> = match panel {
                Panel::Missing(why) if pair == middle => {
                    Some(cut(why, fit.width).chars().collect())
                }
                _ => None,
            };
            for col in 0..fit.width {
                if let Some(text) = &message {
                    // A missing panel's reason, written across its middle row.
                    let start = fit.width.saturating_sub(text.len()) / 2;
                    if let Some(&ch) = col.checked_sub(start).and_then(|j| text.get(j)) {
                        pen.fg(out, [255; 3]);
                        pen.bg(out, NO_DATA);
                        out.push(ch);
                        continue;
                    }
                }
                let top = fit.colour(grid, panel, upper, col);
                let bottom = (lower < fit.height).then(|| fit.colour(grid, panel, lower, col));
                if col == robot_col && robot_row / 2 == pair {
                    // The robot's marker over the colour of its other half.
                    let under = if robot_row == upper {
                        bottom
                    } else {
                        Some(top)
                    };
                    pen.fg(out, ROBOT);
                    pen.bg(out, under.unwrap_or(NO_DATA));
                    out.push(ROBOT_MARK);
                    continue;
                }
                pen.fg(out, top);
                match bottom {
                    Some(bottom) => pen.bg(out, bottom),
                    // Odd height: the last row's lower half is the terminal's own.
                    None if pen.bg.is_some() => {
                        out.push_str("\x1b[49m");
                        pen.bg = None;
                    }
                    None => {}
                }
                out.push('▀');
            }
            pen.reset(out);
            if i < 2 {
                out.push_str(&" ".repeat(GAP));
            }
        }
        out.push_str("\x1b[K");
    }
    out.push_str("\r\n");
    legend(grid, fit.scale, out, &mut pen);
    out.push_str("\x1b[K");
    for line in wrap(status, size.cols, STATUS_ROWS) {
        let _ = write!(out, "\r\n{line}\x1b[K");
    }
    out.push_str("\x1b[J");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::panels::{SEEN_OCCUPIED, UNSEEN};
    use common::grid::Observation;

    /// The frame's lines as a terminal shows them: escape codes dropped.
    fn visible_lines(frame: &str) -> Vec<String> {
        let mut text = String::new();
        let mut chars = frame.chars();
        while let Some(c) = chars.next() {
            if c == '\x1b' {
                // CSI: ESC [ parameters… final byte (@..~).
                chars.next();
                for c in chars.by_ref() {
                    if ('@'..='~').contains(&c) {
                        break;
                    }
                }
            } else {
                text.push(c);
            }
        }
        text.split("\r\n").map(str::to_string).collect()
    }

    fn draw_at(grid: &GridSpec, size: TermSize) -> String {
        let obs = Observation::empty(grid);
        let p = vec![0.25; grid.cells()];
        let truth = vec![0u8; grid.cells()];
        let panels = [
            Panel::Observation(&obs),
            Panel::Prediction(&p),
            Panel::Truth(&truth),
        ];
        let status = "seq=12345 frames=12345 gaps=0 weights=v3 compute_ms=2.35 age_ms=3.21 \
                      occluded_f1=0.512 window=100 truth=yes  bad_scans=0  (Ctrl-C quits)";
        let mut out = String::new();
        draw(
            grid,
            &panels,
            "deeptrack view: instance robot7",
            status,
            size,
            &mut out,
        );
        out
    }

    /// Every line fits the terminal's width and the frame its height, for
    /// both worlds' grids, in small and large terminals.
    #[test]
    fn the_frame_fits_80x24_and_200x60() {
        for grid in [GridSpec::default(), simulator::PEOPLE_INDOOR_GRID] {
            for (cols, rows) in [(80, 24), (200, 60)] {
                let size = TermSize { cols, rows };
                let frame = draw_at(&grid, size);
                let lines = visible_lines(&frame);
                assert!(lines.len() <= rows, "{cols}x{rows}: {} lines", lines.len());
                for line in &lines {
                    assert!(line.chars().count() <= cols, "{cols}x{rows}: {line:?}");
                }
                let fit = Fit::new(&grid, size).unwrap();
                // The panels use the room there is: a third of the width or
                // all the rows left, whichever is tighter, within a cell.
                let across = ((cols - 2 * GAP) / 3) as f64;
                let down = (2 * (rows - CHROME_ROWS)) as f64;
                let next = if fit.scale >= 1.0 {
                    fit.scale + 1.0
                } else {
                    fit.scale * 1.05
                };
                assert!(
                    grid.width as f64 * next > across || grid.height as f64 * next > down,
                    "{cols}x{rows}: {fit:?}"
                );
                assert!(lines[1].starts_with("observation"), "{lines:?}");
                assert!(
                    lines
                        .iter()
                        .any(|l| l.contains("robot") && l.contains(" m"))
                );
                // One robot marker per panel.
                assert_eq!(frame.matches(ROBOT_MARK).count(), 3 + 1, "{cols}x{rows}");
                assert!(
                    lines.last().unwrap().ends_with("(Ctrl-C quits)"),
                    "{lines:?}"
                );
            }
        }
    }

    #[test]
    fn a_terminal_too_small_is_told_the_size_needed() {
        let grid = GridSpec::default();
        let needed = Fit::new(&grid, TermSize { cols: 30, rows: 10 }).unwrap_err();
        assert!(Fit::new(&grid, needed).is_ok(), "{needed:?}");
        let frame = draw_at(&grid, TermSize { cols: 30, rows: 10 });
        let lines = visible_lines(&frame);
        assert!(
            lines[1].starts_with("terminal 30x10 too small"),
            "{lines:?}"
        );
        assert!(lines.iter().all(|l| l.chars().count() <= 30), "{lines:?}");
        assert!(!frame.contains('▀'));
    }

    #[test]
    fn two_grid_rows_share_one_text_row_and_the_robot_is_marked() {
        let grid = GridSpec {
            width: 14,
            height: 3,
            resolution: 1.0,
            robot_row: 2,
            robot_col: 6,
        };
        let mut obs = Observation::empty(&grid);
        obs.visible_mut()[[0, 0]] = 1.0;
        obs.occupied_mut()[[0, 0]] = 1.0;
        let mut p = vec![0.0; grid.cells()];
        p[1] = 1.0;
        let panels = [
            Panel::Observation(&obs),
            Panel::Prediction(&p),
            Panel::Missing("no truth"),
        ];
        // Exactly one pixel per cell: 3 × 14 + 2 gaps wide.
        let size = TermSize { cols: 80, rows: 7 };
        assert_eq!(Fit::new(&grid, size).unwrap().scale, 1.0);
        let mut out = String::new();
        draw(&grid, &panels, "HEAD", "STATUS", size, &mut out);
        let lines: Vec<&str> = out.split("\r\n").collect();
        // Header, titles, ceil(3 / 2) = 2 block rows, legend, status.
        assert_eq!(lines.len(), 6, "{lines:#?}");
        assert!(lines[0].contains("HEAD"));
        assert!(lines[1].contains("observation") && lines[1].contains("truth"));
        assert!(lines[5].starts_with("STATUS"));
        // 3 panels × 14 columns of half blocks on each row, except where the
        // missing panel's reason is written (its middle row) and the robot
        // (row 2: the second text row) is marked in the two panels that
        // have data and the missing one.
        assert_eq!(lines[2].matches('▀').count(), 42 - 8, "{:?}", lines[2]);
        assert!(lines[2].contains("no truth"));
        assert_eq!(lines[3].matches('▀').count(), 42 - 3, "{:?}", lines[3]);
        assert_eq!(lines[3].matches(ROBOT_MARK).count(), 3);
        let [r, g, b] = ROBOT;
        assert!(lines[3].contains(&format!("\x1b[38;2;{r};{g};{b}m")));
        // Cell (0, 0) seen occupied over cell (1, 0) unseen.
        let [r, g, b] = SEEN_OCCUPIED;
        let [ur, ug, ub] = UNSEEN;
        assert!(lines[2].contains(&format!("\x1b[38;2;{r};{g};{b}m\x1b[48;2;{ur};{ug};{ub}m▀")));
        // Prediction cell (0, 1) = 1 → white foreground.
        assert!(lines[2].contains("\x1b[38;2;255;255;255m"));
        // The legend names the colours and shows a scale.
        assert!(lines[4].contains("seen free") && lines[4].contains("robot"));
        assert!(
            lines[4].contains("├") && lines[4].contains(" m"),
            "{:?}",
            lines[4]
        );
        assert!(out.ends_with("STATUS\x1b[K\x1b[J"));
    }

    /// Scaling down keeps a one-cell obstacle: the brightest cell wins.
    #[test]
    fn scaling_down_keeps_thin_obstacles() {
        let grid = simulator::PEOPLE_INDOOR_GRID;
        let mut truth = vec![0u8; grid.cells()];
        truth[grid.index(11, 7)] = 1;
        let fit = Fit::new(&grid, TermSize { cols: 80, rows: 24 }).unwrap();
        assert!(fit.scale < 0.5, "{fit:?}");
        let white = (0..fit.height)
            .flat_map(|r| (0..fit.width).map(move |c| (r, c)))
            .filter(|&(r, c)| fit.colour(&grid, &Panel::Truth(&truth), r, c) == [255; 3])
            .count();
        assert_eq!(white, 1);
    }

    #[test]
    fn status_text_wraps_at_spaces() {
        assert_eq!(wrap("aa bb cc dd", 5, 2), ["aa bb", "cc dd"]);
        assert_eq!(wrap("aa bb cc dd", 5, 1), ["aa bb"]);
        assert_eq!(wrap("abcdefgh", 3, 2), ["abc"]);
    }
}
