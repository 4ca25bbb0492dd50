//! What the live view knows: the last few messages of each stream, matched
//! by the scan they belong to, and the live F1 on occluded cells. Pure
//! bookkeeping, independent of iceoryx2 and of the terminal.
//!
//! Messages of the three streams arrive in any order (the filter answers a
//! scan after the simulator has published its truth, usually). Each stream
//! keeps a short [`Ring`] keyed by the scan's `(seq, stamp_ns)` — the
//! occupancy and truth messages carry both — so a frame is complete as soon
//! as its last part arrives, and a restarted publisher (seq from 0 again)
//! never matches old messages.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use common::geometry::GridSpec;
use common::grid::Observation;

use crate::eval::metrics::Confusion;
use crate::panels::Panel;

/// Identifies one scan: `(seq, stamp_ns)`.
pub type Key = (u64, u64);

/// Messages kept per stream: at 100 Hz, 320 ms of history.
pub const RING: usize = 32;

/// The newest `RING` values of a stream, by key.
#[derive(Debug, Clone)]
pub struct Ring<T> {
    items: VecDeque<(Key, T)>,
}

impl<T> Default for Ring<T> {
    fn default() -> Self {
        Self {
            items: VecDeque::with_capacity(RING),
        }
    }
}

impl<T> Ring<T> {
    /// Adds the newest value, dropping the oldest if full.
    pub fn push(&mut self, key: Key, value: T) {
        if self.items.len() == RING {
            self.items.pop_front();
        }
        self.items.push_back((key, value));
    }

    pub fn get(&self, key: Key) -> Option<&T> {
        self.items
            .iter()
            .rev()
            .find(|(k, _)| *k == key)
            .map(|(_, v)| v)
    }

    pub fn latest(&self) -> Option<(Key, &T)> {
        self.items.back().map(|(k, v)| (*k, v))
    }

    pub fn clear(&mut self) {
        self.items.clear();
    }
}

/// One answer of the filter.
#[derive(Debug, Clone)]
pub struct OccupancyFrame {
    pub probabilities: Vec<f32>,
    pub weights_version: u64,
    pub compute_ns: u64,
    /// From the scan's stamp to this message's arrival here.
    pub age_ns: u64,
    /// Counted in the live F1 already.
    scored: bool,
}

impl OccupancyFrame {
    pub fn new(
        probabilities: Vec<f32>,
        weights_version: u64,
        compute_ns: u64,
        age_ns: u64,
    ) -> Self {
        Self {
            probabilities,
            weights_version,
            compute_ns,
            age_ns,
            scored: false,
        }
    }
}

/// How long after the last truth message the truth panel says "no truth".
pub const TRUTH_TIMEOUT: Duration = Duration::from_secs(1);

/// The view's state.
#[derive(Debug)]
pub struct LiveState {
    grid: GridSpec,
    scans: Ring<Observation>,
    truths: Ring<Vec<u8>>,
    occupancies: Ring<OccupancyFrame>,
    /// Per scored frame, the occluded-cell confusion; newest last.
    window: VecDeque<Confusion>,
    window_len: usize,
    last_truth: Option<Instant>,
    /// Occupancy messages received.
    pub frames: u64,
    /// Occupancy messages missing between received ones (seq gaps).
    pub gaps: u64,
    last_seq: Option<u64>,
    /// Anything changed since the last [`LiveState::take_dirty`].
    dirty: bool,
}

/// What one status line says.
#[derive(Debug, Clone, PartialEq)]
pub struct Status {
    pub seq: Option<u64>,
    pub frames: u64,
    pub gaps: u64,
    pub weights_version: Option<u64>,
    pub compute_ms: Option<f64>,
    pub age_ms: Option<f64>,
    /// Live F1 on occluded cells and the frames it covers; `None` without truth.
    pub occluded_f1: Option<(f64, usize)>,
    pub truth: bool,
}

impl std::fmt::Display for Status {
    /// `key=value` pairs, `-` for unknown values.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
            v.map_or_else(|| "-".to_string(), |v| v.to_string())
        }
        write!(
            f,
            "seq={} frames={} gaps={} weights=v{} compute_ms={} age_ms={} ",
            opt(self.seq),
            self.frames,
            self.gaps,
            opt(self.weights_version),
            opt(self.compute_ms.map(|v| format!("{v:.2}"))),
            opt(self.age_ms.map(|v| format!("{v:.2}"))),
        )?;
        match (self.truth, self.occluded_f1) {
            (true, Some((f1, n))) => write!(f, "occluded_f1={f1:.3} window={n} truth=yes"),
            (true, None) => write!(f, "occluded_f1=- truth=yes"),
            (false, _) => write!(f, "occluded_f1=- truth=none"),
        }
    }
}

/// The frame to show: three panels and whose they are.
pub struct Shown<'a> {
    pub key: Option<Key>,
    pub panels: [Panel<'a>; 3],
}

