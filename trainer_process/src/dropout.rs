//! Observation dropout, the paper's unsupervised training signal: parts of
//! the input sequence are blanked (set to unobserved {0, 0}) while the loss
//! still compares `p_t` with the *un-dropped* observation, so the network
//! must carry what it saw through the blanks to be right.
//!
//! * [`DropoutSchedule::Periodic`] — the official code's schedule: `shown`
//!   frames shown, then `blanked` frames blanked, repeating (10/10 by default).
//! * [`DropoutSchedule::Random`] — the paper's: whole frames blanked in blocks
//!   of random length ("temporally"), and within shown frames random square
//!   patches of cells set to unobserved ("spatially").
//!
//! A schedule draws one [`DropoutMasks`] per sequence from the trainer's
//! seeded RNG; [`DropoutMasks::apply`] turns a raw observation into the
//! network's input.

use common::grid::Observation;
use rand::Rng;
use thiserror::Error;

/// Which frames and cells of a sequence the network is shown.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DropoutSchedule {
    /// Every frame shown: no dropout (supervised training, or a baseline).
    None,
    /// The official schedule: in each cycle of `shown + blanked` frames the
    /// first `shown` are shown and the rest blanked; frame `t` is at position
    /// `(t + phase) mod (shown + blanked)` of its cycle.
    Periodic {
        shown: usize,
        blanked: usize,
        phase: usize,
    },
    /// The paper's random temporal and spatial dropout.
    Random(RandomDropout),
}

impl DropoutSchedule {
    /// The official code's schedule: frames 0–9 shown, 10–19 blanked, …
    pub const OFFICIAL: Self = Self::Periodic {
        shown: 10,
        blanked: 10,
        phase: 0,
    };
}

/// Parameters of [`DropoutSchedule::Random`].
///
/// Temporally, a sequence starts shown (the filter must see something before
/// it can carry it); each shown frame is followed by a blanked block with
/// probability `q`, and a block lasts a uniformly random `block_min..=block_max` frames.
/// With mean block length `L`, `q = f / (L·(1 − f))` makes the long-run
/// fraction of blanked frames `f = blanked_fraction`. Spatially, every shown
/// frame is tiled with `patch_side`-square patches at a random offset and each
/// patch is dropped with probability `spatial_fraction`, so that fraction of
/// its cells is dropped on average.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RandomDropout {
    /// Long-run fraction of frames blanked entirely, `0 ≤ f < 1`.
    pub blanked_fraction: f32,
    /// Shortest blanked block, frames (≥ 1).
    pub block_min: usize,
    /// Longest blanked block, frames (≥ `block_min`).
    pub block_max: usize,
    /// Expected fraction of cells dropped in a shown frame, `0 ≤ s ≤ 1`.
    pub spatial_fraction: f32,
    /// Side of the dropped square patches, cells (≥ 1; 1 drops single cells).
    pub patch_side: usize,
}

impl Default for RandomDropout {
    /// Half the frames blanked in blocks of 5–15 (the official schedule's
    /// average blank of 10 and its 50% share, with random timing), and 10%
    /// of the cells of shown frames dropped in 3×3 patches.
    fn default() -> Self {
        Self {
            blanked_fraction: 0.5,
            block_min: 5,
            block_max: 15,
            spatial_fraction: 0.1,
            patch_side: 3,
        }
    }
}

impl RandomDropout {
    fn mean_block(&self) -> f64 {
        (self.block_min + self.block_max) as f64 / 2.0
    }

    /// Probability that a shown frame starts a blanked block.
    fn block_start_probability(&self) -> f64 {
        let f = f64::from(self.blanked_fraction);
        f / (self.mean_block() * (1.0 - f))
    }
}

/// Why a [`DropoutSchedule`] is unusable.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DropoutConfigError {
    /// A periodic schedule with no shown frames never shows the network anything.
    #[error("Unable to use a periodic dropout schedule since it shows no frames (shown = 0)")]
    NothingShown,
    /// A blanked fraction outside `0 ≤ f < 1`, or not finite.
    #[error("Unable to blank a fraction {0} of the frames since it must be in [0, 1)")]
    BadBlankedFraction(f32),
    /// A spatial fraction outside `0 ≤ s ≤ 1`, or not finite.
    #[error("Unable to drop a fraction {0} of the cells since it must be in [0, 1]")]
    BadSpatialFraction(f32),
    /// Block lengths that are zero or in the wrong order.
    #[error(
        "Unable to draw blanked blocks of {min}..={max} frames since 1 <= min <= max is required"
    )]
    BadBlockLength { min: usize, max: usize },
    /// Blocks too short for the requested fraction: even blanking after every
    /// shown frame would not reach it.
    #[error(
        "Unable to blank a fraction {fraction} of the frames with blocks of {min}..={max} frames since at most {max_fraction:.3} is reachable"
    )]
    FractionUnreachable {
        fraction: f32,
        min: usize,
        max: usize,
        max_fraction: f64,
    },
    /// A zero patch side.
    #[error("Unable to drop patches of side 0 since the side must be at least 1 cell")]
    BadPatchSide,
}

