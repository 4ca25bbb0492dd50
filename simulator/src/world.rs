//! The simulated world: objects, their straight-line motion, arrivals and
//! departures, and the look-ahead that keeps them from ever colliding.
//!
//! Every object moves at a constant velocity from the moment it appears to
//! the moment it leaves. Its centre at step `s` is computed from its birth
//! centre as `origin + velocity * (s - birth)` rather than accumulated, so
//! the position at every step is exactly the straight line the look-ahead
//! reasoned about (no drift from repeated additions).
//!
//! **Lifetime.** An object lives inside the *departure region*: the grid's
//! rectangle grown by `departure_margin_cells` on every side. When it is
//! created, the step at which its centre leaves that region is computed
//! analytically; it is removed at the first step past that exit, so its
//! whole life is known in advance. Because the margin exceeds every
//! object's bounding radius, an object has fully left the grid before it
//! disappears, and an arrival (spawned just outside the border) starts
//! inside the region.
//!
//! **Count.** Each step, while fewer than `min_objects` exist, arrivals are
//! forced (so the count drops below the minimum only when `spawn_attempts`
//! candidates in a row are rejected); then one more may arrive with a
//! probability that falls linearly from `arrival_probability` at
//! `min_objects` to 0 at `max_objects`, which is never exceeded.
//!
//! **Never colliding.** A candidate is accepted only if, over the time both
//! it and another object still exist, their centres stay further apart than
//! the sum of their bounding radii plus a clearance, and if its whole path
//! stays further than its bounding radius plus the robot radius from the
//! origin. Both move in straight lines, so the closest approach over the
//! shared interval is computed in closed form (in `f64`), not sampled.
//! Squares use their circumscribed radius, so the test is conservative for
//! them.
//!
//! **A driving robot** (`--robot-motion drive`, [`crate::robot`]). The
//! objects then move in straight lines in the odometry frame, and the robot
//! drives its seeded profile among them without reacting to anything (the
//! world has no walls; it keeps to its arena). Its profile is planned a
//! horizon ahead of the world, so when an object is created the
//! robot's poses over the object's whole life are known: a candidate is
//! accepted only if, at every step and along every step's chord, its
//! bounding circle stays further than its bounding radius + the robot
//! radius + the clearance from the robot's centre (the closest approach of
//! the two straight motions within each step, in closed form), and from the
//! other objects as before (both are straight lines in the odometry frame).
//! Its life is decided per step against the robot's planned poses: it
//! departs at the first step its centre is outside the departure region
//! around the robot's pose *at that step*, so objects the grid leaves behind
//! go, out of sight; a candidate that would not leave within the horizon is
//! rejected, which bounds every life. Initial objects and arrivals are drawn
//! as before in the current robot frame (on the grid, and just outside its
//! border heading for a point of it) and mapped into the odometry frame.
//! Squares stay axis-aligned in the sensor frame: the scanner and the truth
//! know only axis-aligned squares, so a square turns with the robot (its
//! orientation is not part of what is tracked).

use glam::{DVec2, Vec2};
use rand::Rng;
use rand_pcg::Pcg64Mcg;

use super::robot::{PAPER_STEP_HZ, Rigid, Robot, RobotPose};
use super::structure::Structure;
use super::{RobotMotion, ShapeMode, SimConfig};
use common::geometry::GridSpec;
use common::msg::{ObjectState, SHAPE_CIRCLE, SHAPE_SQUARE};

/// The outline of an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// A disc of radius `size`.
    Circle,
    /// An axis-aligned square of half side `size`.
    Square,
}

impl Shape {
    /// The `ObjectState::shape` code of this shape.
    pub fn code(self) -> u32 {
        match self {
            Shape::Circle => SHAPE_CIRCLE,
            Shape::Square => SHAPE_SQUARE,
        }
    }
}

/// One object in the robot frame (metres, metres per step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Object {
    /// Stable for the object's lifetime, unique within an episode.
    pub id: u32,
    pub shape: Shape,
    /// Radius of a circle or half the side of a square, metres.
    pub size: f32,
    /// Centre at the current step, metres.
    pub centre: Vec2,
    /// Constant velocity, metres per step.
    pub velocity: Vec2,
    /// Centre at `birth_step`.
    origin: Vec2,
    birth_step: u64,
    /// First step at which the object no longer exists.
    depart_step: u64,
}

