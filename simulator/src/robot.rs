//! The moving robot (`--robot-motion drive`): the scanner drives through the
//! people-indoor world on a seeded profile of straight runs, turns and
//! stops, never into a wall, a box or a person, and reports its pose as a
//! wheel odometry would (optionally noisy and drifting). It drives through
//! the paper's world too, on the same profile: there it meets nothing (the
//! objects are planned around its future path, see [`crate::world`]), and a
//! step lasts a nominal [`PAPER_STEP_HZ`]⁻¹ s ([`DriveConfig::paper`]).
//!
//! **Frames.** The world (structure and people) lives in the odometry frame
//! `odom`, which is the robot frame at the episode's first step: the robot
//! starts at the origin facing `+x`. [`RobotPose`] is `odom_from_robot`.
//! Everything the simulator hands out (scans, truth, objects, structure) is
//! in the current robot (sensor) frame.
//!
//! **Profile.** A manoeuvre is a constant twist held for a number of steps:
//! a straight run (0.3–1 × the top speed for 1.5–6 s), a turn (30°–180°
//! either way at 0.4–1 × the top turn rate, half of them in place and half
//! on an arc at up to half the top speed) or a stop (0.5–3 s). Each step
//! moves the robot exactly along the arc of its twist (the chord of the
//! arc, which is where the robot ends).
//!
//! **Never into anything.** Before every translation the way ahead — the
//! step's chord extended by `safety_m` — must keep the robot's disc
//! (`robot_radius_m` of the people model plus its clearance) clear of every
//! wall and box side and of every person, and must not lead further out of
//! the arena. If it does not, the robot stops and turns in place towards a
//! free heading (one of 16, chosen at random among those whose way ahead is
//! clear), then drives straight on; with no free heading it waits a second
//! and tries again (people move on). Turning in place moves no part of the
//! disc, so the robot never enters structure or a person, by construction;
//! people in turn never step into the robot's disc (they check against its
//! position after it moved).
//!
//! **Why an arena.** The structure is drawn once per episode — walls that
//! appeared or vanished as the robot drives would be seen doing so in the
//! scans, which no real building does and a tracker would learn — so the
//! robot wanders within `arena_radius_m` of its start, and the structure is
//! drawn over the arena grown by the scanner's whole view (corridors and
//! clutter cover it), so every pose sees structure that was there from the
//! start. People instead are placed relative to the robot's current view
//! (waypoints on its current grid, arrivals and exits in the band around
//! it), so they stay around the robot wherever it is.
//!
//! **Odometry.** The published pose integrates the true per-step increments
//! in the robot frame with, per step, the distance scaled by
//! `1 + N(0, noise²)` and the yaw increment offset by
//! `N(0, (noise · (|Δyaw| + Δd · 1 rad/m))²)` plus a slow bias of `drift`
//! radians per metre travelled (its sign drawn per episode, as a wheel
//! radius mismatch bends the estimate to one side). With no noise and no
//! drift it is exactly the true pose. Its draws come from their own stream,
//! so the trajectory, the scans and the truth do not depend on them.

use glam::{DAffine2, DVec2, Vec2};
use rand::Rng;
use rand_pcg::Pcg64Mcg;

use crate::structure::{Structure, point_segment_distance};
use crate::world::Object;
use common::msg::ScanPose;

/// Candidate headings tried when the way ahead is blocked.
const HEADINGS: usize = 16;

/// Nominal steps per second of the paper's world, whose objects move in
/// cells per step: it turns the driving robot's speeds (m/s, rad/s) and its
/// profile's durations (seconds) into steps. At 10 Hz the profile's straight
/// runs last 15–60 steps and its stops 5–30, long enough to be seen as
/// manoeuvres, and a turn rate of 1 rad/s is 5.7° per step.
pub const PAPER_STEP_HZ: f32 = 10.0;

/// The pose of the robot in the odometry frame, `odom_from_robot`: metres,
/// yaw in radians counter-clockwise from the odometry frame's `+x`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotPose {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

