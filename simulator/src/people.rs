//! People walking among static structure: piecewise-straight walks between
//! waypoints in free space, with stops, turns and pairs walking together,
//! never through walls, boxes, the robot or each other.
//!
//! **Units.** Configured in metres and metres per second; the scan rate
//! `scan_hz` turns speeds and stop durations into metres and steps per
//! step (people-indoor: 7.5 Hz, the rate of the legtracker recordings).
//!
//! **Walks.** A walker heads straight for its waypoint at a speed drawn per
//! leg. On reaching it, it stops with `stop_probability` for a duration
//! drawn from `stop_s`, then turns to a new waypoint: a free point of the
//! grid, or (with `door_probability`) a point just either side of a door, so
//! that people pass between rooms. A waypoint is taken only if the straight
//! path to it keeps every body of the walker further than its radius plus
//! `clearance_m` from every wall and box side ([`Structure::path_is_clear`])
//! and the robot's disc; so structure is never entered, by construction.
//!
//! **Arrivals and departures.** People arrive at a free point of the
//! *margin band* (the world region, the grid grown by `margin_m`, outside
//! the grid), walk `legs` legs, then head for a free point of the band and
//! leave on reaching it: they enter and leave out of the grid, as the
//! paper's objects do. The count follows the paper's rule (forced arrivals
//! below `min_objects`, then an arrival lottery falling linearly to 0 at
//! `max_objects`; a pair counts twice).
//!
//! **Pairs.** With `pair_probability` an arrival is a pair: a second body
//! beside the first (perpendicular to its first heading, `pair_gap_m` apart)
//! that keeps that offset, so the two walk, stop and turn together (after a
//! turn of 90° one walks behind the other, as pairs do in corridors). Every
//! check covers both bodies.
//!
//! **Never through each other.** Walkers move one after another within a
//! step, each checking its next position against the already-moved ones; a
//! walker whose next position is not clear of everything (another person,
//! the robot, or — cannot happen on a checked path, but checked anyway —
//! structure) stays where it is this step and re-plans its waypoint. So at
//! the end of every step all bodies are pairwise further apart than their
//! radii plus `clearance_m`.
//!
//! **A driving robot** ([`crate::robot`]). The people then live in the
//! odometry frame, and the grid and the margin band are the robot's
//! *current* ones: waypoints are drawn on its current grid, arrivals and
//! exits in the band around it, so people stay around the robot wherever it
//! drives; a walker whose exit has come into view picks another instead of
//! vanishing in sight. The robot moves first each step, among the people
//! where they are; they then keep clear of where it went. With the robot
//! standing still all of this is the identity, and the arithmetic is what it
//! always was.
//!
//! Nothing allocates after construction: walkers and bodies live in vectors
//! with room for `max_objects`.

use glam::Vec2;
use rand::Rng;
use rand_pcg::Pcg64Mcg;

use super::robot::{DriveConfig, Robot};
use super::structure::{Structure, StructureConfig};
use super::world::{Object, Rect};
use super::{RobotMotion, SimConfig};

/// Candidate waypoints or arrival points drawn before giving up for this step.
const ATTEMPTS: u32 = 16;
/// Door waypoints lie this far from the door's centre, on either side, metres.
const DOOR_STEP_M: f32 = 0.8;

/// The people motion model, in metres, metres per second and seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeopleConfig {
    /// Range of a person's radius.
    pub radius_m: (f32, f32),
    /// Range of a walking speed (drawn per leg).
    pub speed_mps: (f32, f32),
    /// Scans per second: one step lasts `1 / scan_hz` seconds.
    pub scan_hz: f32,
    /// Chance of stopping at a waypoint.
    pub stop_probability: f32,
    /// Range of a stop's duration.
    pub stop_s: (f32, f32),
    /// Chance that an arrival is a pair walking together.
    pub pair_probability: f32,
    /// Range of the gap between the two bodies of a pair.
    pub pair_gap_m: (f32, f32),
    /// Chance that a new waypoint is beside a door (when there are doors).
    pub door_probability: f32,
    /// Range of the number of legs walked before heading out.
    pub legs: (u32, u32),
    /// Width of the band outside the grid where people arrive and leave.
    pub margin_m: f32,
    /// Gap kept between people, and between people and structure.
    pub clearance_m: f32,
    /// Radius of the robot (scanner) no one walks into; a driving robot
    /// keeps this disc, grown by `clearance_m`, clear of structure and
    /// people.
    pub robot_radius_m: f32,
    /// The structure the people walk among.
    pub structure: StructureConfig,
}

