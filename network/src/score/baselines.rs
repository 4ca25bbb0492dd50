//! The two baselines of docs/ARCHITECTURE.md#quality-baselines-and-targets, fed exactly the input the
//! network gets (dropped frames are all-unobserved for them too):
//!
//! * [`ObservationOnly`] — what is seen now and nothing else: `p` is the
//!   occupied channel where the cell is visible, 0 elsewhere. It predicts
//!   nothing in a dropped frame or ahead.
//! * [`LastSeen`] — a memory: each cell keeps the occupied value of the last
//!   frame that saw it, 0 until one does. Ahead (no new input) it holds. On
//!   a moving scanner the memory moves with the scanner's motion (each cell
//!   takes the nearest cell of the previous frame, 0 where it entered the
//!   grid): a fair memory, warped by the same poses as the network.
//!
//! Both output exactly 0 or 1, so their cross-entropy is dominated by the
//! clamp of [`crate::loss::PROBABILITY_EPSILON`]: compare them by F1.

use crate::forward::ShapeError;
use crate::warp::SensorMotion;
use common::grid::{Observation, Occupancy};

use super::predictor::Predictor;

/// Checks that an observation and an occupancy grid have the same cells.
fn check(input: &Observation, out: &Occupancy) -> Result<(), ShapeError> {
    let (h, w) = out.data.dim();
    let (c, ih, iw) = input.data.dim();
    if (c, ih, iw) == (2, h, w) {
        Ok(())
    } else {
        Err(ShapeError {
            what: "observation",
            expected: [h, w, 2],
            found: [ih, iw, c],
        })
    }
}

/// `p = occupied` where visible, 0 elsewhere (the occupied channel is only
/// ever set on visible cells).
#[derive(Debug, Clone, Default)]
pub struct ObservationOnly;

impl Predictor for ObservationOnly {
    fn reset(&mut self) {}

    fn step(&mut self, input: &Observation, out: &mut Occupancy) -> Result<(), ShapeError> {
        check(input, out)?;
        let cells = out.data.len();
        let (visible, occupied) = input.as_slice().split_at(cells);
        for ((p, &v), &o) in out.as_slice_mut().iter_mut().zip(visible).zip(occupied) {
            *p = if v >= 0.5 { o } else { 0.0 };
        }
        Ok(())
    }

    fn forecast(&mut self, out: &mut [Occupancy]) -> Result<(), ShapeError> {
        for occupancy in out {
            occupancy.data.fill(0.0);
        }
        Ok(())
    }
}

/// Each cell keeps the occupied value of the last frame in which it was
/// visible; 0 until then.
#[derive(Debug, Clone)]
pub struct LastSeen {
    memory: Occupancy,
    /// The memory being moved into the new frame.
    spare: Occupancy,
}

impl LastSeen {
    /// An empty memory for `grid`.
    pub fn new(grid: &common::geometry::GridSpec) -> Self {
        Self {
            memory: Occupancy::zeros(grid),
            spare: Occupancy::zeros(grid),
        }
    }
}

impl Predictor for LastSeen {
    fn reset(&mut self) {
        self.memory.data.fill(0.0);
    }

    fn step(&mut self, input: &Observation, out: &mut Occupancy) -> Result<(), ShapeError> {
        check(input, out)?;
        check(input, &self.memory)?;
        let cells = out.data.len();
        let (visible, occupied) = input.as_slice().split_at(cells);
        for ((m, &v), &o) in self
            .memory
            .as_slice_mut()
            .iter_mut()
            .zip(visible)
            .zip(occupied)
        {
            if v >= 0.5 {
                *m = o;
            }
        }
        out.as_slice_mut().copy_from_slice(self.memory.as_slice());
        Ok(())
    }

    fn forecast(&mut self, out: &mut [Occupancy]) -> Result<(), ShapeError> {
        for occupancy in out {
            if occupancy.data.dim() != self.memory.data.dim() {
                let (h, w) = self.memory.data.dim();
                let (fh, fw) = occupancy.data.dim();
                return Err(ShapeError {
                    what: "occupancy",
                    expected: [h, w, 1],
                    found: [fh, fw, 1],
                });
            }
            occupancy.data.assign(&self.memory.data);
        }
        Ok(())
    }