impl RobotPose {
    /// The pose as the transform `odom_from_robot`.
    pub fn odom_from_robot(&self) -> DAffine2 {
        DAffine2::from_angle_translation(self.yaw, DVec2::new(self.x, self.y))
    }

    /// The pose as a scan carries it (valid).
    pub fn scan_pose(&self) -> ScanPose {
        ScanPose::new(self.x, self.y, self.yaw)
    }

    /// The pose after moving `distance` along the arc that turns by `turn`
    /// (radians) from the current heading: the chord of the arc, at the
    /// mean heading.
    fn advanced(&self, distance: f64, turn: f64) -> Self {
        let half = turn / 2.0;
        let chord = if half == 0.0 {
            distance
        } else {
            distance * half.sin() / half
        };
        let (sin, cos) = (self.yaw + half).sin_cos();
        Self {
            x: self.x + chord * cos,
            y: self.y + chord * sin,
            yaw: wrap(self.yaw + turn),
        }
    }
}

/// `angle` in `[-π, π)`.
fn wrap(angle: f64) -> f64 {
    (angle + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// How the robot moves: standing still (the paper's and the stationary
/// people-indoor worlds) or driving.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum RobotMotion {
    /// The scanner stands at the grid's robot cell; scans carry no pose.
    #[default]
    Off,
    /// The scanner drives through the world.
    Drive(DriveConfig),
}

/// The driving profile and odometry, in metres, seconds and radians (the
/// step lasts `1 / scan_hz` of the people model, or `1 / PAPER_STEP_HZ` in
/// the paper's world).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveConfig {
    /// Top speed, m/s (`--robot-speed`).
    pub max_speed_mps: f32,
    /// Top turn rate, rad/s (`--robot-turn-rate`).
    pub max_turn_rate: f32,
    /// Relative standard deviation of each step's odometry increments
    /// (`--odometry-noise`; 0 = exact).
    pub odometry_noise: f32,
    /// Heading bias of the odometry, radians per metre travelled
    /// (`--odometry-drift`; 0 = none).
    pub odometry_drift: f32,
    /// How far beyond the next step the way must be clear, metres.
    pub safety_m: f32,
    /// The robot stays within this distance of its start, metres.
    pub arena_radius_m: f32,
}

impl Default for DriveConfig {
    /// An indoor robot: 1 m/s, 1 rad/s, exact odometry, 0.6 m look-ahead,
    /// a 5 m arena.
    fn default() -> Self {
        Self {
            max_speed_mps: 1.0,
            max_turn_rate: 1.0,
            odometry_noise: 0.0,
            odometry_drift: 0.0,
            safety_m: 0.6,
            arena_radius_m: 5.0,
        }
    }
}

impl DriveConfig {
    /// The paper's world's robot on cells of `resolution` metres, scaled
    /// with the cells as the world's objects are: up to 0.5 cells per step
    /// (5 cells/s at [`PAPER_STEP_HZ`]; the objects move 0.3–1.5 cells per
    /// step), up to 1 rad/s (5.7° per step), exact odometry, a look-ahead of
    /// 2 cells and an arena of 50 cells (the world has no walls: the arena
    /// only keeps the odometry frame's coordinates small over long runs).
    pub fn paper(resolution: f32) -> Self {
        Self {
            max_speed_mps: 5.0 * resolution,
            max_turn_rate: 1.0,
            safety_m: 2.0 * resolution,
            arena_radius_m: 50.0 * resolution,
            ..Self::default()
        }
    }
}

/// Why a [`DriveConfig`] is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriveConfigError {
    /// The top speed is not positive and finite.
    #[error("Unable to drive at up to {0} m/s since the top speed must be positive and finite")]
    Speed(f32),
    /// The top turn rate is not positive and finite.
    #[error(
        "Unable to turn at up to {0} rad/s since the top turn rate must be positive and finite"
    )]
    TurnRate(f32),
    /// The odometry noise is negative or not finite.
    #[error(
        "Unable to add odometry noise of {0} since it is a relative standard deviation, finite and >= 0"
    )]
    OdometryNoise(f32),
    /// The odometry drift is negative or not finite.
    #[error(
        "Unable to drift the odometry by {0} rad/m since the drift must be finite and >= 0 (its sign is drawn per episode)"
    )]
    OdometryDrift(f32),
    /// The look-ahead or the arena radius is not positive and finite.
    #[error("Unable to use a {what} of {value} m since it must be positive and finite")]
    Length { what: &'static str, value: f32 },
}