impl Default for PeopleConfig {
    /// The people-indoor movers: radius 0.15–0.35 m, 0.3–1.8 m/s at 7.5 Hz,
    /// stops of 1–5 s at 30% of waypoints, 25% pairs.
    fn default() -> Self {
        Self {
            radius_m: (0.15, 0.35),
            speed_mps: (0.3, 1.8),
            scan_hz: 7.5,
            stop_probability: 0.3,
            stop_s: (1.0, 5.0),
            pair_probability: 0.25,
            pair_gap_m: (0.1, 0.4),
            door_probability: 0.3,
            legs: (1, 6),
            margin_m: 3.0,
            clearance_m: 0.05,
            robot_radius_m: 0.3,
            structure: StructureConfig::default(),
        }
    }
}

/// Why a [`PeopleConfig`] is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PeopleConfigError {
    /// A range is not finite, non-negative (positive where it must be) and ordered.
    #[error(
        "Unable to draw the {what} from [{lo}, {hi}] since the bounds must be finite, ordered and {sign}"
    )]
    Range {
        what: &'static str,
        lo: f32,
        hi: f32,
        sign: &'static str,
    },
    /// The scan rate is not a positive, finite number.
    #[error("Unable to step people at {0} Hz since the scan rate must be positive and finite")]
    ScanHz(f32),
    /// A probability is outside `[0, 1]`.
    #[error("Unable to use a {what} of {value} since it is a probability in [0, 1]")]
    Probability { what: &'static str, value: f32 },
    /// The leg counts are not ordered or start at 0.
    #[error("Unable to walk {0}..={1} legs since the counts must be ordered and at least 1")]
    Legs(u32, u32),
    /// A length that must be positive (margin) or non-negative (clearance, robot) is not.
    #[error("Unable to use a {what} of {value} m since it must be finite and {sign}")]
    Length {
        what: &'static str,
        value: f32,
        sign: &'static str,
    },
    /// The margin band cannot hold a pair.
    #[error(
        "Unable to let people arrive in a band of {margin} m since a pair needs {needed} m there"
    )]
    Margin { margin: f32, needed: f32 },
}

impl PeopleConfig {
    pub fn validate(&self) -> Result<(), PeopleConfigError> {
        let range = |what, (lo, hi): (f32, f32), positive: bool| {
            let ok = lo.is_finite() && hi.is_finite() && lo <= hi;
            let ok = ok && if positive { lo > 0.0 } else { lo >= 0.0 };
            if ok {
                Ok(())
            } else {
                let sign = if positive { "positive" } else { ">= 0" };
                Err(PeopleConfigError::Range { what, lo, hi, sign })
            }
        };
        range("radii (m)", self.radius_m, true)?;
        range("speeds (m/s)", self.speed_mps, true)?;
        range("stop durations (s)", self.stop_s, false)?;
        range("pair gaps (m)", self.pair_gap_m, false)?;
        if !(self.scan_hz.is_finite() && self.scan_hz > 0.0) {
            return Err(PeopleConfigError::ScanHz(self.scan_hz));
        }
        for (what, value) in [
            ("stop probability", self.stop_probability),
            ("pair probability", self.pair_probability),
            ("door probability", self.door_probability),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(PeopleConfigError::Probability { what, value });
            }
        }
        if self.legs.0 == 0 || self.legs.0 > self.legs.1 {
            return Err(PeopleConfigError::Legs(self.legs.0, self.legs.1));
        }
        for (what, value, positive) in [
            ("margin", self.margin_m, true),
            ("clearance", self.clearance_m, false),
            ("robot radius", self.robot_radius_m, false),
        ] {
            let ok = value.is_finite() && if positive { value > 0.0 } else { value >= 0.0 };
            if !ok {
                let sign = if positive { "positive" } else { ">= 0" };
                return Err(PeopleConfigError::Length { what, value, sign });
            }
        }
        let needed = 2.0 * (2.0 * self.radius_m.1 + self.pair_gap_m.1 + self.clearance_m);
        if self.margin_m <= needed {
            return Err(PeopleConfigError::Margin {
                margin: self.margin_m,
                needed,
            });
        }
        Ok(())
    }
}

