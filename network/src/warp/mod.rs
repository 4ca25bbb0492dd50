//! Ego-motion compensation of the belief: before a recurrent step, the
//! belief of the previous sensor frame is resampled into the current one,
//! so that a moving scanner's belief stays attached to the world rather
//! than to the robot.
//!
//! # Frames
//! Transforms are named `a_from_b` (they map coordinates in frame `b` to
//! frame `a`), as in [`common::geometry`]:
//!
//! * **odom** — the odometry frame, metres; [`OdometryPose`] is the robot's
//!   pose in it (`odom_from_robot`).
//! * **robot** — metres, ROS convention: origin at the scanner, `+x`
//!   forward, `+y` left, yaw counter-clockwise.
//! * **cell** — fractional `(row, col)` of the grid, cell centres at whole
//!   numbers: `row = robot_row − x / resolution`,
//!   `col = robot_col − y / resolution` (forward points up the grid towards
//!   row 0, left towards column 0; [`GridSpec::robot_from_cell`]).
//!
//! [`SensorMotion`] holds `cell_prev_from_cell_now`: for each cell centre of
//! the current grid, where that world point was in the previous grid, i.e.
//! `cell_from_robot · (odom_from_robot_prev)⁻¹ · odom_from_robot_now ·
//! robot_from_cell`, in `f64` (glam's `DAffine2`).
//!
//! # Resampling
//! Output cell `(r, c)` takes the bilinear interpolation of the previous
//! belief at `p = cell_prev_from_cell_now · (r, c)`, every channel alike.
//! A corner of `p`'s bilinear square that lies outside the previous grid
//! contributes the *initial belief* of the output cell `(r, c)` instead of a
//! previous value: a cell that enters the grid (every corner outside) takes
//! exactly `b_0`'s values, and a cell at the edge blends continuously into
//! them. The map is linear in the previous belief and in `b_0`, so its
//! adjoint (`WarpPlan::warp_adjoint`, the trainer's, behind the `backward`
//! feature) gives the gradient of both.
//!
//! Source coordinates within [`SNAP`] of a whole cell are rounded to it: the
//! composed transform of a whole-cell shift or a quarter turn is only whole
//! up to `f64` rounding (`cos(π/2) ≈ 6e-17`), and without the snap such a
//! motion would blend in neighbours with weights of `1e-16` instead of
//! moving cells exactly. A plan whose cells all copy one source cell copies
//! bit for bit, and the identity (a stationary scanner) is one buffer copy.
//!
//! # From poses to motions
//! [`PoseFollower`] is the one rule, of the filter and of the trainer alike,
//! that turns the scans' poses into each step's [`StepMotion`]: still (no
//! pose, no change), moved, or a jump beyond the [`EgoConfig`] bounds that
//! restarts the belief from `b_0`.
//!
//! # Plan and kernels
//! [`WarpPlan::set`] computes, once per step and without allocating, each
//! output cell's four source pixels and weights and the weight of `b_0`;
//! [`WarpPlan::warp`] and `WarpPlan::warp_adjoint` then apply it to every
//! channel. Beliefs are [`PaddedHwc`] (channels-last), so one output cell is
//! 16 contiguous floats — one zmm or two ymm — and the kernels vectorise
//! along the channels: the grid's width plays no part. The paths follow
//! [`crate::kernels`]: a [`Kernels`] token proves the CPU runs the chosen
//! path; `x86.rs` holds the width-generic SIMD code and its AVX2 and
//! AVX-512 entry points (channel counts that are a multiple of 8; others
//! take the portable code); `portable.rs` is plain Rust; [`mod@reference`] is
//! the `f64` oracle on `[C, H, W]` tensors, computed from the transform
//! alone. The SIMD paths fuse the multiply-adds, the portable one does not;
//! otherwise every path sums in the same order.
//!
//! # Cost
//! Per step of a 16-channel belief (`cargo bench -p network --bench net --
//! warp/`, thread CPU time, medians, AVX2 on a 2-core EPYC shared with a
//! training run): the plan 23.5 µs at 50×50 and 58 µs at 80×80, the warp
//! 9.4 and 23.7 µs (portable 25 and 63 µs), the adjoint 16.9 and 45 µs —
//! beside a 50×50 forward step of 387 µs on the same machine. The plan is
//! scalar `f64` (≈ 9 ns a cell); the warp is bound by its loads.