impl DriveConfig {
    pub fn validate(&self) -> Result<(), DriveConfigError> {
        let positive = |x: f32| x.is_finite() && x > 0.0;
        let non_negative = |x: f32| x.is_finite() && x >= 0.0;
        if !positive(self.max_speed_mps) {
            return Err(DriveConfigError::Speed(self.max_speed_mps));
        }
        if !positive(self.max_turn_rate) {
            return Err(DriveConfigError::TurnRate(self.max_turn_rate));
        }
        if !non_negative(self.odometry_noise) {
            return Err(DriveConfigError::OdometryNoise(self.odometry_noise));
        }
        if !non_negative(self.odometry_drift) {
            return Err(DriveConfigError::OdometryDrift(self.odometry_drift));
        }
        for (what, value) in [
            ("look-ahead", self.safety_m),
            ("arena radius", self.arena_radius_m),
        ] {
            if !positive(value) {
                return Err(DriveConfigError::Length { what, value });
            }
        }
        Ok(())
    }
}

/// A rigid motion of the plane: rotate by `rotation` (cos, sin), then
/// translate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Rigid {
    pub(crate) rotation: Vec2,
    /// The rotation's angle, radians (for the boxes' axes).
    pub(crate) angle: f32,
    pub(crate) translation: Vec2,
}

impl Rigid {
    #[inline]
    pub(crate) fn point(&self, p: Vec2) -> Vec2 {
        self.rotation.rotate(p) + self.translation
    }

    #[inline]
    pub(crate) fn vector(&self, v: Vec2) -> Vec2 {
        self.rotation.rotate(v)
    }

    /// `odom_from_robot` of `pose`, and its inverse.
    pub(crate) fn of(pose: &RobotPose) -> (Self, Self) {
        let angle = pose.yaw as f32;
        let rotation = Vec2::new(pose.yaw.cos() as f32, pose.yaw.sin() as f32);
        let translation = Vec2::new(pose.x as f32, pose.y as f32);
        let inverse_rotation = Vec2::new(rotation.x, -rotation.y);
        (
            Self {
                rotation,
                angle,
                translation,
            },
            Self {
                rotation: inverse_rotation,
                angle: -angle,
                translation: -inverse_rotation.rotate(translation),
            },
        )
    }
}

/// The current manoeuvre: a twist held for `steps` more steps.
#[derive(Debug, Clone, Copy)]
struct Twist {
    /// Metres per step along the arc.
    speed: f64,
    /// Radians per step.
    turn: f64,
    steps: u32,
    /// Whether a straight run follows (after an avoiding turn).
    then_straight: bool,
}

impl Twist {
    const fn stop(steps: u32) -> Self {
        Self {
            speed: 0.0,
            turn: 0.0,
            steps,
            then_straight: false,
        }
    }
}

/// The driving robot: its true and published poses and its manoeuvre.
#[derive(Debug, Clone)]
pub(crate) struct Robot {
    config: DriveConfig,
    /// Seconds per step.
    dt: f64,
    /// The disc kept clear of structure and people: radius plus clearance.
    reach: f32,
    pose: RobotPose,
    odometry: RobotPose,
    /// +1 or -1: which way the odometry's heading drifts this episode.
    drift_sign: f64,
    twist: Twist,
    odom_from_robot: Rigid,
    robot_from_odom: Rigid,
    rng: Pcg64Mcg,
    odometry_rng: Pcg64Mcg,
}