/// One walker: a person, or a pair whose second body keeps `offset`.
#[derive(Debug, Clone, Copy)]
struct Walker {
    /// Object id of the first body; a partner has `id + 1`.
    id: u32,
    birth_step: u64,
    /// Centre of the first body.
    position: Vec2,
    radius: f32,
    /// Offset and radius of the second body of a pair.
    partner: Option<(Vec2, f32)>,
    /// Where the walker heads.
    target: Vec2,
    /// Metres per step on this leg.
    speed: f32,
    /// Steps left standing still.
    wait: u32,
    /// Legs left before heading out.
    legs_left: u32,
    /// Whether `target` is the exit.
    leaving: bool,
    /// This step's displacement, metres.
    velocity: Vec2,
}

impl Walker {
    /// The bodies as (centre offset from `position`, radius).
    fn bodies(&self) -> impl Iterator<Item = (Vec2, f32)> {
        std::iter::once((Vec2::ZERO, self.radius)).chain(self.partner)
    }

    fn body_count(&self) -> usize {
        1 + usize::from(self.partner.is_some())
    }
}

/// The world parameters in metres and steps, derived once.
#[derive(Debug, Clone)]
struct Params {
    people: PeopleConfig,
    min_objects: usize,
    max_objects: usize,
    arrival_probability: f64,
    /// Speeds, metres per step.
    speed: (f32, f32),
    /// Stops, steps.
    stop: (u32, u32),
    /// The grid and the world region around it, in the robot frame (the
    /// current one when the robot drives).
    grid: Rect,
    region: Rect,
    /// The rectangles the structure is drawn over (the grid and the region
    /// for a robot standing still; grown by the arena and the scanner's view
    /// for a driving one).
    structure_grid: Rect,
    structure_region: Rect,
}

/// People and the structure they walk among, driven by the world stream;
/// and the robot, when it drives (see [`crate::robot`]: the world is then
/// in the odometry frame and the people walk around the robot's current
/// view).
#[derive(Debug, Clone)]
pub(crate) struct PeopleWorld {
    params: Params,
    robot: Option<Robot>,
    structure: Structure,
    walkers: Vec<Walker>,
    objects: Vec<Object>,
    next_id: u32,
    step: u64,
    rng: Pcg64Mcg,
}