impl LiveState {
    /// A state for `grid`, with a live F1 over the last `window_len` frames.
    pub fn new(grid: GridSpec, window_len: usize) -> Self {
        Self {
            grid,
            scans: Ring::default(),
            truths: Ring::default(),
            occupancies: Ring::default(),
            window: VecDeque::with_capacity(window_len),
            window_len: window_len.max(1),
            last_truth: None,
            frames: 0,
            gaps: 0,
            last_seq: None,
            dirty: false,
        }
    }

    pub fn grid(&self) -> &GridSpec {
        &self.grid
    }

    /// Switches to another grid, forgetting every message of the old one.
    pub fn set_grid(&mut self, grid: GridSpec) {
        if grid != self.grid {
            self.grid = grid;
            self.scans.clear();
            self.truths.clear();
            self.occupancies.clear();
            self.window.clear();
            self.dirty = true;
        }
    }

    pub fn add_scan(&mut self, key: Key, observation: Observation) {
        self.scans.push(key, observation);
        self.dirty = true;
        self.match_frames();
    }

    pub fn add_truth(&mut self, key: Key, cells: Vec<u8>, now: Instant) {
        self.truths.push(key, cells);
        self.last_truth = Some(now);
        self.dirty = true;
        self.match_frames();
    }

    pub fn add_occupancy(&mut self, key: Key, frame: OccupancyFrame) {
        let seq = key.0;
        if let Some(prev) = self.last_seq
            && seq > prev + 1
        {
            self.gaps += seq - prev - 1;
        }
        self.last_seq = Some(seq);
        self.frames += 1;
        self.occupancies.push(key, frame);
        self.dirty = true;
        self.match_frames();
    }

    /// Whether truth arrived recently.
    pub fn has_truth(&self, now: Instant) -> bool {
        self.last_truth
            .is_some_and(|t| now.saturating_duration_since(t) < TRUTH_TIMEOUT)
    }

    /// True once if anything arrived since the last call.
    pub fn take_dirty(&mut self) -> bool {
        std::mem::take(&mut self.dirty)
    }

    /// Scores every answer whose scan and truth are both here.
    fn match_frames(&mut self) {
        let cells = self.grid.cells();
        for (key, frame) in self.occupancies.items.iter_mut() {
            if frame.scored {
                continue;
            }
            let (Some(obs), Some(truth)) = (self.scans.get(*key), self.truths.get(*key)) else {
                continue;
            };
            let visible = &obs.as_slice()[..cells];
            let mut c = Confusion::default();
            for ((&p, &y), &v) in frame.probabilities.iter().zip(truth).zip(visible) {
                if v < 0.5 {
                    c.add(p >= 0.5, y != 0);
                }
            }
            if self.window.len() == self.window_len {
                self.window.pop_front();
            }
            self.window.push_back(c);
            frame.scored = true;
        }
    }

    /// F1 on occluded cells over the window, and how many frames it covers.
    pub fn occluded_f1(&self) -> Option<(f64, usize)> {
        if self.window.is_empty() {
            return None;
        }
        let mut total = Confusion::default();
        for c in &self.window {
            total.merge(c);
        }
        Some((total.f1(), self.window.len()))
    }