#[cfg(target_arch = "x86_64")]
mod x86;

mod portable;
mod pose;
pub mod reference;

pub use pose::{EgoConfig, EgoConfigError, PoseFollower, PoseJump, StepMotion};

use glam::{DAffine2, DMat2, DVec2};
use thiserror::Error;

use crate::kernels::{KernelPath, Kernels, PAD, PaddedHwc};
use common::geometry::{GridSpec, GridSpecError};

/// Source coordinates closer than this to a whole cell (in cells) are
/// rounded to it: a micrometre on a 1 m grid, far below any odometry's
/// precision and far above the `f64` rounding of the composed transform
/// (≈ 1e-13 cells on the largest grid).
pub const SNAP: f64 = 1e-6;

/// The robot's pose in the odometry frame (`odom_from_robot`): position in
/// metres, yaw in radians counter-clockwise from the odometry frame's `+x`.
/// The scanner is the robot frame's origin.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OdometryPose {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

impl OdometryPose {
    /// The pose as the transform `odom_from_robot`.
    pub fn odom_from_robot(&self) -> DAffine2 {
        DAffine2::from_angle_translation(self.yaw, DVec2::new(self.x, self.y))
    }

    fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.yaw.is_finite()
    }
}

/// Why a [`SensorMotion`] could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MotionError {
    /// A pose holds NaN or an infinity (a broken odometry message).
    #[error(
        "Unable to compute the sensor motion since the {which} odometry pose (x {x}, y {y}, yaw {yaw}) is not finite"
    )]
    NonFinitePose {
        /// "previous" or "current".
        which: &'static str,
        x: f64,
        y: f64,
        yaw: f64,
    },
    /// The grid geometry is invalid.
    #[error("Unable to compute the sensor motion since the grid is invalid: {0}")]
    BadGrid(#[from] GridSpecError),
    /// A given cell transform holds NaN or an infinity.
    #[error(
        "Unable to use the cell transform {0:?} (matrix by columns, then translation) since it is not finite"
    )]
    NonFiniteTransform([f64; 6]),
}

/// The motion of the scanner between two frames, as the cell-to-cell
/// transform the warp resamples with (see the module docs for the frames).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorMotion {
    cell_prev_from_cell_now: DAffine2,
}

impl SensorMotion {
    /// No motion: every cell maps to itself.
    pub const IDENTITY: Self = Self {
        cell_prev_from_cell_now: DAffine2::IDENTITY,
    };

    /// The motion from the robot's odometry pose at the previous frame to
    /// its pose at the current one, on `grid`.
    ///
    /// # Errors
    /// If a pose is not finite or the grid is invalid.
    pub fn from_poses(
        grid: &GridSpec,
        odom_from_robot_prev: &OdometryPose,
        odom_from_robot_now: &OdometryPose,
    ) -> Result<Self, MotionError> {
        grid.validate()?;
        for (which, pose) in [
            ("previous", odom_from_robot_prev),
            ("current", odom_from_robot_now),
        ] {
            if !pose.is_finite() {
                return Err(MotionError::NonFinitePose {
                    which,
                    x: pose.x,
                    y: pose.y,
                    yaw: pose.yaw,
                });
            }
        }
        let cell_from_robot = cell_from_robot(grid);
        let robot_prev_from_robot_now = odom_from_robot_prev.odom_from_robot().inverse()
            * odom_from_robot_now.odom_from_robot();
        Self::from_cell_transform(
            cell_from_robot * robot_prev_from_robot_now * cell_from_robot.inverse(),
        )
    }