impl Robot {
    /// A robot at the origin for a validated `config`; `scan_hz` and the
    /// disc (`radius + clearance`, metres) come from the people model.
    pub(crate) fn new(
        config: &DriveConfig,
        scan_hz: f32,
        reach: f32,
        rng: Pcg64Mcg,
        odometry_rng: Pcg64Mcg,
    ) -> Self {
        let (odom_from_robot, robot_from_odom) = Rigid::of(&RobotPose::default());
        let mut robot = Self {
            config: *config,
            dt: 1.0 / f64::from(scan_hz),
            reach,
            pose: RobotPose::default(),
            odometry: RobotPose::default(),
            drift_sign: 1.0,
            twist: Twist::stop(0),
            odom_from_robot,
            robot_from_odom,
            rng,
            odometry_rng,
        };
        robot.start();
        robot
    }

    /// Starts a new episode at the origin with fresh streams.
    pub(crate) fn reset(&mut self, rng: Pcg64Mcg, odometry_rng: Pcg64Mcg) {
        self.rng = rng;
        self.odometry_rng = odometry_rng;
        self.start();
    }

    fn start(&mut self) {
        self.set_pose(RobotPose::default());
        self.odometry = RobotPose::default();
        self.drift_sign = if self.odometry_rng.random::<bool>() {
            1.0
        } else {
            -1.0
        };
        self.twist = Twist::stop(0);
    }

    fn set_pose(&mut self, pose: RobotPose) {
        self.pose = pose;
        (self.odom_from_robot, self.robot_from_odom) = Rigid::of(&pose);
    }

    /// The true pose, `odom_from_robot`.
    pub(crate) fn pose(&self) -> RobotPose {
        self.pose
    }

    /// The pose the odometry reports.
    pub(crate) fn odometry(&self) -> RobotPose {
        self.odometry
    }

    pub(crate) fn odom_from_robot(&self) -> &Rigid {
        &self.odom_from_robot
    }

    pub(crate) fn robot_from_odom(&self) -> &Rigid {
        &self.robot_from_odom
    }

    /// The robot's position in the odometry frame.
    pub(crate) fn position(&self) -> Vec2 {
        self.odom_from_robot.translation
    }

    /// One step among `structure` and `bodies` (both in the odometry frame,
    /// where they are now).
    pub(crate) fn drive(&mut self, structure: &Structure, bodies: &[Object]) {
        if self.twist.steps == 0 {
            self.twist = if self.twist.then_straight {
                self.straight()
            } else {
                self.draw_manoeuvre()
            };
        }
        if self.twist.speed > 0.0 {
            let next = self.pose.advanced(self.twist.speed, self.twist.turn);
            if !self.way_is_clear(next, structure, bodies) {
                self.twist = self.avoid(structure, bodies);
            }
        }
        let next = self.pose.advanced(self.twist.speed, self.twist.turn);
        self.twist.steps -= 1;
        self.report(next);
        self.set_pose(next);
    }

    /// Whether the way from here past `next` (the chord extended by the
    /// look-ahead) keeps the robot's disc clear of structure and bodies and
    /// does not lead further out of the arena.
    fn way_is_clear(&self, next: RobotPose, structure: &Structure, bodies: &[Object]) -> bool {
        let from = self.position();
        let to = Vec2::new(next.x as f32, next.y as f32);
        let along = to - from;
        let Some(dir) = along.try_normalize() else {
            return true;
        };
        self.heading_is_clear(dir, along.length(), structure, bodies)
    }

    /// Whether driving `distance` along the unit `dir` and then the
    /// look-ahead is clear.
    fn heading_is_clear(
        &self,
        dir: Vec2,
        distance: f32,
        structure: &Structure,
        bodies: &[Object],
    ) -> bool {
        let from = self.position();
        let ahead = from + dir * (distance + self.config.safety_m);
        let arena = self.config.arena_radius_m;
        if ahead.length() > arena && ahead.length() > from.length() {
            return false;
        }
        let way = crate::structure::Segment { a: from, b: ahead };
        structure.path_is_clear(from, ahead, self.reach)
            && bodies
                .iter()
                .all(|b| point_segment_distance(b.centre, &way) > b.size + self.reach)
    }

