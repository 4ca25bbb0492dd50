//! The rule that turns a stream of scan poses into the belief's motion
//! between two steps, shared by the filter (`filter_process::ego`) and the
//! trainer, so that back-propagation through time sees exactly the warps,
//! the "not moving"s and the resets the filter makes at inference.
//!
//! The motion of a step is from the last scan that carried a valid pose to
//! this one. A scan without a valid pose (or with a non-finite one: a broken
//! odometry message) is taken as not moving, and the last valid pose stays
//! the reference. A motion larger than the configured bounds is no motion a
//! scanner makes between two scans but a relocalisation or a broken
//! odometry: the belief restarts from the initial one instead of being
//! smeared across the grid.

use common::geometry::{GridSpec, wrap_angle};
use common::msg::ScanPose;
use thiserror::Error;

use super::{OdometryPose, SensorMotion};

/// The `--ego-motion`/`--max-pose-jump`/`--max-pose-jump-deg` settings, of
/// the filter and of the trainer alike.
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

/// Why jump bounds cannot be used (the messages name the flags, which the
/// filter and the trainer share).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EgoConfigError {
    /// Not a positive, finite number of metres.
    #[error("Unable to use --max-pose-jump {0} since it must be a positive number of metres")]
    Distance(f64),
    /// Not within `(0, 180]` degrees.
    #[error("Unable to use --max-pose-jump-deg {0} since it must be in (0, 180] degrees")]
    Yaw(f64),
}

impl EgoConfig {
    /// The settings of the flags `--ego-motion` (`enabled`),
    /// `--max-pose-jump` (metres) and `--max-pose-jump-deg` (degrees).
    ///
    /// # Errors
    /// If a bound is not positive (or the angle beyond 180°).
    pub fn from_flags(
        enabled: bool,
        max_jump_m: f64,
        max_jump_deg: f64,
    ) -> Result<Self, EgoConfigError> {
        if !(max_jump_m.is_finite() && max_jump_m > 0.0) {
            return Err(EgoConfigError::Distance(max_jump_m));
        }
        if !(max_jump_deg > 0.0 && max_jump_deg <= 180.0) {
            return Err(EgoConfigError::Yaw(max_jump_deg));
        }
        Ok(Self {
            enabled,
            max_jump_m,
            max_jump_yaw: max_jump_deg.to_radians(),
        })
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

/// What happens to the belief before a recurrent step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepMotion {
    /// Nothing: no motion (or ego-motion off, or no pose).
    Still,
    /// The scanner moved: the belief is resampled into the current frame.
    Moved(SensorMotion),
    /// The pose jumped beyond the bounds: the belief restarts from `b_0`.
    Jumped(PoseJump),
}

impl OdometryPose {
    /// The pose a scan carries, if it is valid and finite (a non-finite pose
    /// is a broken odometry message: not moving, like no pose).
    pub fn from_scan_pose(pose: &ScanPose) -> Option<Self> {
        let (x, y, yaw) = pose.get()?;
        let pose = Self { x, y, yaw };
        pose.is_finite().then_some(pose)
    }
}

/// Follows the poses of one stream: per step, the [`StepMotion`] the
/// belief undergoes. Holds only the last valid pose (no allocation).
#[derive(Debug, Clone, Copy)]
pub struct PoseFollower {
    grid: GridSpec,
    config: EgoConfig,
    /// The pose of the last step that carried a valid one since the stream
    /// (re)started.
    last: Option<OdometryPose>,
}

impl PoseFollower {
    /// A follower for the network's `grid` (its resolution and robot cell
    /// turn metres into cells).
    pub fn new(grid: GridSpec, config: EgoConfig) -> Self {
        Self {
            grid,
            config,
            last: None,
        }
    }

    pub fn config(&self) -> &EgoConfig {
        &self.config
    }

    /// Changes the settings between two steps.
    pub fn set_config(&mut self, config: EgoConfig) {
        self.config = config;
    }

    /// The stream started over (the belief is the initial one): `pose`, if
    /// any, is the reference of the next motion.
    pub fn restart(&mut self, pose: Option<OdometryPose>) {
        self.last = pose.filter(OdometryPose::is_finite);
    }