impl Object {
    /// An object at `centre` that the world did not spawn (for scenes built by
    /// hand, e.g. to test the scanner): it lives from step 0 forever.
    pub fn new(id: u32, shape: Shape, centre: Vec2, velocity: Vec2, size: f32) -> Self {
        Self {
            id,
            shape,
            size,
            centre,
            velocity,
            origin: centre,
            birth_step: 0,
            depart_step: u64::MAX,
        }
    }

    /// Radius of the smallest circle around the centre that contains the
    /// shape: the radius itself for a circle, half side × √2 for a square.
    #[inline]
    pub fn bounding_radius(&self) -> f32 {
        bounding_radius(self.shape, self.size)
    }

    /// Whether `point_in_robot` lies strictly inside the shape (the boundary
    /// counts as outside).
    #[inline]
    pub fn contains(&self, point_in_robot: Vec2) -> bool {
        let d = point_in_robot - self.centre;
        match self.shape {
            Shape::Circle => d.length_squared() < self.size * self.size,
            Shape::Square => d.x.abs() < self.size && d.y.abs() < self.size,
        }
    }

    /// A walking person of the people model, born at `birth_step`; when it
    /// leaves is decided as it walks, so `depart_step` is `u64::MAX`.
    pub(crate) fn walking(
        id: u32,
        centre: Vec2,
        velocity: Vec2,
        size: f32,
        birth_step: u64,
    ) -> Self {
        Self {
            birth_step,
            ..Self::new(id, Shape::Circle, centre, velocity, size)
        }
    }

    /// The step at which the object appeared.
    pub fn birth_step(&self) -> u64 {
        self.birth_step
    }

    /// The first step at which the object is gone (`u64::MAX` for people,
    /// whose departures are not known in advance).
    pub fn depart_step(&self) -> u64 {
        self.depart_step
    }

    /// The object seen from another frame: `frame` maps its positions (and
    /// turns its velocity) there. Only circles move between frames whose
    /// axes differ (a square stays axis-aligned), which is all the people
    /// world has.
    pub(crate) fn moved(&self, frame: &crate::robot::Rigid) -> Self {
        Self {
            centre: frame.point(self.centre),
            velocity: frame.vector(self.velocity),
            origin: frame.point(self.origin),
            ..*self
        }
    }

    /// The object as it travels in a `truth` message.
    pub fn state(&self) -> ObjectState {
        ObjectState {
            id: self.id,
            shape: self.shape.code(),
            centre: self.centre.to_array(),
            velocity: self.velocity.to_array(),
            size: self.size,
        }
    }
}

fn bounding_radius(shape: Shape, size: f32) -> f32 {
    match shape {
        Shape::Circle => size,
        Shape::Square => size * std::f32::consts::SQRT_2,
    }
}

/// An axis-aligned rectangle in the robot frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rect {
    pub(crate) lo: Vec2,
    pub(crate) hi: Vec2,
}

impl Rect {
    /// Whether `p` lies inside or on the border.
    pub(crate) fn contains(&self, p: Vec2) -> bool {
        p.cmpge(self.lo).all() && p.cmple(self.hi).all()
    }

    /// A uniform point of the rectangle.
    pub(crate) fn sample(&self, rng: &mut Pcg64Mcg) -> Vec2 {
        Vec2::new(
            rng.random_range(self.lo.x..=self.hi.x),
            rng.random_range(self.lo.y..=self.hi.y),
        )
    }

    /// The outer border of the grid, in the robot frame.
    pub(crate) fn of_grid(grid: &GridSpec) -> Self {
        let res = grid.resolution;
        let hi = Vec2::new(
            (grid.robot_row as f32 + 0.5) * res,
            (grid.robot_col as f32 + 0.5) * res,
        );
        let lo = hi - Vec2::new(grid.height as f32 * res, grid.width as f32 * res);
        Self { lo, hi }
    }

    pub(crate) fn grown(&self, by: f32) -> Self {
        Self {
            lo: self.lo - by,
            hi: self.hi + by,
        }
    }

    /// The time at which `p + v·t`, starting inside, leaves the rectangle;
    /// negative or NaN if `p` is not inside.
    fn exit_time(&self, p: Vec2, v: Vec2) -> f32 {
        let axis = |p: f32, v: f32, lo: f32, hi: f32| {
            if !(lo <= p && p <= hi) {
                -1.0
            } else if v > 0.0 {
                (hi - p) / v
            } else if v < 0.0 {
                (lo - p) / v
            } else {
                f32::INFINITY
            }
        };
        axis(p.x, v.x, self.lo.x, self.hi.x).min(axis(p.y, v.y, self.lo.y, self.hi.y))
    }
}