    /// The way ahead is blocked: turn in place towards a random free
    /// heading, then drive straight on; with none, wait a second.
    fn avoid(&mut self, structure: &Structure, bodies: &[Object]) -> Twist {
        let step = self.config.max_speed_mps as f64 * self.dt;
        let offset = self.rng.random_range(0.0..std::f64::consts::TAU);
        let mut free = [0.0f64; HEADINGS];
        let mut count = 0;
        for k in 0..HEADINGS {
            let heading =
                self.pose.yaw + offset + k as f64 * std::f64::consts::TAU / HEADINGS as f64;
            let dir = Vec2::new(heading.cos() as f32, heading.sin() as f32);
            if self.heading_is_clear(dir, step as f32, structure, bodies) {
                free[count] = heading;
                count += 1;
            }
        }
        if count == 0 {
            return Twist::stop(self.steps(1.0));
        }
        let turn_to = wrap(free[self.rng.random_range(0..count)] - self.pose.yaw);
        let rate = f64::from(self.config.max_turn_rate) * self.dt;
        let steps = (turn_to.abs() / rate).ceil().max(1.0) as u32;
        Twist {
            speed: 0.0,
            turn: turn_to / f64::from(steps),
            steps,
            then_straight: true,
        }
    }

    /// Steps lasting about `seconds` (at least one).
    fn steps(&self, seconds: f64) -> u32 {
        (seconds / self.dt).round().max(1.0) as u32
    }

    fn straight(&mut self) -> Twist {
        let speed = self.rng.random_range(0.3..=1.0) * f64::from(self.config.max_speed_mps);
        let seconds = self.rng.random_range(1.5..=6.0);
        Twist {
            speed: speed * self.dt,
            turn: 0.0,
            steps: self.steps(seconds),
            then_straight: false,
        }
    }

    /// The next manoeuvre of the profile: a straight run (55%), a turn
    /// (30%) or a stop (15%).
    fn draw_manoeuvre(&mut self) -> Twist {
        let pick: f64 = self.rng.random();
        if pick < 0.55 {
            return self.straight();
        }
        if pick < 0.85 {
            let angle = self
                .rng
                .random_range(std::f64::consts::FRAC_PI_6..=std::f64::consts::PI);
            let sign = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
            let rate =
                self.rng.random_range(0.4..=1.0) * f64::from(self.config.max_turn_rate) * self.dt;
            let speed = if self.rng.random::<bool>() {
                self.rng.random_range(0.0..=0.5) * f64::from(self.config.max_speed_mps) * self.dt
            } else {
                0.0
            };
            let steps = (angle / rate).ceil().max(1.0) as u32;
            return Twist {
                speed,
                turn: sign * angle / f64::from(steps),
                steps,
                then_straight: false,
            };
        }
        let seconds = self.rng.random_range(0.5..=3.0);
        Twist::stop(self.steps(seconds))
    }

    /// Integrates the published pose by this step's increments (the
    /// twist's distance along its arc and its turn, which lead to `next`),
    /// with the odometry's errors.
    fn report(&mut self, next: RobotPose) {
        let noise = f64::from(self.config.odometry_noise);
        let drift = f64::from(self.config.odometry_drift);
        if noise == 0.0 && drift == 0.0 {
            // Exact odometry is the true pose itself, not a re-integration
            // of it (which would differ by rounding).
            self.odometry = next;
            return;
        }
        let (distance, turn) = (self.twist.speed, self.twist.turn);
        let (g1, g2) = gaussian_pair(&mut self.odometry_rng);
        let measured = distance * (1.0 + noise * g1);
        let measured_turn =
            turn + noise * (turn.abs() + distance) * g2 + self.drift_sign * drift * distance;
        self.odometry = self.odometry.advanced(measured, measured_turn);
    }
}

/// Two independent standard normal draws (Box–Muller).
fn gaussian_pair(rng: &mut Pcg64Mcg) -> (f64, f64) {
    // 1 − U ∈ (0, 1]: the logarithm is finite.
    let radius = (-2.0 * (1.0 - rng.random::<f64>()).ln()).sqrt();
    let (sin, cos) = (std::f64::consts::TAU * rng.random::<f64>()).sin_cos();
    (radius * cos, radius * sin)
}