    /// A motion given directly as `cell_prev_from_cell_now` (vectors are
    /// `(row, col)`).
    ///
    /// # Errors
    /// If the transform is not finite.
    pub fn from_cell_transform(cell_prev_from_cell_now: DAffine2) -> Result<Self, MotionError> {
        if cell_prev_from_cell_now.is_finite() {
            Ok(Self {
                cell_prev_from_cell_now,
            })
        } else {
            Err(MotionError::NonFiniteTransform(
                cell_prev_from_cell_now.to_cols_array(),
            ))
        }
    }

    /// For a cell centre of the current grid (`(row, col)`), where it was
    /// in the previous grid, in fractional cells.
    pub fn cell_prev_from_cell_now(&self) -> DAffine2 {
        self.cell_prev_from_cell_now
    }
}

/// `cell_from_robot` of `grid` as an affine map of `(x, y)` to
/// `(row, col)`: a scale by `−1 / resolution` about the robot cell.
fn cell_from_robot(grid: &GridSpec) -> DAffine2 {
    DAffine2::from_mat2_translation(
        DMat2::from_diagonal(DVec2::splat(-1.0 / f64::from(grid.resolution))),
        DVec2::new(grid.robot_row as f64, grid.robot_col as f64),
    )
}

/// How an output cell is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum CellKind {
    /// A copy of source pixel `taps[0]` (a whole-cell motion).
    Copy,
    /// A copy of the initial belief at the cell (it entered the grid).
    Initial,
    /// `Σ weights[k] · src[taps[k]] + initial · b_0[pixel]`.
    Blend,
}

/// One output cell of a [`WarpPlan`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct CellWarp {
    /// Padded pixel index (as [`PaddedHwc::padded_offset`] / channels) of
    /// the output cell: where it is written, and where `b_0` is read.
    pub(crate) pixel: u32,
    /// Padded pixel indices of the bilinear corners, in the order
    /// `(r0, c0), (r0, c0 + 1), (r0 + 1, c0), (r0 + 1, c0 + 1)`; a corner
    /// outside the grid has weight 0 and points at `pixel` (or, on the grid, a neighbour).
    pub(crate) taps: [u32; 4],
    pub(crate) weights: [f32; 4],
    /// Weight of `b_0` at `pixel`: the weight of the corners outside the grid.
    pub(crate) initial: f32,
    pub(crate) kind: CellKind,
}

/// The resampling of one step for a `height × width` grid: per output cell
/// its source pixels and weights. Built once per filter or trainer
/// ([`WarpPlan::new`]), then [`WarpPlan::set`] per step without allocating.
#[derive(Debug, Clone)]
pub struct WarpPlan {
    height: usize,
    width: usize,
    /// Row-major, one per output cell.
    cells: Vec<CellWarp>,
    identity: bool,
}

impl WarpPlan {
    /// The identity plan for a `height × width` grid.
    ///
    /// # Panics
    /// If the padded grid has more pixels than a `u32` indexes (no grid a
    /// message can carry comes near).
    pub fn new(height: usize, width: usize) -> Self {
        let padded_width = width + 2 * PAD;
        let padded_pixels = (height + 2 * PAD) * padded_width;
        assert!(
            u32::try_from(padded_pixels).is_ok(),
            "a {height}x{width} grid is too large to warp"
        );
        let cells = (0..height * width)
            .map(|i| {
                let pixel = ((i / width + PAD) * padded_width + i % width + PAD) as u32;
                CellWarp {
                    pixel,
                    taps: [pixel; 4],
                    weights: [1.0, 0.0, 0.0, 0.0],
                    initial: 0.0,
                    kind: CellKind::Copy,
                }
            })
            .collect();
        Self {
            height,
            width,
            cells,
            identity: true,
        }
    }

    #[inline]
    pub fn height(&self) -> usize {
        self.height
    }

    #[inline]
    pub fn width(&self) -> usize {
        self.width
    }

    /// Bytes of the plan's per-cell table (what a stored plan costs).
    pub fn bytes(&self) -> usize {
        self.cells.len() * std::mem::size_of::<CellWarp>()
    }