/// The world's parameters in metres, derived once from a validated config.
#[derive(Debug, Clone)]
struct Params {
    shape: ShapeMode,
    min_objects: usize,
    max_objects: usize,
    initial_objects: (usize, usize),
    size: (f32, f32),
    speed: (f32, f32),
    arrival_probability: f64,
    grid: Rect,
    departure: Rect,
    robot_radius: f64,
    clearance: f64,
    spawn_attempts: u32,
}

/// A candidate object as drawn, before its lifetime and clearance are known.
struct Draw {
    shape: Shape,
    size: f32,
    centre: Vec2,
    velocity: Vec2,
}

/// Where the driving robot is at one step.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PlannedPose {
    /// The true pose, `odom_from_robot`.
    pub(crate) pose: RobotPose,
    /// What the odometry reports.
    pub(crate) odometry: RobotPose,
    pub(crate) odom_from_robot: Rigid,
    pub(crate) robot_from_odom: Rigid,
}

impl PlannedPose {
    fn of(robot: &Robot) -> Self {
        Self {
            pose: robot.pose(),
            odometry: robot.odometry(),
            odom_from_robot: *robot.odom_from_robot(),
            robot_from_odom: *robot.robot_from_odom(),
        }
    }

    fn position(&self) -> Vec2 {
        self.odom_from_robot.translation
    }
}

/// The driving robot's profile, driven `horizon` steps ahead of the world:
/// `poses[k]` is its pose at step `world.step + k`, for `k` in
/// `0..=horizon`.
#[derive(Debug, Clone)]
struct Plan {
    /// The robot at the last planned step.
    robot: Robot,
    poses: std::collections::VecDeque<PlannedPose>,
    horizon: u64,
    /// What the robot drives among: nothing (the objects keep clear of it).
    nothing: Structure,
}

impl Plan {
    /// A robot at the origin for `drive`, planned `horizon` steps ahead.
    fn new(
        drive: &crate::DriveConfig,
        reach: f32,
        horizon: u64,
        rngs: (Pcg64Mcg, Pcg64Mcg),
    ) -> Self {
        let mut plan = Self {
            robot: Robot::new(drive, PAPER_STEP_HZ, reach, rngs.0, rngs.1),
            poses: std::collections::VecDeque::with_capacity(horizon as usize + 1),
            horizon,
            nothing: Structure::empty(),
        };
        plan.fill();
        plan
    }

    fn reset(&mut self, rngs: (Pcg64Mcg, Pcg64Mcg)) {
        self.robot.reset(rngs.0, rngs.1);
        self.fill();
    }

    /// Plans steps 0 to `horizon` from the robot at its start.
    fn fill(&mut self) {
        self.poses.clear();
        self.poses.push_back(PlannedPose::of(&self.robot));
        for _ in 0..self.horizon {
            self.drive_one();
        }
    }

    /// Drops the current step and plans one more (the length stays
    /// `horizon + 1`: the deque never grows).
    fn advance(&mut self) {
        self.poses.pop_front();
        self.drive_one();
    }

    fn drive_one(&mut self) {
        self.robot.drive(&self.nothing, &[]);
        self.poses.push_back(PlannedPose::of(&self.robot));
    }

    /// The pose at the current step.
    fn current(&self) -> &PlannedPose {
        &self.poses[0]
    }
}

/// The set of objects and their evolution, driven by its own RNG stream;
/// and the driving robot's plan when it drives (the objects are then in
/// the odometry frame).
#[derive(Debug, Clone)]
pub(crate) struct World {
    params: Params,
    objects: Vec<Object>,
    next_id: u32,
    step: u64,
    rng: Pcg64Mcg,
    plan: Option<Box<Plan>>,
}