impl PeopleWorld {
    /// A world for a validated `config` with people movers, populated for
    /// step 0; `robot_rngs` drive the robot and its odometry if it drives.
    pub(crate) fn new(
        config: &SimConfig,
        people: &PeopleConfig,
        rng: Pcg64Mcg,
        robot_rngs: (Pcg64Mcg, Pcg64Mcg),
    ) -> Self {
        let grid = Rect::of_grid(&config.grid);
        let region = grid.grown(people.margin_m);
        let hz = people.scan_hz;
        let drive = match config.robot {
            RobotMotion::Off => None,
            RobotMotion::Drive(drive) => Some(drive),
        };
        let (structure_grid, structure_region) = match drive {
            None => (grid, region),
            Some(DriveConfig { arena_radius_m, .. }) => {
                // Wherever the robot is in the arena, its whole view (any
                // yaw) lies inside.
                let half = arena_radius_m + config.grid.max_corner_distance();
                let covered = Rect {
                    lo: Vec2::splat(-half),
                    hi: Vec2::splat(half),
                };
                (covered, covered.grown(people.margin_m))
            }
        };
        let robot = drive.map(|d| {
            let reach = people.robot_radius_m + people.clearance_m;
            Robot::new(&d, hz, reach, robot_rngs.0, robot_rngs.1)
        });
        let params = Params {
            people: *people,
            min_objects: config.min_objects,
            max_objects: config.max_objects,
            arrival_probability: f64::from(config.arrival_probability),
            speed: (people.speed_mps.0 / hz, people.speed_mps.1 / hz),
            stop: (
                (people.stop_s.0 * hz).round() as u32,
                (people.stop_s.1 * hz).round() as u32,
            ),
            grid,
            region,
            structure_grid,
            structure_region,
        };
        let mut world = Self {
            walkers: Vec::with_capacity(params.max_objects),
            objects: Vec::with_capacity(params.max_objects),
            params,
            robot,
            structure: Structure::empty(),
            next_id: 0,
            step: 0,
            rng,
        };
        world.populate();
        world
    }

    pub(crate) fn reset(&mut self, rng: Pcg64Mcg, robot_rngs: (Pcg64Mcg, Pcg64Mcg)) {
        self.rng = rng;
        if let Some(robot) = &mut self.robot {
            robot.reset(robot_rngs.0, robot_rngs.1);
        }
        self.populate();
    }

    /// The driving robot (`None` when it stands still).
    pub(crate) fn robot(&self) -> Option<&Robot> {
        self.robot.as_ref()
    }

    /// The robot's position (the origin when it stands still).
    fn robot_position(&self) -> Vec2 {
        self.robot.as_ref().map_or(Vec2::ZERO, Robot::position)
    }

    /// `p`, a point of the current robot frame, in the world frame.
    fn to_world(&self, p: Vec2) -> Vec2 {
        self.robot
            .as_ref()
            .map_or(p, |r| r.odom_from_robot().point(p))
    }

    /// `p`, a point of the world frame, in the current robot frame.
    fn to_robot(&self, p: Vec2) -> Vec2 {
        self.robot
            .as_ref()
            .map_or(p, |r| r.robot_from_odom().point(p))
    }

    /// A uniform point of the grid (in the current robot frame), in the
    /// world frame.
    fn grid_point(&mut self) -> Vec2 {
        let p = self.params.grid.sample(&mut self.rng);
        self.to_world(p)
    }

    pub(crate) fn objects(&self) -> &[Object] {
        &self.objects
    }

    pub(crate) fn structure(&self) -> &Structure {
        &self.structure
    }

    pub(crate) fn step_index(&self) -> u64 {
        self.step
    }

    /// Draws the structure, then places people on the grid for step 0.
    fn populate(&mut self) {
        self.walkers.clear();
        self.next_id = 0;
        self.step = 0;
        let p = &self.params;
        let (grid, region) = (
            (p.structure_grid.lo, p.structure_grid.hi),
            (p.structure_region.lo, p.structure_region.hi),
        );
        self.structure
            .generate(&p.people.structure, grid, region, &mut self.rng);
        let lo = self.params.min_objects.max(1).min(self.params.max_objects);
        let target = self.rng.random_range(lo..=self.params.max_objects);
        for _ in 0..ATTEMPTS * target as u32 {
            if self.body_count() >= target || !self.spawn(false) {
                break;
            }
        }
        self.top_up();
        self.sync_objects();
    }

    fn body_count(&self) -> usize {
        self.walkers.iter().map(Walker::body_count).sum()
    }

    /// Forced arrivals while below the minimum (until one fails).
    fn top_up(&mut self) {
        while self.body_count() < self.params.min_objects {
            if !self.spawn(true) {
                break;
            }
        }
    }