impl DropoutSchedule {
    /// Checks the parameters; [`DropoutMasks::draw`] relies on it.
    pub fn validate(&self) -> Result<(), DropoutConfigError> {
        match *self {
            Self::None => Ok(()),
            Self::Periodic { shown, .. } => {
                if shown == 0 {
                    Err(DropoutConfigError::NothingShown)
                } else {
                    Ok(())
                }
            }
            Self::Random(r) => {
                if !(0.0..1.0).contains(&r.blanked_fraction) {
                    return Err(DropoutConfigError::BadBlankedFraction(r.blanked_fraction));
                }
                if !(0.0..=1.0).contains(&r.spatial_fraction) {
                    return Err(DropoutConfigError::BadSpatialFraction(r.spatial_fraction));
                }
                if r.block_min == 0 || r.block_min > r.block_max {
                    return Err(DropoutConfigError::BadBlockLength {
                        min: r.block_min,
                        max: r.block_max,
                    });
                }
                if r.patch_side == 0 {
                    return Err(DropoutConfigError::BadPatchSide);
                }
                if r.block_start_probability() > 1.0 {
                    let l = r.mean_block();
                    return Err(DropoutConfigError::FractionUnreachable {
                        fraction: r.blanked_fraction,
                        min: r.block_min,
                        max: r.block_max,
                        max_fraction: l / (1.0 + l),
                    });
                }
                Ok(())
            }
        }
    }
}

/// What one step's input keeps of its raw observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameMask {
    /// The whole observation.
    Shown,
    /// Nothing: every cell unobserved.
    Blanked,
    /// The cells whose keep value is 1 (see [`DropoutMasks::keep`]).
    Partial,
}

/// The dropout of one sequence: a [`FrameMask`] per step and, for
/// [`FrameMask::Partial`] steps, a per-cell keep value (1 kept, 0 dropped).
/// Buffers grow to the longest sequence drawn and are reused afterwards, so
/// drawing allocates nothing after warm-up.
#[derive(Debug, Clone, PartialEq)]
pub struct DropoutMasks {
    cells: usize,
    width: usize,
    frames: Vec<FrameMask>,
    keep: Vec<f32>,
}

impl DropoutMasks {
    /// Empty masks for a `height × width` grid.
    pub fn new(height: usize, width: usize) -> Self {
        Self {
            cells: height * width,
            width,
            frames: Vec::new(),
            keep: Vec::new(),
        }
    }

    /// Number of steps drawn.
    pub fn steps(&self) -> usize {
        self.frames.len()
    }

    /// The mask of every step.
    pub fn frames(&self) -> &[FrameMask] {
        &self.frames
    }

    /// The per-cell keep values of `step` (meaningful for
    /// [`FrameMask::Partial`]; all 1 for shown, all 0 for blanked steps).
    pub fn keep(&self, step: usize) -> &[f32] {
        &self.keep[step * self.cells..(step + 1) * self.cells]
    }

    /// Draws the masks of a `steps`-long sequence. `schedule` must have
    /// passed [`DropoutSchedule::validate`].
    pub fn draw<R: Rng>(&mut self, schedule: &DropoutSchedule, steps: usize, rng: &mut R) {
        self.frames.clear();
        self.keep.resize(steps * self.cells, 1.0);
        match *schedule {
            DropoutSchedule::None => self.frames.resize(steps, FrameMask::Shown),
            DropoutSchedule::Periodic {
                shown,
                blanked,
                phase,
            } => self.frames.extend((0..steps).map(|t| {
                if (t + phase) % (shown + blanked) < shown {
                    FrameMask::Shown
                } else {
                    FrameMask::Blanked
                }
            })),
            DropoutSchedule::Random(r) => self.draw_random(&r, steps, rng),
        }
        for t in 0..steps {
            let value = match self.frames[t] {
                FrameMask::Shown => 1.0,
                FrameMask::Blanked => 0.0,
                FrameMask::Partial => continue,
            };
            self.keep[t * self.cells..(t + 1) * self.cells].fill(value);
        }
    }