    /// True if the plan maps every cell onto itself: [`WarpPlan::warp`] is
    /// then an exact copy, and a caller may skip it.
    #[inline]
    pub fn is_identity(&self) -> bool {
        self.identity
    }

    /// Recomputes the plan for `motion`, without allocating.
    pub fn set(&mut self, motion: &SensorMotion) {
        let t = motion.cell_prev_from_cell_now();
        let grid = PlanGrid {
            height: self.height as i64,
            width: self.width as i64,
            padded_width: (self.width + 2 * PAD) as i64,
        };
        let mut identity = true;
        for (row, cells) in self.cells.chunks_exact_mut(self.width).enumerate() {
            let row_start = t.translation + t.matrix2.x_axis * row as f64;
            for (col, cell) in cells.iter_mut().enumerate() {
                grid.plan_cell(cell, row_start + t.matrix2.y_axis * col as f64);
                identity &= cell.kind == CellKind::Copy && cell.taps[0] == cell.pixel;
            }
        }
        self.identity = identity;
    }

    /// `dst` = the previous belief `src` resampled by the plan, with
    /// `initial` (`b_0`) for what enters the grid; every channel.
    ///
    /// # Panics
    /// If `src`, `initial` and `dst` differ in shape or their grid is not
    /// the plan's. (Shape errors are programming errors here, as for
    /// [`Kernels::conv`].)
    pub fn warp(
        &self,
        kernels: Kernels,
        src: &PaddedHwc,
        initial: &PaddedHwc,
        dst: &mut PaddedHwc,
    ) {
        self.check("warp", &[src, initial, dst]);
        if self.identity {
            dst.copy_from(src);
            return;
        }
        match kernels.path() {
            KernelPath::Portable => portable::warp(self, src, initial, dst),
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => {
                // SAFETY: `Kernels` holds the AVX2 path only on a CPU with AVX2 + FMA, and
                // the shapes were checked above (so every tap, set by `set` for this grid,
                // is a pixel of every buffer).
                unsafe { x86::warp_avx2(self, src, initial, dst) }
            }
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => {
                // SAFETY: `Kernels` holds the AVX-512 path only on a CPU that has it, and the
                // shapes were checked above.
                unsafe { x86::warp_avx512(self, src, initial, dst) }
            }
            #[cfg(not(target_arch = "x86_64"))]
            KernelPath::Avx2 | KernelPath::Avx512 => {
                unreachable!("Kernels::new refuses x86 paths elsewhere")
            }
        }
    }

    /// The transpose of [`WarpPlan::warp`] for back-propagation: from the
    /// gradient of the warped belief `grad_dst`, the gradient of the
    /// previous belief into `grad_src` (overwritten) and, if the initial
    /// belief is learned, the gradient of `b_0` *added* to `grad_initial`
    /// (`b_0` feeds every step's entering cells, so its gradient sums over
    /// the steps).
    ///
    /// # Panics
    /// On the shape mismatches [`WarpPlan::warp`] rejects.
    #[cfg(feature = "backward")]
    pub fn warp_adjoint(
        &self,
        kernels: Kernels,
        grad_dst: &PaddedHwc,
        grad_src: &mut PaddedHwc,
        grad_initial: Option<&mut PaddedHwc>,
    ) {
        self.check("warp_adjoint", &[grad_dst, grad_src]);
        if let Some(g) = &grad_initial {
            self.check("warp_adjoint", &[grad_dst, g]);
        }
        if self.identity {
            grad_src.copy_from(grad_dst);
            return;
        }
        clear_interior(grad_src);
        match kernels.path() {
            KernelPath::Portable => portable::warp_adjoint(self, grad_dst, grad_src, grad_initial),
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => {
                // SAFETY: `Kernels` holds the AVX2 path only on a CPU with AVX2 + FMA, and
                // the shapes were checked above.
                unsafe { x86::warp_adjoint_avx2(self, grad_dst, grad_src, grad_initial) }
            }
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => {
                // SAFETY: `Kernels` holds the AVX-512 path only on a CPU that has it, and the
                // shapes were checked above.
                unsafe { x86::warp_adjoint_avx512(self, grad_dst, grad_src, grad_initial) }
            }
            #[cfg(not(target_arch = "x86_64"))]
            KernelPath::Avx2 | KernelPath::Avx512 => {
                unreachable!("Kernels::new refuses x86 paths elsewhere")
            }
        }
    }