    /// Each cell takes the nearest cell of the previous frame (values stay
    /// exactly 0 or 1), or 0 where it entered the grid.
    fn moved(&mut self, motion: &SensorMotion) {
        let cell_prev_from_cell_now = motion.cell_prev_from_cell_now();
        let (h, w) = self.memory.data.dim();
        for ((r, c), out) in self.spare.data.indexed_iter_mut() {
            let prev =
                cell_prev_from_cell_now.transform_point2(glam::DVec2::new(r as f64, c as f64));
            let (pr, pc) = (prev.x.round(), prev.y.round());
            *out = if pr >= 0.0 && pc >= 0.0 && (pr as usize) < h && (pc as usize) < w {
                self.memory.data[[pr as usize, pc as usize]]
            } else {
                0.0
            };
        }
        std::mem::swap(&mut self.memory, &mut self.spare);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;

    /// A 1×3 grid.
    fn grid() -> GridSpec {
        GridSpec {
            width: 3,
            height: 1,
            resolution: 1.0,
            robot_row: 0,
            robot_col: 1,
        }
    }

    /// An observation from per-cell codes: '.' unseen, 'f' seen free, 'o' seen occupied.
    fn obs(cells: &str) -> Observation {
        let mut o = Observation::empty(&grid());
        for (i, c) in cells.chars().enumerate() {
            let (v, r) = match c {
                '.' => (0.0, 0.0),
                'f' => (1.0, 0.0),
                'o' => (1.0, 1.0),
                _ => panic!("bad code {c}"),
            };
            o.visible_mut()[[0, i]] = v;
            o.occupied_mut()[[0, i]] = r;
        }
        o
    }

    fn run(predictor: &mut dyn Predictor, inputs: &[&str]) -> Vec<Vec<f32>> {
        predictor.reset();
        let mut out = Occupancy::zeros(&grid());
        inputs
            .iter()
            .map(|s| {
                predictor.step(&obs(s), &mut out).unwrap();
                out.as_slice().to_vec()
            })
            .collect()
    }

    #[test]
    fn observation_only_reports_the_current_frame() {
        let outs = run(&mut ObservationOnly, &["o.f", "...", ".o.", "ffo"]);
        assert_eq!(
            outs,
            [
                [1.0, 0.0, 0.0],
                [0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0]
            ]
        );
        let mut ahead = vec![Occupancy::zeros(&grid()); 2];
        ahead[0].data.fill(0.7);
        ObservationOnly.forecast(&mut ahead).unwrap();
        assert!(ahead.iter().all(|a| a.data.iter().all(|&p| p == 0.0)));
    }

    #[test]
    fn last_seen_keeps_each_cells_last_observation() {
        let mut ls = LastSeen::new(&grid());
        let outs = run(&mut ls, &["o..", "...", "fo.", ".fo", "..."]);
        assert_eq!(
            outs,
            [
                [1.0, 0.0, 0.0], // cell 0 seen occupied
                [1.0, 0.0, 0.0], // dropped frame: memory holds
                [0.0, 1.0, 0.0], // cell 0 seen free, cell 1 occupied
                [0.0, 0.0, 1.0], // cell 0 unseen keeps 0; 1 freed; 2 occupied
                [0.0, 0.0, 1.0],
            ]
        );
        let mut ahead = vec![Occupancy::zeros(&grid()); 3];
        ls.forecast(&mut ahead).unwrap();
        assert!(ahead.iter().all(|a| a.as_slice() == [0.0, 0.0, 1.0]));
        // Forecasting did not change the memory; a reset clears it.
        let mut out = Occupancy::zeros(&grid());
        ls.step(&obs("..."), &mut out).unwrap();
        assert_eq!(out.as_slice(), [0.0, 0.0, 1.0]);
        ls.reset();
        ls.step(&obs("..."), &mut out).unwrap();
        assert_eq!(out.as_slice(), [0.0, 0.0, 0.0]);
    }

    #[test]
    fn a_grid_of_another_size_is_refused() {
        let other = GridSpec { width: 4, ..grid() };
        let mut out = Occupancy::zeros(&other);
        assert!(ObservationOnly.step(&obs("..."), &mut out).is_err());
        assert!(LastSeen::new(&grid()).step(&obs("..."), &mut out).is_err());
        assert!(
            LastSeen::new(&grid())
                .forecast(&mut [Occupancy::zeros(&other)])
                .is_err()
        );
    }

    #[test]
    fn last_seen_moves_its_memory_with_the_scanner() {
        let mut last = LastSeen::new(&grid());
        let outs = run(&mut last, &["oof"]);
        assert_eq!(outs, [[1.0, 1.0, 0.0]]);
        // The scanner moved one cell towards column 0: what is now column c
        // was column c − 1; column 0 entered the grid.
        let motion = SensorMotion::from_cell_transform(glam::DAffine2::from_translation(
            glam::DVec2::new(0.0, -1.0),
        ))
        .unwrap();
        last.moved(&motion);
        let mut out = Occupancy::zeros(&grid());
        last.step(&obs("..."), &mut out).unwrap();
        assert_eq!(out.as_slice(), [0.0, 1.0, 1.0]);
        // A sub-cell motion takes the nearest cell: values stay 0 or 1.
        let motion = SensorMotion::from_cell_transform(glam::DAffine2::from_translation(
            glam::DVec2::new(0.0, 0.4),
        ))
        .unwrap();
        last.moved(&motion);
        last.step(&obs("..."), &mut out).unwrap();
        assert_eq!(out.as_slice(), [0.0, 1.0, 1.0]);
    }
}