    /// The motion from the last posed step to a step posed at `pose`.
    pub fn next(&mut self, pose: Option<OdometryPose>) -> StepMotion {
        if !self.config.enabled {
            return StepMotion::Still;
        }
        let Some(now) = pose.filter(OdometryPose::is_finite) else {
            return StepMotion::Still;
        };
        let Some(prev) = self.last.replace(now) else {
            return StepMotion::Still;
        };
        if prev == now {
            return StepMotion::Still;
        }
        let jump = PoseJump {
            distance_m: (now.x - prev.x).hypot(now.y - prev.y),
            yaw_rad: wrap_angle(now.yaw - prev.yaw).abs(),
        };
        if jump.distance_m > self.config.max_jump_m || jump.yaw_rad > self.config.max_jump_yaw {
            return StepMotion::Jumped(jump);
        }
        // Both poses are finite, so the motion exists unless the grid is
        // invalid (the network's grid never is); were it not to, not moving
        // is what the contract says for a pose that cannot be used.
        match SensorMotion::from_poses(&self.grid, &prev, &now) {
            Ok(motion) => StepMotion::Moved(motion),
            Err(_) => StepMotion::Still,
        }
    }

    /// The motions of a whole sequence that starts from the initial belief
    /// (a training window, a stream after a reset): `motions[0]` is
    /// [`StepMotion::Still`] and step 0's pose the first reference, then
    /// [`PoseFollower::next`] per step. `motions` must be as long as
    /// `poses`.
    pub fn sequence(&mut self, poses: &[Option<OdometryPose>], motions: &mut [StepMotion]) {
        assert_eq!(poses.len(), motions.len(), "one motion per pose");
        let Some((first, rest)) = poses.split_first() else {
            return;
        };
        self.restart(*first);
        motions[0] = StepMotion::Still;
        for (motion, pose) in motions[1..].iter_mut().zip(rest) {
            *motion = self.next(*pose);
        }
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

    fn pose(x: f64, y: f64, yaw: f64) -> Option<OdometryPose> {
        Some(OdometryPose { x, y, yaw })
    }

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

    #[test]
    fn a_sequence_moves_jumps_and_keeps_the_last_valid_pose() {
        let mut f = PoseFollower::new(grid(), EgoConfig::default());
        let poses = [
            pose(0.0, 0.0, 0.0),
            None,
            pose(0.5, 0.0, 0.1),
            pose(f64::NAN, 0.0, 0.0),
            pose(0.5, 0.0, 0.1),
            pose(3.0, 0.0, 0.1),
            pose(3.0, 0.0, 1.2),
        ];
        let mut motions = [StepMotion::Still; 7];
        f.sequence(&poses, &mut motions);
        let expected_move =
            SensorMotion::from_poses(&grid(), &poses[0].unwrap(), &poses[2].unwrap()).unwrap();
        assert_eq!(motions[0], StepMotion::Still);
        assert_eq!(motions[1], StepMotion::Still, "no pose: not moving");
        // From step 0's pose, the last valid one, not from "no pose".
        assert_eq!(motions[2], StepMotion::Moved(expected_move));
        assert_eq!(motions[3], StepMotion::Still, "a broken pose: not moving");
        assert_eq!(motions[4], StepMotion::Still, "the same pose again");
        assert!(
            matches!(motions[5], StepMotion::Jumped(j) if (j.distance_m - 2.5).abs() < 1e-12),
            "{:?}",
            motions[5]
        );
        assert!(
            matches!(motions[6], StepMotion::Jumped(j) if (j.yaw_rad - 1.1).abs() < 1e-12),
            "{:?}",
            motions[6]
        );
        // Off: every step is still.
        f.set_config(EgoConfig {
            enabled: false,
            ..EgoConfig::default()
        });
        f.sequence(&poses, &mut motions);
        assert!(motions.iter().all(|m| *m == StepMotion::Still));
    }

    #[test]
    fn scan_poses_become_odometry_poses_only_when_valid_and_finite() {
        assert_eq!(OdometryPose::from_scan_pose(&ScanPose::NONE), None);
        assert_eq!(
            OdometryPose::from_scan_pose(&ScanPose::new(1.0, 2.0, 0.5)),
            pose(1.0, 2.0, 0.5)
        );
        assert_eq!(
            OdometryPose::from_scan_pose(&ScanPose::new(1.0, f64::INFINITY, 0.5)),
            None
        );
    }
}