    /// Asserts that every buffer has the plan's grid and the first one's
    /// channels.
    fn check(&self, what: &str, buffers: &[&PaddedHwc]) {
        for b in buffers {
            assert_eq!(
                b.dim(),
                (self.height, self.width, buffers[0].channels()),
                "{what}: buffer shape differs from the plan's {}x{} grid or the other buffers",
                self.height,
                self.width
            );
        }
    }
}

/// The grid geometry [`WarpPlan::set`] plans on, in the integers it
/// computes with.
struct PlanGrid {
    height: i64,
    width: i64,
    padded_width: i64,
}

impl PlanGrid {
    /// Plans `cell` to read the previous belief at `p`, fractional
    /// `(row, col)`.
    #[inline]
    fn plan_cell(&self, cell: &mut CellWarp, p: DVec2) {
        let (h, w) = (self.height, self.width);
        // Far outside (or not finite): no corner can be on the grid.
        if !(p.x > -2.0 && p.x < (h + 1) as f64 && p.y > -2.0 && p.y < (w + 1) as f64) {
            *cell = CellWarp {
                taps: [cell.pixel; 4],
                weights: [0.0; 4],
                initial: 1.0,
                kind: CellKind::Initial,
                ..*cell
            };
            return;
        }
        let ((r0, fr), (c0, fc)) = (split(p.x), split(p.y));
        let weights = [
            (1.0 - fr) * (1.0 - fc),
            (1.0 - fr) * fc,
            fr * (1.0 - fc),
            fr * fc,
        ];
        let pixel =
            |row: i64, col: i64| ((row + PAD as i64) * self.padded_width + col + PAD as i64) as u32;
        if (0..h - 1).contains(&r0) && (0..w - 1).contains(&c0) {
            // The whole square on the grid (almost every cell): no corner
            // reads `b_0`, and a zero-weight corner may read its neighbour.
            let base = pixel(r0, c0);
            let pw = self.padded_width as u32;
            *cell = CellWarp {
                taps: [base, base + 1, base + pw, base + pw + 1],
                weights: weights.map(|w| w as f32),
                initial: 0.0,
                kind: if fr == 0.0 && fc == 0.0 {
                    CellKind::Copy
                } else {
                    CellKind::Blend
                },
                ..*cell
            };
            return;
        }
        // At the edge: each corner on the grid, or its weight to `b_0`.
        cell.taps = [cell.pixel; 4];
        cell.weights = [0.0; 4];
        let (mut inside, mut outside, mut taps) = (0.0f64, 0.0f64, 0);
        for (k, ((dr, dc), weight)) in [(0, 0), (0, 1), (1, 0), (1, 1)]
            .into_iter()
            .zip(weights)
            .enumerate()
        {
            if weight == 0.0 {
                continue;
            }
            let (tr, tc) = (r0 + dr, c0 + dc);
            if (0..h).contains(&tr) && (0..w).contains(&tc) {
                cell.taps[k] = pixel(tr, tc);
                cell.weights[k] = weight as f32;
                inside += weight;
                taps += 1;
            } else {
                outside += weight;
            }
        }
        (cell.initial, cell.kind) = if inside == 0.0 {
            (1.0, CellKind::Initial)
        } else if taps == 1 && outside == 0.0 {
            // A whole-cell source (`fr = fc = 0` after the snap): the only
            // nonzero weight is corner 0's, exactly 1.
            (0.0, CellKind::Copy)
        } else {
            (outside as f32, CellKind::Blend)
        };
    }
}