    fn draw_random<R: Rng>(&mut self, r: &RandomDropout, steps: usize, rng: &mut R) {
        let start = r.block_start_probability();
        let mut blank_left = 0usize;
        for t in 0..steps {
            if blank_left > 0 {
                blank_left -= 1;
                self.frames.push(FrameMask::Blanked);
                continue;
            }
            if r.spatial_fraction > 0.0 {
                self.frames.push(FrameMask::Partial);
                self.draw_patches(t, r, rng);
            } else {
                self.frames.push(FrameMask::Shown);
            }
            // Every shown frame may start a block after it, so blocks are
            // always separated by at least one shown frame.
            if rng.random_bool(start) {
                blank_left = rng.random_range(r.block_min..=r.block_max);
            }
        }
    }

    /// Tiles step `t` with `patch_side` squares at a random offset and drops
    /// each with probability `spatial_fraction`.
    fn draw_patches<R: Rng>(&mut self, t: usize, r: &RandomDropout, rng: &mut R) {
        let side = r.patch_side;
        let (height, width) = (self.cells / self.width, self.width);
        let (oy, ox) = (rng.random_range(0..side), rng.random_range(0..side));
        let keep = &mut self.keep[t * self.cells..(t + 1) * self.cells];
        keep.fill(1.0);
        let p = f64::from(r.spatial_fraction);
        // Patch rows/columns start at −offset so that the grid edge is not
        // always a patch edge.
        let mut py = -(oy as isize);
        while py < height as isize {
            let mut px = -(ox as isize);
            while px < width as isize {
                if rng.random_bool(p) {
                    let rows = py.max(0) as usize..((py + side as isize) as usize).min(height);
                    let cols = px.max(0) as usize..((px + side as isize) as usize).min(width);
                    for y in rows {
                        keep[y * width + cols.start..y * width + cols.end].fill(0.0);
                    }
                }
                px += side as isize;
            }
            py += side as isize;
        }
    }