    /// One step: every walker moves or waits, those who reached the exit
    /// leave, and people may arrive.
    pub(crate) fn advance(&mut self) {
        self.step += 1;
        if let Some(robot) = &mut self.robot {
            // First, among the people where they are; they then step clear
            // of where it went.
            robot.drive(&self.structure, &self.objects);
        }
        for i in 0..self.walkers.len() {
            self.walk(i);
        }
        // A driving robot may have come to see an exit: the walker there
        // stays (and picks another exit) rather than vanish in view.
        let (grid, robot) = (&self.params.grid, &self.robot);
        let hidden = |p: Vec2| {
            robot
                .as_ref()
                .is_none_or(|r| !grid.contains(r.robot_from_odom().point(p)))
        };
        self.walkers
            .retain(|w| !(w.leaving && w.position == w.target && hidden(w.position)));
        let draw: f64 = self.rng.random();
        self.top_up();
        if draw < self.arrival_probability(self.body_count()) {
            self.spawn(true);
        }
        self.sync_objects();
    }

    /// As in the paper's world: the configured probability at
    /// `min_objects`, falling linearly to 0 at `max_objects`.
    fn arrival_probability(&self, n: usize) -> f64 {
        let p = &self.params;
        if p.max_objects <= p.min_objects || n >= p.max_objects {
            return 0.0;
        }
        let free = (p.max_objects - n.max(p.min_objects)) as f64;
        p.arrival_probability * free / (p.max_objects - p.min_objects) as f64
    }

    /// Moves walker `i` one step towards its target, or makes it wait.
    fn walk(&mut self, i: usize) {
        let mut w = self.walkers[i];
        w.velocity = Vec2::ZERO;
        if w.leaving && w.position == w.target {
            // At an exit the driving robot sees (a robot standing still
            // never does: those walkers have left).
            self.plan(&mut w);
            self.walkers[i] = w;
            return;
        }
        if w.wait > 0 {
            w.wait -= 1;
            self.walkers[i] = w;
            return;
        }
        let to = w.target - w.position;
        let arriving = to.length() <= w.speed;
        let next = if arriving {
            w.target
        } else {
            w.position + to.normalize() * w.speed
        };
        if self.bodies_clear(&w, next, Some(i)) {
            w.velocity = next - w.position;
            w.position = next;
            if arriving && !w.leaving {
                w.legs_left = w.legs_left.saturating_sub(1);
                if self.rng.random::<f32>() < self.params.people.stop_probability {
                    w.wait = self
                        .rng
                        .random_range(self.params.stop.0..=self.params.stop.1);
                }
                self.plan(&mut w);
            }
        } else {
            self.plan(&mut w);
        }
        self.walkers[i] = w;
    }

    /// Picks `w`'s next waypoint (the exit once its legs are walked) with a
    /// clear straight path and a new speed; keeps the current target if no
    /// candidate is clear this step.
    fn plan(&mut self, w: &mut Walker) {
        let leaving = w.legs_left == 0;
        for _ in 0..ATTEMPTS {
            let candidate = if leaving {
                self.band_point()
            } else {
                self.inner_point()
            };
            if self.path_clear(w, candidate) {
                w.target = candidate;
                w.leaving = leaving;
                w.speed = self
                    .rng
                    .random_range(self.params.speed.0..=self.params.speed.1);
                return;
            }
        }
        // Nowhere to go this step: stand (a target equal to the position is
        // reached at once and re-planned from next step).
        w.target = w.position;
        w.leaving = false;
    }

    /// Whether every body of `w`, moving straight from where it is to
    /// `to`, stays clear of the structure and the robot, and ends inside the
    /// world region.
    fn path_clear(&self, w: &Walker, to: Vec2) -> bool {
        let c = self.params.people.clearance_m;
        let robot = self.params.people.robot_radius_m;
        let at = self.robot_position();
        w.bodies().all(|(offset, r)| {
            let (a, b) = (w.position + offset, to + offset);
            self.params.region.contains(self.to_robot(b))
                && self.structure.disc_is_clear(b, r + c)
                && self.structure.path_is_clear(a, b, r + c)
                && crate::structure::point_segment_distance(at, &crate::structure::Segment { a, b })
                    > r + robot
        })
    }