/// `(⌊v⌋, v − ⌊v⌋)` of `v` snapped to a whole number within [`SNAP`], for
/// `-2 < v < 2⁵²`: one floor of `v + SNAP`, then a fraction of at most
/// `SNAP` either way is zero.
///
/// The floor is a cast: `f64::floor` is a library call on baseline x86-64
/// (no SSE4.1), and those calls made the plan slower than the warp. The
/// sum's rounding can only move the floor for `v` within ~1e-15 of
/// `k − SNAP`, where both answers are the same bilinear interpolation.
#[inline]
fn split(v: f64) -> (i64, f64) {
    let whole = (v + SNAP + 3.0) as i64 - 3;
    let fraction = v - whole as f64;
    (
        whole,
        if fraction.abs() <= SNAP {
            0.0
        } else {
            fraction
        },
    )
}

/// Zeroes the interior of `buf` (its border is zero already).
#[cfg(feature = "backward")]
fn clear_interior(buf: &mut PaddedHwc) {
    let (h, w, c) = buf.dim();
    let (start, stride) = (buf.offset(0, 0), buf.row_stride());
    let data = buf.as_mut_slice();
    for y in 0..h {
        data[start + y * stride..][..w * c].fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> GridSpec {
        GridSpec {
            width: 9,
            height: 7,
            resolution: 0.5,
            robot_row: 5,
            robot_col: 4,
        }
    }

    #[test]
    fn cell_from_robot_agrees_with_the_grid() {
        let g = grid();
        let t = cell_from_robot(&g);
        for row in 0..g.height {
            for col in 0..g.width {
                let p = g.robot_from_cell(row, col);
                let cell = t.transform_point2(DVec2::new(p.x as f64, p.y as f64));
                assert!(
                    (cell - DVec2::new(row as f64, col as f64))
                        .abs()
                        .max_element()
                        < 1e-9
                );
            }
        }
    }

    #[test]
    fn forward_motion_moves_the_world_down_the_grid() {
        // 1 m forward on 0.5 m cells: the world point now at (row, col) was
        // two rows further up (towards row 0) before.
        let prev = OdometryPose {
            x: 2.0,
            y: -1.0,
            yaw: 0.3,
        };
        let now = OdometryPose {
            x: prev.x + 0.3f64.cos(),
            y: prev.y + 0.3f64.sin(),
            yaw: 0.3,
        };
        let m = SensorMotion::from_poses(&grid(), &prev, &now).unwrap();
        let p = m
            .cell_prev_from_cell_now()
            .transform_point2(DVec2::new(3.0, 6.0));
        assert!(
            (p - DVec2::new(1.0, 6.0)).abs().max_element() < 1e-12,
            "{p}"
        );
    }

    #[test]
    fn the_same_pose_twice_is_the_identity_plan() {
        let pose = OdometryPose {
            x: 3.2,
            y: -1.1,
            yaw: 0.7,
        };
        let m = SensorMotion::from_poses(&grid(), &pose, &pose).unwrap();
        let mut plan = WarpPlan::new(7, 9);
        plan.set(&SensorMotion::from_cell_transform(DAffine2::from_translation(DVec2::X)).unwrap());
        assert!(!plan.is_identity());
        plan.set(&m);
        assert!(plan.is_identity());
    }

    #[test]
    fn broken_poses_and_transforms_are_named() {
        let bad = OdometryPose {
            x: f64::NAN,
            ..OdometryPose::default()
        };
        let err = SensorMotion::from_poses(&grid(), &OdometryPose::default(), &bad).unwrap_err();
        assert!(matches!(
            err,
            MotionError::NonFinitePose {
                which: "current",
                ..
            }
        ));
        assert!(
            err.to_string()
                .starts_with("Unable to compute the sensor motion")
        );
        let t = DAffine2::from_translation(DVec2::new(f64::INFINITY, 0.0));
        assert!(matches!(
            SensorMotion::from_cell_transform(t),
            Err(MotionError::NonFiniteTransform(_))
        ));
        let g = GridSpec {
            robot_row: 7,
            ..grid()
        };
        assert!(matches!(
            SensorMotion::from_poses(&g, &OdometryPose::default(), &OdometryPose::default()),
            Err(MotionError::BadGrid(_))
        ));
    }
}