impl World {
    /// A world for a validated `config`, populated for step 0; `robot_rngs`
    /// drive the robot and its odometry if it drives.
    pub(crate) fn new(config: &SimConfig, rng: Pcg64Mcg, robot_rngs: (Pcg64Mcg, Pcg64Mcg)) -> Self {
        let res = config.grid.resolution;
        let grid = Rect::of_grid(&config.grid);
        let params = Params {
            shape: config.shape,
            min_objects: config.min_objects,
            max_objects: config.max_objects,
            // At least one object at step 0 (if any are allowed), so the
            // first frames are not empty.
            initial_objects: (
                config.min_objects.max(1).min(config.max_objects),
                config.max_objects,
            ),
            size: (config.radius_cells.0 * res, config.radius_cells.1 * res),
            speed: (config.speed_cells.0 * res, config.speed_cells.1 * res),
            arrival_probability: f64::from(config.arrival_probability),
            grid,
            departure: grid.grown(config.departure_margin_cells * res),
            robot_radius: f64::from(config.robot_radius_cells * res),
            clearance: f64::from(config.clearance_cells * res),
            spawn_attempts: config.spawn_attempts,
        };
        let plan = match &config.robot {
            RobotMotion::Off => None,
            RobotMotion::Drive(drive) => {
                // Twice the time the slowest object takes to cross the
                // departure region's diagonal: only an object that keeps
                // pace with the robot for that long is refused.
                let extent = params.departure.hi - params.departure.lo;
                let horizon = (2.0 * extent.length() / params.speed.0).ceil() as u64;
                Some(Box::new(Plan::new(
                    drive,
                    params.robot_radius as f32,
                    horizon,
                    robot_rngs,
                )))
            }
        };
        let mut world = Self {
            objects: Vec::with_capacity(params.max_objects),
            params,
            next_id: 0,
            step: 0,
            rng,
            plan,
        };
        world.populate();
        world
    }

    /// Starts a new episode at step 0 with fresh RNG streams.
    pub(crate) fn reset(&mut self, rng: Pcg64Mcg, robot_rngs: (Pcg64Mcg, Pcg64Mcg)) {
        self.rng = rng;
        if let Some(plan) = &mut self.plan {
            plan.reset(robot_rngs);
        }
        self.populate();
    }

    /// Where the driving robot is at the current step (`None` when it
    /// stands still).
    pub(crate) fn robot(&self) -> Option<&PlannedPose> {
        self.plan.as_deref().map(Plan::current)
    }

    pub(crate) fn objects(&self) -> &[Object] {
        &self.objects
    }

    pub(crate) fn step_index(&self) -> u64 {
        self.step
    }

    /// Places a random number of objects inside the grid for step 0.
    fn populate(&mut self) {
        self.objects.clear();
        self.next_id = 0;
        self.step = 0;
        let (lo, hi) = self.params.initial_objects;
        let target = self.rng.random_range(lo..=hi);
        for _ in 0..target {
            self.spawn(Self::draw_initial);
        }
        // Rejections may leave fewer than the minimum: top up from outside.
        while self.objects.len() < self.params.min_objects {
            if !self.spawn(Self::draw_arrival) {
                break;
            }
        }
    }

    /// One step: move, let departed objects go, maybe admit an arrival.
    pub(crate) fn advance(&mut self) {
        self.step += 1;
        if let Some(plan) = &mut self.plan {
            plan.advance();
        }
        let step = self.step;
        for o in &mut self.objects {
            o.centre = o.origin + o.velocity * (step - o.birth_step) as f32;
        }
        self.objects.retain(|o| o.depart_step > step);

        // This step's arrival lottery, drawn before any forced arrival.
        let draw: f64 = self.rng.random();
        // Below the minimum (several may leave in one step), arrivals are
        // forced until it is reached or no candidate fits this step.
        while self.objects.len() < self.params.min_objects {
            if !self.spawn(Self::draw_arrival) {
                break;
            }
        }
        if draw < self.arrival_probability(self.objects.len()) {
            self.spawn(Self::draw_arrival);
        }
    }

    /// Per-step arrival probability with `n` objects: the configured
    /// probability at `min_objects`, falling linearly to 0 at `max_objects`.
    fn arrival_probability(&self, n: usize) -> f64 {
        let p = &self.params;
        if p.max_objects <= p.min_objects || n >= p.max_objects {
            return 0.0;
        }
        let free = (p.max_objects - n.max(p.min_objects)) as f64;
        p.arrival_probability * free / (p.max_objects - p.min_objects) as f64
    }

    /// Draws up to `spawn_attempts` candidates from `draw` and admits the
    /// first one that can live its whole life without a collision; returns
    /// whether one was admitted.
    fn spawn(&mut self, draw: fn(&mut Self) -> Draw) -> bool {
        if self.objects.len() >= self.params.max_objects {
            return false;
        }
        for _ in 0..self.params.spawn_attempts {
            let Draw {
                shape,
                size,
                centre,
                velocity,
            } = draw(self);
            let (centre, velocity) = match self.robot() {
                None => (centre, velocity),
                Some(at) => (
                    at.odom_from_robot.point(centre),
                    at.odom_from_robot.vector(velocity),
                ),
            };
            let Some(life) = self.life(centre, velocity) else {
                continue;
            };
            let candidate = Object {
                id: self.next_id,
                shape,
                size,
                centre,
                velocity,
                origin: centre,
                birth_step: self.step,
                depart_step: self.step + life + 1,
            };
            if self.is_clear(&candidate) {
                self.objects.push(candidate);
                self.next_id = self.next_id.wrapping_add(1);
                return true;
            }
        }
        false
    }