    /// Whether the bodies of `w` placed with the first at `at` are clear of
    /// the robot, the structure, and the bodies of every walker but `skip`.
    fn bodies_clear(&self, w: &Walker, at: Vec2, skip: Option<usize>) -> bool {
        let p = &self.params.people;
        let robot = self.robot_position();
        w.bodies().all(|(offset, r)| {
            let centre = at + offset;
            (centre - robot).length() > r + p.robot_radius_m
                && self.structure.disc_is_clear(centre, r + p.clearance_m)
                && self.walkers.iter().enumerate().all(|(j, o)| {
                    Some(j) == skip
                        || o.bodies().all(|(oo, orad)| {
                            (o.position + oo - centre).length() > r + orad + p.clearance_m
                        })
                })
        })
    }

    /// A uniform point of the grid, or beside a door.
    fn inner_point(&mut self) -> Vec2 {
        let doors = self.structure.doors().len();
        if doors > 0 && self.rng.random::<f32>() < self.params.people.door_probability {
            let d = self.structure.doors()[self.rng.random_range(0..doors)];
            let side = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
            return d.centre + d.normal * (side * DOOR_STEP_M);
        }
        self.grid_point()
    }

    /// A uniform point of the margin band (the region outside the grid),
    /// or of the region if a few draws all land on the grid.
    fn band_point(&mut self) -> Vec2 {
        let mut p = self.params.region.sample(&mut self.rng);
        for _ in 0..ATTEMPTS {
            if !self.params.grid.contains(p) {
                break;
            }
            p = self.params.region.sample(&mut self.rng);
        }
        self.to_world(p)
    }

    /// Tries up to [`ATTEMPTS`] candidates for a new walker (a pair with
    /// `pair_probability` if two bodies fit under `max_objects`), in the
    /// margin band when `arriving`, else anywhere on the grid; returns
    /// whether one was admitted.
    fn spawn(&mut self, arriving: bool) -> bool {
        let free = self.params.max_objects.saturating_sub(self.body_count());
        if free == 0 {
            return false;
        }
        let p = self.params.people;
        for _ in 0..ATTEMPTS {
            let radius = self.rng.random_range(p.radius_m.0..=p.radius_m.1);
            let pair = free >= 2 && self.rng.random::<f32>() < p.pair_probability;
            let position = if arriving {
                self.band_point()
            } else {
                self.grid_point()
            };
            let mut w = Walker {
                id: self.next_id,
                birth_step: self.step,
                position,
                radius,
                partner: None,
                target: position,
                speed: 0.0,
                wait: 0,
                legs_left: self.rng.random_range(p.legs.0..=p.legs.1),
                leaving: false,
                velocity: Vec2::ZERO,
            };
            let heading = Vec2::from_angle(
                self.rng
                    .random_range(-std::f32::consts::PI..std::f32::consts::PI),
            );
            if pair {
                let r2 = self.rng.random_range(p.radius_m.0..=p.radius_m.1);
                let gap = self.rng.random_range(p.pair_gap_m.0..=p.pair_gap_m.1);
                w.partner = Some((heading.perp() * (radius + r2 + gap), r2));
            }
            if !self.bodies_clear(&w, position, None) {
                continue;
            }
            self.plan(&mut w);
            if w.target == w.position {
                continue;
            }
            self.next_id = self.next_id.wrapping_add(w.body_count() as u32);
            self.walkers.push(w);
            return true;
        }
        false
    }

    /// Rewrites the object list from the walkers.
    fn sync_objects(&mut self) {
        self.objects.clear();
        for w in &self.walkers {
            for (k, (offset, r)) in w.bodies().enumerate() {
                self.objects.push(Object::walking(
                    w.id + k as u32,
                    w.position + offset,
                    w.velocity,
                    r,
                    w.birth_step,
                ));
            }
        }
    }
}