    /// The newest complete frame: the newest answer whose scan is here (and
    /// its truth, while truth is arriving); failing that the newest answer,
    /// or without answers the newest scan.
    pub fn shown(&self, now: Instant) -> Shown<'_> {
        let truth_expected = self.has_truth(now);
        let complete = self.occupancies.items.iter().rev().find(|(key, _)| {
            self.scans.get(*key).is_some() && (!truth_expected || self.truths.get(*key).is_some())
        });
        let (key, prediction) = match complete.or(self.occupancies.items.back()) {
            Some((key, frame)) => (Some(*key), Panel::Prediction(&frame.probabilities)),
            None => (
                self.scans.latest().map(|(k, _)| k),
                Panel::Missing("no occupancy"),
            ),
        };
        let observation = key
            .and_then(|k| self.scans.get(k))
            .or_else(|| self.scans.latest().map(|(_, o)| o))
            .map_or(Panel::Missing("no scan"), Panel::Observation);
        let truth = if truth_expected {
            key.and_then(|k| self.truths.get(k))
                .or_else(|| self.truths.latest().map(|(_, t)| t))
                .map_or(Panel::Missing("no truth"), |t| Panel::Truth(t))
        } else {
            Panel::Missing("no truth")
        };
        Shown {
            key,
            panels: [observation, prediction, truth],
        }
    }

    /// The status line's figures.
    pub fn status(&self, now: Instant) -> Status {
        let latest = self.occupancies.latest();
        Status {
            seq: latest.map(|(k, _)| k.0),
            frames: self.frames,
            gaps: self.gaps,
            weights_version: latest.map(|(_, f)| f.weights_version),
            compute_ms: latest.map(|(_, f)| f.compute_ns as f64 / 1e6),
            age_ms: latest.map(|(_, f)| f.age_ns as f64 / 1e6),
            occluded_f1: self.occluded_f1(),
            truth: self.has_truth(now),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> GridSpec {
        GridSpec {
            width: 3,
            height: 1,
            resolution: 1.0,
            robot_row: 0,
            robot_col: 1,
        }
    }

    /// Cell 0 visible, cells 1 and 2 occluded.
    fn scan() -> Observation {
        let mut o = Observation::empty(&grid());
        o.visible_mut()[[0, 0]] = 1.0;
        o
    }

    fn answer(p: [f32; 3]) -> OccupancyFrame {
        OccupancyFrame::new(p.to_vec(), 2, 500_000, 1_000_000)
    }

    #[test]
    fn frames_match_in_any_arrival_order_and_score_occluded_cells() {
        let now = Instant::now();
        let mut s = LiveState::new(grid(), 10);
        // Frame 1: truth last. Occluded cells 1, 2: p .9/.1 vs truth 1/1 → tp, fn.
        s.add_scan((1, 100), scan());
        s.add_occupancy((1, 100), answer([0.9, 0.9, 0.1]));
        assert_eq!(s.occluded_f1(), None);
        s.add_truth((1, 100), vec![0, 1, 1], now);
        assert_eq!(s.occluded_f1(), Some((2.0 / 3.0, 1)));
        // Frame 2: occupancy last; occluded: p .9/.9 vs 0/1 → fp, tp.
        s.add_truth((2, 200), vec![1, 0, 1], now);
        s.add_scan((2, 200), scan());
        s.add_occupancy((2, 200), answer([0.0, 0.9, 0.9]));
        // Total tp 2, fp 1, fn 1 → F1 = 4/6.
        assert_eq!(s.occluded_f1(), Some((4.0 / 6.0, 2)));
        // A message with the same seq but another stamp (a restarted
        // publisher) does not match.
        s.add_truth((2, 999), vec![0, 0, 0], now);
        assert_eq!(s.occluded_f1().unwrap().1, 2);
        let status = s.status(now);
        assert_eq!(status.seq, Some(2));
        assert_eq!(status.frames, 2);
        assert_eq!(status.weights_version, Some(2));
        assert_eq!(status.compute_ms, Some(0.5));
        assert!(
            status
                .to_string()
                .contains("occluded_f1=0.667 window=2 truth=yes"),
            "{status}"
        );
    }

    #[test]
    fn the_window_keeps_the_newest_frames_and_gaps_are_counted() {
        let now = Instant::now();
        let mut s = LiveState::new(grid(), 2);
        for (seq, p) in [(1, 0.9), (2, 0.0), (5, 0.0)] {
            let key = (seq, seq * 10);
            s.add_scan(key, scan());
            s.add_truth(key, vec![0, 1, 1], now);
            s.add_occupancy(key, answer([0.0, p, p]));
        }
        // Frames 2 and 5 predict nothing: F1 0 over the window of 2.
        assert_eq!(s.occluded_f1(), Some((0.0, 2)));
        assert_eq!(s.gaps, 2);
    }

    #[test]
    fn without_truth_the_truth_panel_says_so() {
        let now = Instant::now();
        let mut s = LiveState::new(grid(), 10);
        assert!(matches!(s.shown(now).panels[0], Panel::Missing("no scan")));
        s.add_scan((1, 10), scan());
        let shown = s.shown(now);
        assert!(matches!(shown.panels[0], Panel::Observation(_)));
        assert!(matches!(shown.panels[1], Panel::Missing("no occupancy")));
        s.add_occupancy((1, 10), answer([0.0; 3]));
        let shown = s.shown(now);
        assert_eq!(shown.key, Some((1, 10)));
        assert!(matches!(shown.panels[1], Panel::Prediction(_)));
        assert!(matches!(shown.panels[2], Panel::Missing("no truth")));
        let status = s.status(now);
        assert!(!status.truth);
        assert!(status.to_string().ends_with("occluded_f1=- truth=none"));
        // Truth that stopped arriving a while ago no longer counts.
        s.add_truth((1, 10), vec![0; 3], now);
        assert!(s.has_truth(now));
        assert!(!s.has_truth(now + TRUTH_TIMEOUT));
    }

    #[test]
    fn the_shown_frame_is_the_newest_complete_one() {
        let now = Instant::now();
        let mut s = LiveState::new(grid(), 10);
        s.add_scan((1, 10), scan());
        s.add_truth((1, 10), vec![0; 3], now);
        s.add_occupancy((1, 10), answer([0.0; 3]));
        // Frame 2's answer is here but not its truth yet: keep showing frame 1.
        s.add_scan((2, 20), scan());
        s.add_occupancy((2, 20), answer([0.0; 3]));
        assert_eq!(s.shown(now).key, Some((1, 10)));
        s.add_truth((2, 20), vec![0; 3], now);
        assert_eq!(s.shown(now).key, Some((2, 20)));
    }
}