    /// Writes the network's input for `step`: the raw observation where kept,
    /// unobserved {0, 0} where dropped. `raw` and `input` must have this
    /// mask's grid.
    pub fn apply(&self, step: usize, raw: &Observation, input: &mut Observation) {
        let (src, dst) = (raw.as_slice(), input.as_slice_mut());
        assert_eq!(src.len(), 2 * self.cells, "raw observation grid");
        assert_eq!(dst.len(), 2 * self.cells, "input observation grid");
        match self.frames[step] {
            FrameMask::Shown => dst.copy_from_slice(src),
            FrameMask::Blanked => dst.fill(0.0),
            FrameMask::Partial => {
                let keep = self.keep(step);
                for (d, s) in dst
                    .chunks_exact_mut(self.cells)
                    .zip(src.chunks_exact(self.cells))
                {
                    for ((d, &s), &k) in d.iter_mut().zip(s).zip(keep) {
                        *d = s * k;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn draw(schedule: &DropoutSchedule, steps: usize, seed: u64) -> DropoutMasks {
        schedule.validate().unwrap();
        let mut m = DropoutMasks::new(8, 9);
        m.draw(schedule, steps, &mut Pcg64Mcg::seed_from_u64(seed));
        m
    }

    #[test]
    fn official_schedule_shows_ten_then_blanks_ten() {
        let m = draw(&DropoutSchedule::OFFICIAL, 100, 0);
        for (t, f) in m.frames().iter().enumerate() {
            let expected = if (t / 10) % 2 == 0 {
                FrameMask::Shown
            } else {
                FrameMask::Blanked
            };
            assert_eq!(*f, expected, "frame {t}");
            let value = if expected == FrameMask::Shown {
                1.0
            } else {
                0.0
            };
            assert!(m.keep(t).iter().all(|&k| k == value));
        }
    }

    #[test]
    fn periodic_phase_and_lengths_are_honoured() {
        let s = DropoutSchedule::Periodic {
            shown: 3,
            blanked: 2,
            phase: 4,
        };
        let m = draw(&s, 7, 0);
        use FrameMask::{Blanked as B, Shown as S};
        // Positions in the cycle: 4 0 1 2 3 4 0.
        assert_eq!(m.frames(), &[B, S, S, S, B, B, S]);
    }

    #[test]
    fn random_schedule_is_reproducible_per_seed() {
        let s = DropoutSchedule::Random(RandomDropout::default());
        assert_eq!(draw(&s, 200, 5), draw(&s, 200, 5));
        assert_ne!(draw(&s, 200, 5), draw(&s, 200, 6));
    }

    #[test]
    fn random_schedule_reaches_the_configured_fractions() {
        let r = RandomDropout {
            blanked_fraction: 0.3,
            block_min: 2,
            block_max: 8,
            spatial_fraction: 0.2,
            patch_side: 2,
        };
        let m = draw(&DropoutSchedule::Random(r), 20_000, 11);
        let blanked = m
            .frames()
            .iter()
            .filter(|f| **f == FrameMask::Blanked)
            .count();
        let fraction = blanked as f64 / 20_000.0;
        assert!((fraction - 0.3).abs() < 0.02, "blanked fraction {fraction}");
        // Blocks have the configured lengths.
        let mut run = 0;
        for f in m.frames().iter().chain([&FrameMask::Shown]) {
            if *f == FrameMask::Blanked {
                run += 1;
            } else if run > 0 {
                assert!((2..=8).contains(&run), "block of {run}");
                run = 0;
            }
        }
        // The first frame is always shown; shown frames drop ≈ 20% of cells.
        assert_ne!(m.frames()[0], FrameMask::Blanked);
        let (mut dropped, mut cells) = (0usize, 0usize);
        for t in 0..m.steps() {
            if m.frames()[t] == FrameMask::Partial {
                dropped += m.keep(t).iter().filter(|&&k| k == 0.0).count();
                cells += m.keep(t).len();
            }
        }
        let spatial = dropped as f64 / cells as f64;
        assert!((spatial - 0.2).abs() < 0.01, "spatial fraction {spatial}");
    }

    #[test]
    fn bad_configurations_are_rejected() {
        let bad = |r: RandomDropout| DropoutSchedule::Random(r).validate().unwrap_err();
        let d = RandomDropout::default();
        assert!(matches!(
            bad(RandomDropout {
                blanked_fraction: 1.0,
                ..d
            }),
            DropoutConfigError::BadBlankedFraction(_)
        ));
        assert!(matches!(
            bad(RandomDropout {
                blanked_fraction: f32::NAN,
                ..d
            }),
            DropoutConfigError::BadBlankedFraction(_)
        ));
        assert!(matches!(
            bad(RandomDropout {
                block_min: 4,
                block_max: 3,
                ..d
            }),
            DropoutConfigError::BadBlockLength { .. }
        ));
        // Blocks of 1 frame can blank at most half the frames.
        assert!(matches!(
            bad(RandomDropout {
                blanked_fraction: 0.6,
                block_min: 1,
                block_max: 1,
                ..d
            }),
            DropoutConfigError::FractionUnreachable { .. }
        ));
        assert!(matches!(
            bad(RandomDropout { patch_side: 0, ..d }),
            DropoutConfigError::BadPatchSide
        ));
        let periodic = DropoutSchedule::Periodic {
            shown: 0,
            blanked: 3,
            phase: 0,
        };
        assert_eq!(periodic.validate(), Err(DropoutConfigError::NothingShown));
    }

    #[test]
    fn apply_blanks_dropped_cells_and_keeps_the_rest() {
        let grid = GridSpec {
            width: 9,
            height: 8,
            robot_row: 7,
            robot_col: 4,
            ..GridSpec::default()
        };
        let mut raw = Observation::empty(&grid);
        raw.as_slice_mut().fill(1.0);
        let r = RandomDropout {
            blanked_fraction: 0.4,
            spatial_fraction: 0.5,
            patch_side: 1,
            ..RandomDropout::default()
        };
        let m = draw(&DropoutSchedule::Random(r), 60, 3);
        let mut input = Observation::empty(&grid);
        let mut saw = [false; 2];
        for t in 0..m.steps() {
            m.apply(t, &raw, &mut input);
            let keep = m.keep(t);
            let (visible, occupied) = input.as_slice().split_at(72);
            assert_eq!(visible, keep, "visible channel, step {t}");
            assert_eq!(occupied, keep, "occupied channel, step {t}");
            saw[0] |= m.frames()[t] == FrameMask::Blanked;
            saw[1] |= m.frames()[t] == FrameMask::Partial;
        }
        assert_eq!(saw, [true, true]);
    }
}
