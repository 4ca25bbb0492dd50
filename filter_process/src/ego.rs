//! Ego-motion compensation on the step thread: before each recurrent step,
//! the belief is resampled from the previous scan's sensor frame into this
//! one ([`network::warp`]), so that what the filter believes about the world
//! stays where the world is while the scanner moves.
//!
//! The motion comes from the scans' poses ([`ScanPose`]): from the last
//! scan that carried a valid pose to this one. A scan without a valid pose
//! (or with a non-finite one) is taken as not moving, and the last valid
//! pose stays the reference. A motion larger than the configured bounds is
//! no motion a scanner makes between two scans but a relocalisation or a
//! broken odometry: the belief is reset to the initial one instead of being
//! smeared across the grid. A stationary scanner (or none of the poses) costs
//! a comparison: the plan is only recomputed when the pose changes.
//!
//! Both the plan and the spare belief are allocated once, with the filter;
//! a step warps into the spare and swaps the two.

use std::sync::OnceLock;

use common::geometry::GridSpec;
use common::msg::ScanPose;
use network::forward::{Belief, Network, ShapeError};
use network::warp::{OdometryPose, SensorMotion, WarpPlan};

/// The `--ego-motion`/`--max-pose-jump` settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoConfig {
    /// Off: the poses are ignored and the belief stays in the sensor frame.
    pub enabled: bool,
    /// A translation between two posed scans longer than this (metres)
    /// resets the belief.
    pub max_jump_m: f64,
    /// A rotation between two posed scans larger than this (radians, in
    /// `[0, π]`) resets the belief.
    pub max_jump_yaw: f64,
}

impl Default for EgoConfig {
    /// On, with bounds no ground robot reaches in one scan period (2 m is
    /// 20 m/s at 10 Hz; 45° is 7.9 rad/s), which a relocalisation of a
    /// localiser usually exceeds.
    fn default() -> Self {
        Self {
            enabled: true,
            max_jump_m: 2.0,
            max_jump_yaw: std::f64::consts::FRAC_PI_4,
        }
    }
}

/// A motion between two posed scans beyond the [`EgoConfig`] bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseJump {
    /// Translation between the two poses, metres.
    pub distance_m: f64,
    /// Rotation between the two poses, radians in `[0, π]`.
    pub yaw_rad: f64,
}

/// What [`EgoMotion::before_step`] did to the belief.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EgoEvent {
    /// Nothing: no motion (or ego-motion off, or no pose).
    Still,
    /// The belief was resampled into the current sensor frame.
    Warped,
    /// The pose jumped beyond the bounds; the belief was reset.
    Jumped(PoseJump),
}

/// The per-filter state of the compensation.
pub struct EgoMotion {
    config: EgoConfig,
    grid: GridSpec,
    plan: WarpPlan,
    spare: Belief,
    /// The pose of the last scan that carried a valid one since the stream
    /// (re)started.
    last_pose: Option<OdometryPose>,
}

impl EgoMotion {
    /// Allocates the plan and the spare belief for `grid` (the network's
    /// grid).
    pub fn new(grid: GridSpec, config: EgoConfig) -> Self {
        Self {
            config,
            grid,
            plan: WarpPlan::new(grid.height, grid.width),
            spare: Belief::zeros(grid.height, grid.width),
            last_pose: None,
        }
    }

    /// Changes the settings between two steps (no allocation).
    pub fn set_config(&mut self, config: EgoConfig) {
        self.config = config;
    }

    /// The stream started over (the belief was just reset): this scan's
    /// pose, if any, is the reference of the next motion.
    pub fn restart(&mut self, pose: &ScanPose) {
        self.last_pose = odometry_pose(pose);
    }

    /// Brings `belief` (in the previous scan's sensor frame) into the frame
    /// of the scan posed at `pose`, or resets it on a jump.
    ///
    /// # Errors
    /// If the belief does not fit the network (a bug, reported).
    pub fn before_step(
        &mut self,
        pose: &ScanPose,
        network: &Network,
        belief: &mut Belief,
    ) -> Result<EgoEvent, ShapeError> {
        if !self.config.enabled {
            return Ok(EgoEvent::Still);
        }
        let Some(now) = odometry_pose(pose) else {
            return Ok(EgoEvent::Still);
        };
        let Some(prev) = self.last_pose.replace(now) else {
            return Ok(EgoEvent::Still);
        };
        if prev == now {
            return Ok(EgoEvent::Still);
        }
        let jump = PoseJump {
            distance_m: (now.x - prev.x).hypot(now.y - prev.y),
            yaw_rad: wrap_angle(now.yaw - prev.yaw).abs(),
        };
        if jump.distance_m > self.config.max_jump_m || jump.yaw_rad > self.config.max_jump_yaw {
            belief.reset_to_initial(network)?;
            return Ok(EgoEvent::Jumped(jump));
        }
        // Both poses are finite and the grid was validated with the filter's
        // decoder, so the motion always exists; were it not to, not moving is
        // what the contract says for a pose the filter cannot use.
        let Ok(motion) = SensorMotion::from_poses(&self.grid, &prev, &now) else {
            return Ok(EgoEvent::Still);
        };
        self.plan.set(&motion);
        if self.plan.is_identity() {
            return Ok(EgoEvent::Still);
        }
        self.plan.warp(
            network.kernels(),
            belief.hwc(),
            network.initial_belief(),
            self.spare.hwc_mut(),
        );
        std::mem::swap(belief, &mut self.spare);
        Ok(EgoEvent::Warped)
    }
}

/// The first pose jump with its scan's `seq`: the step thread notes it (a
/// store of numbers, once: no allocation, no I/O); the monitor logs it. The
/// count is the status board's `pose_jumps`.
static FIRST_POSE_JUMP: OnceLock<(u64, PoseJump)> = OnceLock::new();

/// Called by the step thread when the scan `seq` reset the belief on a pose
/// jump (after counting it on the status board).
pub fn note_first_pose_jump(seq: u64, jump: PoseJump) {
    let _ = FIRST_POSE_JUMP.set((seq, jump));
}

/// Called by the monitor with the board's `jumps` so far and the count it
/// logged last: one log line when the pose jumped since.
pub fn log_pose_jumps(jumps: u64, logged: &mut u64) {
    if jumps == *logged {
        return;
    }
    *logged = jumps;
    if let Some((seq, jump)) = FIRST_POSE_JUMP.get() {
        runtime::log_line!(
            "filter: scan pose jumps beyond --max-pose-jump so far: {jumps}, each resetting the belief (counted in resets); the first at scan seq {seq}: {:.2} m and {:.1} deg since the previous posed scan",
            jump.distance_m,
            jump.yaw_rad.to_degrees()
        );
    }
}

/// The pose if it is valid and finite (a non-finite pose is a broken
/// odometry message: not moving, like no pose).
fn odometry_pose(pose: &ScanPose) -> Option<OdometryPose> {
    let (x, y, yaw) = pose.get()?;
    (x.is_finite() && y.is_finite() && yaw.is_finite()).then_some(OdometryPose { x, y, yaw })
}

/// `angle` in `(−π, π]`.
fn wrap_angle(angle: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    PI - (PI - angle).rem_euclid(TAU)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_wrap_into_minus_pi_to_pi() {
        use std::f64::consts::PI;
        for (a, w) in [
            (0.0, 0.0),
            (PI, PI),
            (-PI, PI),
            (1.5 * PI, -0.5 * PI),
            (-3.0, -3.0),
        ] {
            assert!(
                (wrap_angle(a) - w).abs() < 1e-12,
                "{a} -> {}",
                wrap_angle(a)
            );
        }
    }
}