    /// How many steps after now an object born now at `centre` with
    /// `velocity` still exists (its last step is now + life), or `None` if
    /// it would never leave (a robot standing still) or not within the
    /// plan's horizon (a driving one).
    fn life(&self, centre: Vec2, velocity: Vec2) -> Option<u64> {
        let Some(plan) = &self.plan else {
            let exit = self.params.departure.exit_time(centre, velocity);
            // `exit` is finite: speeds are positive, so one axis moves.
            return (exit >= 0.0 && exit.is_finite()).then(|| exit.floor() as u64);
        };
        // It departs at the first step its centre is outside the departure
        // region around the robot's pose at that step.
        (1..=plan.horizon)
            .find(|&k| {
                let at = plan.poses[k as usize]
                    .robot_from_odom
                    .point(centre + velocity * k as f32);
                !self.params.departure.contains(at)
            })
            .map(|k| k - 1)
    }

    /// Whether `c` (born now) stays clear of the robot and of every object
    /// for as long as both exist.
    fn is_clear(&self, c: &Object) -> bool {
        let now = self.step;
        let c_life = (c.depart_step - 1 - now) as f64;
        let c_pos = c.centre.as_dvec2();
        let c_vel = c.velocity.as_dvec2();
        let c_radius = f64::from(c.bounding_radius());

        let robot_clear = match &self.plan {
            None => closest_approach(c_pos, c_vel, c_life) > c_radius + self.params.robot_radius,
            Some(plan) => self.clear_of_plan(c, plan),
        };
        if !robot_clear {
            return false;
        }
        self.objects.iter().all(|o| {
            // Every listed object exists now, so depart_step > now.
            let shared = c_life.min((o.depart_step - 1 - now) as f64);
            let gap = closest_approach(
                c_pos - o.centre.as_dvec2(),
                c_vel - o.velocity.as_dvec2(),
                shared,
            );
            gap > c_radius + f64::from(o.bounding_radius()) + self.params.clearance
        })
    }

    /// Whether `c` (born now) keeps its bounding radius plus the robot
    /// radius plus the clearance from the driving robot's centre over its
    /// whole life, at every step and along every step's chord (both move
    /// straight within a step, so each step's closest approach is in closed
    /// form).
    fn clear_of_plan(&self, c: &Object, plan: &Plan) -> bool {
        let p = &self.params;
        let reach = f64::from(c.bounding_radius()) + p.robot_radius + p.clearance;
        let last = c.depart_step - 1 - self.step;
        let apart = |k: u64| {
            (c.centre + c.velocity * k as f32 - plan.poses[k as usize].position()).as_dvec2()
        };
        let mut before = apart(0);
        if before.length() <= reach {
            return false;
        }
        (1..=last).all(|k| {
            let now = apart(k);
            let gap = closest_approach(before, now - before, 1.0);
            before = now;
            gap > reach
        })
    }

    fn draw_shape_and_size(&mut self) -> (Shape, f32) {
        let shape = match self.params.shape {
            ShapeMode::Circle => Shape::Circle,
            ShapeMode::Square => Shape::Square,
            ShapeMode::Mixed => {
                if self.rng.random::<bool>() {
                    Shape::Square
                } else {
                    Shape::Circle
                }
            }
        };
        let (lo, hi) = self.params.size;
        (shape, self.rng.random_range(lo..=hi))
    }

    fn draw_speed(&mut self) -> f32 {
        let (lo, hi) = self.params.speed;
        self.rng.random_range(lo..=hi)
    }

    fn draw_point_in(&mut self, r: Rect) -> Vec2 {
        r.sample(&mut self.rng)
    }

    /// A candidate for step 0: anywhere in the grid, any direction.
    fn draw_initial(&mut self) -> Draw {
        let (shape, size) = self.draw_shape_and_size();
        let centre = self.draw_point_in(self.params.grid);
        let heading = self
            .rng
            .random_range(-std::f32::consts::PI..std::f32::consts::PI);
        let velocity = Vec2::from_angle(heading) * self.draw_speed();
        Draw {
            shape,
            size,
            centre,
            velocity,
        }
    }

