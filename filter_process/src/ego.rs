//! Ego-motion compensation on the step thread: before each recurrent step,
//! the belief is resampled from the previous scan's sensor frame into this
//! one ([`network::warp`]), so that what the filter believes about the world
//! stays where the world is while the scanner moves.
//!
//! The motion comes from the scans' poses ([`ScanPose`]) by the rule the
//! trainer shares ([`PoseFollower`]): from the last scan that carried a
//! valid pose to this one; a scan without a valid pose is taken as not
//! moving, and a motion beyond the configured bounds resets the belief to
//! the initial one instead of smearing it across the grid. A stationary
//! scanner (or none of the poses) costs a comparison: the plan is only
//! recomputed when the pose changes.
//!
//! Both the plan and the spare belief are allocated once, with the filter;
//! a step warps into the spare and swaps the two.

use std::sync::OnceLock;

use common::geometry::GridSpec;
use common::msg::ScanPose;
use network::forward::{Belief, Network, ShapeError};
use network::warp::{OdometryPose, PoseFollower, StepMotion, WarpPlan};

pub use network::warp::{EgoConfig, PoseJump};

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
    poses: PoseFollower,
    plan: WarpPlan,
    spare: Belief,
}

impl EgoMotion {
    /// Allocates the plan and the spare belief for `grid` (the network's
    /// grid).
    pub fn new(grid: GridSpec, config: EgoConfig) -> Self {
        Self {
            poses: PoseFollower::new(grid, config),
            plan: WarpPlan::new(grid.height, grid.width),
            spare: Belief::zeros(grid.height, grid.width),
        }
    }

    /// Changes the settings between two steps (no allocation).
    pub fn set_config(&mut self, config: EgoConfig) {
        self.poses.set_config(config);
    }

    /// The stream started over (the belief was just reset): this scan's
    /// pose, if any, is the reference of the next motion.
    pub fn restart(&mut self, pose: &ScanPose) {
        self.poses.restart(OdometryPose::from_scan_pose(pose));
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
        let motion = match self.poses.next(OdometryPose::from_scan_pose(pose)) {
            StepMotion::Still => return Ok(EgoEvent::Still),
            StepMotion::Jumped(jump) => {
                belief.reset_to_initial(network)?;
                return Ok(EgoEvent::Jumped(jump));
            }
            StepMotion::Moved(motion) => motion,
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