    /// An arrival: just outside the border (its bounding circle touching the
    /// grid from outside), heading for a random point of the grid.
    fn draw_arrival(&mut self) -> Draw {
        let (shape, size) = self.draw_shape_and_size();
        let band = self.params.grid.grown(bounding_radius(shape, size));
        let extent = band.hi - band.lo;
        let along = self.rng.random_range(0.0..2.0 * (extent.x + extent.y));
        let centre = point_on_perimeter(band, along);
        let target = self.draw_point_in(self.params.grid);
        let velocity = (target - centre).normalize_or_zero() * self.draw_speed();
        Draw {
            shape,
            size,
            centre,
            velocity,
        }
    }
}

/// The point `along` metres counter-clockwise around the rectangle's
/// perimeter, starting at its `lo` corner.
fn point_on_perimeter(r: Rect, along: f32) -> Vec2 {
    let e = r.hi - r.lo;
    if along < e.x {
        Vec2::new(r.lo.x + along, r.lo.y)
    } else if along < e.x + e.y {
        Vec2::new(r.hi.x, r.lo.y + (along - e.x))
    } else if along < 2.0 * e.x + e.y {
        Vec2::new(r.hi.x - (along - e.x - e.y), r.hi.y)
    } else {
        Vec2::new(r.lo.x, (r.hi.y - (along - 2.0 * e.x - e.y)).max(r.lo.y))
    }
}

/// The smallest `|d + w·t|` over `t ∈ [0, t_max]`: the closest approach of
/// two straight-line motions with relative position `d` and relative velocity
/// `w` (or of one motion to the origin).
pub(crate) fn closest_approach(d: DVec2, w: DVec2, t_max: f64) -> f64 {
    let ww = w.length_squared();
    let t = if ww > 0.0 {
        (-d.dot(w) / ww).clamp(0.0, t_max.max(0.0))
    } else {
        0.0
    };
    (d + w * t).length()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_approach_is_analytic() {
        // Passing the origin at distance 1 at t = 5.
        let d = DVec2::new(-5.0, 1.0);
        let w = DVec2::new(1.0, 0.0);
        assert!((closest_approach(d, w, 100.0) - 1.0).abs() < 1e-12);
        // The interval ends before the closest point.
        assert!((closest_approach(d, w, 2.0) - (9.0f64 + 1.0).sqrt()).abs() < 1e-12);
        // Moving away: closest at t = 0.
        assert!((closest_approach(-d, w, 100.0) - 26f64.sqrt()).abs() < 1e-12);
        // No relative motion.
        assert_eq!(closest_approach(d, DVec2::ZERO, 10.0), d.length());
    }

    #[test]
    fn exit_time_of_the_grid_rectangle() {
        let grid = GridSpec::default();
        let r = Rect::of_grid(&grid);
        assert_eq!(r.hi, Vec2::new(45.5, 25.5));
        assert_eq!(r.lo, Vec2::new(-4.5, -24.5));
        assert_eq!(r.exit_time(Vec2::ZERO, Vec2::new(0.5, 0.0)), 91.0);
        assert_eq!(r.exit_time(Vec2::ZERO, Vec2::new(-1.0, -1.0)), 4.5);
        assert!(r.exit_time(Vec2::new(50.0, 0.0), Vec2::new(1.0, 0.0)) < 0.0);
    }

    #[test]
    fn perimeter_walk_stays_on_the_border() {
        let r = Rect {
            lo: Vec2::new(-1.0, -2.0),
            hi: Vec2::new(3.0, 4.0),
        };
        let total = 2.0 * (4.0 + 6.0);
        for k in 0..200 {
            let p = point_on_perimeter(r, total * k as f32 / 200.0);
            let on_x = p.x == r.lo.x || p.x == r.hi.x;
            let on_y = p.y == r.lo.y || p.y == r.hi.y;
            assert!(on_x || on_y, "{p:?} is not on the border");
            assert!(p.cmpge(r.lo).all() && p.cmple(r.hi).all());
        }
    }

    #[test]
    fn square_bounding_radius_is_circumscribed() {
        let o = Object::new(0, Shape::Square, Vec2::ZERO, Vec2::ZERO, 1.0);
        assert!((o.bounding_radius() - 2f32.sqrt()).abs() < 1e-6);
        assert!(o.contains(Vec2::new(0.99, -0.99)));
        assert!(!o.contains(Vec2::new(1.0, 0.0)));
    }
}
