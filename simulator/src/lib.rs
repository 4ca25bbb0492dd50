//! The simulator: a robot with a 2D laser scanner, standing at the
//! robot-frame origin or driving ([`robot`]) through either world, and
//! objects moving around it.
//! Two motion models:
//!
//! * the paper's scenario (§Experimental Results, the default, [`Motion::Crossing`]):
//!   a varying number of circles and/or axis-aligned squares crossing an
//!   empty grid at constant velocities without ever colliding;
//! * people ([`Motion::People`]): people and pairs walking, stopping and
//!   turning among walls and boxes drawn per episode (rooms, corridors,
//!   clutter), at the scale of a real scanner.
//!
//! Modules:
//!
//! * [`world`] — the paper's objects, arrivals, departures and the
//!   collision-free look-ahead (around the driving robot's planned path when
//!   it drives);
//! * [`structure`] — walls and boxes, the scene kinds, exact ray/segment
//!   intersection and the structure's truth rule;
//! * [`people`] — the people motion model;
//! * [`robot`] — the driving robot (`--robot-motion drive`): its profile,
//!   its collision avoidance and its odometry;
//! * [`scanner`] — analytic ray casting with REP 117 ranges, noise and
//!   device quirks;
//! * [`truth`] — the ground-truth raster (a cell is occupied iff its centre
//!   lies inside an object, or structure occupies it);
//! * [`cli`] — the named presets (`--world paper`, `--world people-indoor`).
//!
//! **Determinism.** A [`Simulator`] is a pure function of its config and
//! seed: the same seed gives bit-identical scans and truth on every run and
//! machine ([`Pcg64Mcg`] and rand's float sampling are portable). The seed
//! is split into two independent streams, one for the world and one for the
//! scanner noise, so the world's evolution does not depend on whether, how
//! often, or with how much noise it is scanned.
//!
//! The structure of an episode is drawn from the world stream first, before
//! any mover. A driving robot has two more streams of its own, one for its
//! manoeuvres and one for its odometry's errors (so noise on the published
//! pose changes nothing else).
//!
//! **Frames.** A robot standing still is the world frame's origin: the
//! world is simulated in the robot frame, as it always was. A driving
//! robot's world lives in the odometry frame, and each step the structure
//! and the movers are moved into the current sensor frame before the scan
//! is cast and the truth rasterised; everything a [`Simulator`] hands out
//! (scans, truth, objects, structure) is in the current sensor frame, and
//! [`Simulator::true_pose`] / [`Simulator::odometry_pose`] say where that
//! frame is.
//!
//! **Cost.** Nothing allocates after construction, `reset` included: the
//! object and structure lists have their room from the start, and scans and
//! truth are written into caller buffers. A scanner standing still computes
//! the structure's beam ranges and raster once per episode and each step
//! only adds the movers; a driving one recomputes them every step.
//!
//! One step of the paper's scenario, in order: every object moves, objects
//! past the departure margin leave, and at most one new object may arrive.

pub mod cli;
pub mod people;
pub mod robot;
pub mod scanner;
pub mod structure;
pub mod truth;
pub mod world;

use rand::{RngCore, SeedableRng};
use rand_pcg::Pcg64Mcg;
use thiserror::Error;

use common::geometry::{GridSpec, GridSpecError};
use common::msg::{MAX_OBJECTS, ObjectState, ScanMsg};
use common::scan::ScanGeometry;

pub use people::{PeopleConfig, PeopleConfigError};
pub use robot::{DriveConfig, DriveConfigError, RobotMotion, RobotPose};
pub use scanner::{NoReturn, Scanner, ScannerConfig, ScannerConfigError};
pub use structure::{Structure, StructureConfig, StructureConfigError};
pub use world::{Object, Shape};

/// First episode seed of held-out evaluation. Training draws its episodes
/// from the seeds `[0, dataset_size)` and refuses a `dataset_size` above this
/// value, so evaluation on seeds `EVAL_SEED_BASE..` never sees an episode the
/// network was trained on.
pub const EVAL_SEED_BASE: u64 = 1_000_000_000;

common::named_values! {
    /// Which shapes the simulator creates (`--shape`).
    pub enum ShapeMode {
        /// Only circles (the paper's scenario).
        Circle => "circle",
        /// Only axis-aligned squares.
        Square => "square",
        /// Each object is a circle or a square with equal probability.
        Mixed => "mixed",
    }
}

/// How the objects move.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// The paper's: straight lines across an empty grid, sizes in cells and
    /// speeds in cells per step (the `*_cells` fields of [`SimConfig`]).
    Crossing,
    /// People among static structure, in metres and metres per second
    /// (boxed: it is large, and a `SimConfig` travels in plans and sources).
    People(Box<PeopleConfig>),
}

/// Everything that defines a simulated scenario. `Default` is the paper's
/// scenario, whose sizes are in cells (scaled by the grid resolution) so it
/// keeps its look on any grid; [`Motion::People`] is in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    pub grid: GridSpec,
    /// How objects move; the fields below marked "crossing" apply only to
    /// [`Motion::Crossing`].
    pub motion: Motion,
    /// Crossing: which shapes.
    pub shape: ShapeMode,
    /// Fewest objects: below it an arrival is attempted every step.
    pub min_objects: usize,
    /// Most objects, at most [`MAX_OBJECTS`] (what a `truth` message lists).
    pub max_objects: usize,
    /// Crossing: range of the radius of a circle / half side of a square, cells, drawn uniformly.
    pub radius_cells: (f32, f32),
    /// Crossing: range of the speed, cells per step, drawn uniformly. Must be positive
    /// so that every object eventually leaves.
    pub speed_cells: (f32, f32),
    /// Per-step probability of an arrival with `min_objects` present; it falls
    /// linearly to 0 at `max_objects`.
    pub arrival_probability: f32,
    /// Crossing: how far outside the grid border (cells) an object's centre must be
    /// before it leaves; must exceed the largest bounding radius so that
    /// objects leave (and arrive) fully outside the grid.
    pub departure_margin_cells: f32,
    /// Crossing: no object's bounding circle ever comes within this distance (cells) of
    /// the robot.
    pub robot_radius_cells: f32,
    /// Crossing: extra gap (cells) kept between the bounding circles of any two objects.
    pub clearance_cells: f32,
    /// Crossing: candidates drawn per attempted spawn before giving up until the next step.
    pub spawn_attempts: u32,
    pub scanner: ScannerConfig,
    /// Whether the robot stands still (the default) or drives.
    pub robot: RobotMotion,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            grid: GridSpec::default(),
            motion: Motion::Crossing,
            shape: ShapeMode::Circle,
            min_objects: 2,
            max_objects: 12,
            radius_cells: (1.0, 2.0),
            speed_cells: (0.3, 1.5),
            arrival_probability: 0.2,
            departure_margin_cells: 4.0,
            robot_radius_cells: 1.0,
            clearance_cells: 0.1,
            spawn_attempts: 32,
            scanner: ScannerConfig::default(),
            robot: RobotMotion::Off,
        }
    }
}

/// The grid the people-indoor world is made for: 80 × 80 cells of 0.2 m
/// (16 m × 16 m) with the robot at the centre, as suits a 270° scanner of
/// 11 m range. 0.2 m is the coarsest common resolution at which the
/// smallest person (radius 0.15 m) always covers a cell centre.
pub const PEOPLE_INDOOR_GRID: GridSpec = GridSpec {
    width: 80,
    height: 80,
    resolution: 0.2,
    robot_row: 40,
    robot_col: 40,
};

impl SimConfig {
    /// The people-indoor world on `grid` (normally [`PEOPLE_INDOOR_GRID`]):
    /// rooms, corridors and clutter ([`StructureConfig::default`]), 1–8
    /// people ([`PeopleConfig::default`]: 0.15–0.35 m, 0.3–1.8 m/s at
    /// 7.5 Hz, stops, pairs), arrivals at 5% per step at the minimum, and the
    /// legtracker scanner ([`ScannerConfig::legtracker`]).
    pub fn people_indoor(grid: GridSpec) -> Self {
        Self {
            grid,
            motion: Motion::People(Box::default()),
            min_objects: 1,
            max_objects: 8,
            arrival_probability: 0.05,
            scanner: ScannerConfig::legtracker(),
            ..Self::default()
        }
    }
}

/// Why a [`SimConfig`] is unusable.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimConfigError {
    /// The grid spec is invalid.
    #[error(transparent)]
    Grid(#[from] GridSpecError),
    /// The scanner config is invalid.
    #[error(transparent)]
    Scanner(#[from] ScannerConfigError),
    /// `min_objects > max_objects`.
    #[error("Unable to keep between {min} and {max} objects since min_objects exceeds max_objects")]
    ObjectCounts { min: usize, max: usize },
    /// `max_objects` exceeds what a `truth` message lists.
    #[error(
        "Unable to simulate up to {0} objects since a truth message lists at most {MAX_OBJECTS}"
    )]
    TooManyObjects(usize),
    /// The radius range is not finite, not positive or not ordered.
    #[error(
        "Unable to draw object radii from [{0}, {1}] cells since the bounds must be finite, positive and ordered"
    )]
    Radius(f32, f32),
    /// The speed range is not finite, not positive or not ordered.
    #[error(
        "Unable to draw object speeds from [{0}, {1}] cells per step since the bounds must be finite, positive and ordered"
    )]
    Speed(f32, f32),
    /// The arrival probability is outside `[0, 1]`.
    #[error("Unable to use an arrival probability of {0} since it must be within [0, 1]")]
    ArrivalProbability(f32),
    /// The departure margin does not exceed the largest bounding radius.
    #[error(
        "Unable to let objects arrive and leave outside the grid since departure_margin_cells = {margin} must exceed the largest bounding radius, {needed} cells"
    )]
    DepartureMargin { margin: f32, needed: f32 },
    /// The robot radius is negative or not finite.
    #[error("Unable to keep objects {0} cells from the robot since it must be finite and >= 0")]
    RobotRadius(f32),
    /// The clearance is negative or not finite.
    #[error("Unable to keep objects {0} cells apart since it must be finite and >= 0")]
    Clearance(f32),
    /// `spawn_attempts` is zero.
    #[error("Unable to spawn objects since spawn_attempts is 0")]
    SpawnAttempts,
    /// The people motion model is invalid.
    #[error(transparent)]
    People(#[from] PeopleConfigError),
    /// The structure the people walk among is invalid.
    #[error(transparent)]
    Structure(#[from] StructureConfigError),
    /// The driving robot's profile or odometry is invalid.
    #[error(transparent)]
    Drive(#[from] DriveConfigError),
    /// The grid's cells are too coarse for the smallest person.
    #[error(
        "Unable to simulate people of radius {radius} m on cells of {resolution} m since a person must cover a cell centre wherever it stands (cells of at most {max} m; the people-indoor grid is 80x80 cells of 0.2 m with the robot at row 40, column 40)"
    )]
    CellsTooCoarse {
        radius: f32,
        resolution: f32,
        max: f32,
    },
}

impl SimConfig {
    /// Checks every parameter; [`Simulator::new`] calls it.
    pub fn validate(&self) -> Result<(), SimConfigError> {
        self.grid.validate()?;
        self.scanner.resolve(&self.grid)?;
        if let RobotMotion::Drive(drive) = &self.robot {
            drive.validate()?;
        }
        if let Motion::People(people) = &self.motion {
            return self.validate_people(people);
        }
        if self.min_objects > self.max_objects {
            return Err(SimConfigError::ObjectCounts {
                min: self.min_objects,
                max: self.max_objects,
            });
        }
        if self.max_objects > MAX_OBJECTS {
            return Err(SimConfigError::TooManyObjects(self.max_objects));
        }
        let positive_range =
            |(lo, hi): (f32, f32)| lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi;
        if !positive_range(self.radius_cells) {
            return Err(SimConfigError::Radius(
                self.radius_cells.0,
                self.radius_cells.1,
            ));
        }
        if !positive_range(self.speed_cells) {
            return Err(SimConfigError::Speed(
                self.speed_cells.0,
                self.speed_cells.1,
            ));
        }
        if !(0.0..=1.0).contains(&self.arrival_probability) {
            return Err(SimConfigError::ArrivalProbability(self.arrival_probability));
        }
        let needed = match self.shape {
            ShapeMode::Circle => self.radius_cells.1,
            ShapeMode::Square | ShapeMode::Mixed => self.radius_cells.1 * std::f32::consts::SQRT_2,
        };
        if !(self.departure_margin_cells.is_finite() && self.departure_margin_cells > needed) {
            return Err(SimConfigError::DepartureMargin {
                margin: self.departure_margin_cells,
                needed,
            });
        }
        if !(self.robot_radius_cells.is_finite() && self.robot_radius_cells >= 0.0) {
            return Err(SimConfigError::RobotRadius(self.robot_radius_cells));
        }
        if !(self.clearance_cells.is_finite() && self.clearance_cells >= 0.0) {
            return Err(SimConfigError::Clearance(self.clearance_cells));
        }
        if self.spawn_attempts == 0 {
            return Err(SimConfigError::SpawnAttempts);
        }
        Ok(())
    }

    /// The checks of the people model: its own parameters and structure,
    /// the counts and arrival probability shared with the paper's, and a
    /// grid fine enough that every person covers a cell centre wherever it
    /// stands (radius ≥ half a cell diagonal), so no person is ever absent
    /// from truth.
    fn validate_people(&self, people: &PeopleConfig) -> Result<(), SimConfigError> {
        people.validate()?;
        people.structure.validate()?;
        if self.min_objects > self.max_objects {
            return Err(SimConfigError::ObjectCounts {
                min: self.min_objects,
                max: self.max_objects,
            });
        }
        if self.max_objects > MAX_OBJECTS {
            return Err(SimConfigError::TooManyObjects(self.max_objects));
        }
        if !(0.0..=1.0).contains(&self.arrival_probability) {
            return Err(SimConfigError::ArrivalProbability(self.arrival_probability));
        }
        let max = people.radius_m.0 * std::f32::consts::SQRT_2;
        if self.grid.resolution > max {
            return Err(SimConfigError::CellsTooCoarse {
                radius: people.radius_m.0,
                resolution: self.grid.resolution,
                max,
            });
        }
        Ok(())
    }
}

/// A caller's buffer is shorter than the data to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("Unable to write {needed} values since the buffer holds only {got}")]
pub struct BufferTooSmall {
    pub needed: usize,
    pub got: usize,
}

/// The movers of either motion model (the people's world, with its
/// structure, boxed: it is twice the size of the paper's).
#[derive(Debug, Clone)]
enum Movers {
    Crossing(world::World),
    People(Box<people::PeopleWorld>),
}

impl Movers {
    fn objects(&self) -> &[Object] {
        match self {
            Movers::Crossing(w) => w.objects(),
            Movers::People(w) => w.objects(),
        }
    }
}

/// What a driving robot sees: the structure and the movers moved into its
/// current sensor frame (refreshed every step).
#[derive(Debug, Clone)]
struct SensorView {
    structure: Structure,
    objects: Vec<Object>,
}

/// The world plus its scanner, stepping one scan period at a time.
#[derive(Debug, Clone)]
pub struct Simulator {
    config: SimConfig,
    scanner: Scanner,
    movers: Movers,
    sensor_rng: Pcg64Mcg,
    /// Raw beam ranges to the structure (`+inf` where none), in the current
    /// sensor frame.
    structure_ranges: Vec<f32>,
    /// The structure's truth raster, in the current sensor frame.
    structure_cells: Vec<u8>,
    /// `Some` iff the robot drives.
    view: Option<Box<SensorView>>,
}

/// The independent streams of a seed.
struct Streams {
    world: Pcg64Mcg,
    sensor: Pcg64Mcg,
    /// The driving robot's manoeuvres and its odometry's errors (drawn
    /// after the others, so they are what they always were).
    robot: (Pcg64Mcg, Pcg64Mcg),
}

fn streams(seed: u64) -> Streams {
    let mut master = Pcg64Mcg::seed_from_u64(seed);
    let mut next = || Pcg64Mcg::seed_from_u64(master.next_u64());
    let (world, sensor) = (next(), next());
    let robot = (next(), next());
    Streams {
        world,
        sensor,
        robot,
    }
}

impl Simulator {
    /// A simulator at step 0 of the episode of `seed`, with its initial
    /// objects already inside the grid.
    pub fn new(config: SimConfig, seed: u64) -> Result<Self, SimConfigError> {
        config.validate()?;
        let scanner = Scanner::new(&config.scanner, &config.grid)?;
        let streams = streams(seed);
        let movers = match &config.motion {
            Motion::Crossing => {
                Movers::Crossing(world::World::new(&config, streams.world, streams.robot))
            }
            Motion::People(people) => Movers::People(Box::new(people::PeopleWorld::new(
                &config,
                people,
                streams.world,
                streams.robot,
            ))),
        };
        let view = matches!(config.robot, RobotMotion::Drive(_)).then(|| {
            Box::new(SensorView {
                structure: Structure::empty(),
                objects: Vec::with_capacity(config.max_objects),
            })
        });
        let mut sim = Self {
            structure_ranges: vec![f32::INFINITY; scanner.geometry().beam_count],
            structure_cells: vec![0; config.grid.cells()],
            config,
            scanner,
            movers,
            sensor_rng: streams.sensor,
            view,
        };
        sim.bake_structure();
        Ok(sim)
    }

    /// Starts the episode of `seed` at step 0, exactly as [`Simulator::new`]
    /// would, reusing the buffers.
    pub fn reset(&mut self, seed: u64) {
        let streams = streams(seed);
        match &mut self.movers {
            Movers::Crossing(w) => w.reset(streams.world, streams.robot),
            Movers::People(w) => w.reset(streams.world, streams.robot),
        }
        self.sensor_rng = streams.sensor;
        self.bake_structure();
    }

    /// Computes the structure's ranges and raster: once per episode for a
    /// robot standing still (neither it nor the structure moves), and of
    /// every step's sensor frame for a driving one, whose view of the
    /// movers it refreshes too.
    fn bake_structure(&mut self) {
        let w = match &self.movers {
            Movers::People(w) => w,
            Movers::Crossing(w) => {
                // The paper's world never has structure: the buffers stay as
                // built, and only the objects move into the sensor frame.
                if let (Some(view), Some(robot)) = (&mut self.view, w.robot()) {
                    let frame = &robot.robot_from_odom;
                    view.objects.clear();
                    view.objects
                        .extend(w.objects().iter().map(|o| o.moved(frame)));
                }
                return;
            }
        };
        let structure = match (&mut self.view, w.robot()) {
            (Some(view), Some(robot)) => {
                let frame = robot.robot_from_odom();
                w.structure().moved_into(frame, &mut view.structure);
                view.objects.clear();
                view.objects
                    .extend(w.objects().iter().map(|o| o.moved(frame)));
                &view.structure
            }
            _ => w.structure(),
        };
        self.scanner
            .structure_ranges_into(structure, &mut self.structure_ranges)
            .expect("sized for the scanner");
        self.structure_cells.fill(0);
        structure::rasterise_structure(&self.config.grid, structure, &mut self.structure_cells);
    }

    /// Advances one step: move (the robot first, if it drives), depart,
    /// arrive.
    pub fn step(&mut self) {
        match &mut self.movers {
            Movers::Crossing(w) => w.advance(),
            Movers::People(w) => w.advance(),
        }
        if self.view.is_some() {
            self.bake_structure();
        }
    }

    /// Steps since the episode started (0 right after `new`/`reset`).
    pub fn step_index(&self) -> u64 {
        match &self.movers {
            Movers::Crossing(w) => w.step_index(),
            Movers::People(w) => w.step_index(),
        }
    }

    /// The objects at the current step, in order of arrival, in the
    /// current sensor frame.
    pub fn objects(&self) -> &[Object] {
        match &self.view {
            Some(view) => &view.objects,
            None => self.movers.objects(),
        }
    }

    /// The static structure of the episode in the current sensor frame
    /// (`None` for the paper's world, which has none).
    pub fn structure(&self) -> Option<&Structure> {
        match (&self.movers, &self.view) {
            (Movers::Crossing(_), _) => None,
            (Movers::People(_), Some(view)) => Some(&view.structure),
            (Movers::People(w), None) => Some(w.structure()),
        }
    }

    /// The driving robot's true and reported poses at the current step, if
    /// it drives.
    fn robot_poses(&self) -> Option<(RobotPose, RobotPose)> {
        match &self.movers {
            Movers::People(w) => w.robot().map(|r| (r.pose(), r.odometry())),
            Movers::Crossing(w) => w.robot().map(|r| (r.pose, r.odometry)),
        }
    }

    /// Where the sensor truly is at the current step, `odom_from_robot`
    /// (the odometry frame is the sensor frame of the episode's first step):
    /// what the scans and the truth are taken from. The identity for a
    /// robot standing still.
    pub fn true_pose(&self) -> RobotPose {
        self.robot_poses()
            .map_or(RobotPose::default(), |(pose, _)| pose)
    }

    /// The pose the robot's odometry reports at the current step (the true
    /// pose with the configured noise and drift; exactly the true pose
    /// without them): what [`Self::scan_into_msg`] publishes and a filter
    /// compensates by. `None` for a robot standing still, whose scans carry
    /// no pose.
    pub fn odometry_pose(&self) -> Option<RobotPose> {
        self.robot_poses().map(|(_, odometry)| odometry)
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The resolved beam layout of every scan.
    pub fn scan_geometry(&self) -> &ScanGeometry {
        self.scanner.geometry()
    }

    /// Scans the current step into the first `beam_count` entries of
    /// `ranges`, with noise drawn from the sensor stream.
    pub fn scan_into(&mut self, ranges: &mut [f32]) -> Result<(), BufferTooSmall> {
        self.scanner
            .cast_onto_into(&self.structure_ranges, self.objects(), ranges)?;
        self.scanner.add_noise(&mut self.sensor_rng, ranges);
        self.scanner.add_quirks(&mut self.sensor_rng, ranges);
        Ok(())
    }

    /// Scans the current step into a scan message: the scanner's geometry
    /// fields, the ranges (a `ScanMsg` always has room for every beam) and,
    /// for a driving robot, its odometry pose ([`Self::odometry_pose`],
    /// valid); a robot standing still leaves `pose` as it was (a zeroed
    /// message: no pose). The stream fields (`seq`, `stamp_ns`, `episode`,
    /// `flags`, `scan_time`) are the publisher's to set.
    pub fn scan_into_msg(&mut self, msg: &mut ScanMsg) {
        let g = *self.scanner.geometry();
        msg.beam_count = g.beam_count as u32;
        msg.angle_min = g.angle_min;
        msg.angle_increment = g.angle_increment;
        msg.range_min = g.range_min;
        msg.range_max = g.range_max;
        // The simulated scanner takes all beams at one instant.
        msg.time_increment = 0.0;
        self.scan_into(&mut msg.ranges).expect(
            "a ScanMsg holds MAX_BEAMS ranges and the scanner config is validated against it",
        );
        if let Some(pose) = self.odometry_pose() {
            msg.pose = pose.scan_pose();
        }
    }

    /// The ground-truth raster of the current step into the first
    /// `grid.cells()` entries of `cells` (see [`truth`] for the rule):
    /// structure and movers.
    pub fn truth_into(&self, cells: &mut [u8]) -> Result<(), BufferTooSmall> {
        truth::rasterise_onto(
            &self.config.grid,
            &self.structure_cells,
            self.objects(),
            cells,
        )
    }

    /// Writes the current movers as message states into `out`, returning
    /// how many were written (all of them if `out` has `max_objects` room).
    /// Structure is static and not listed: it is in the truth raster only.
    /// Like the truth, they are in the current sensor frame; a driving
    /// robot's velocities are the movers' own (in the world) turned into its
    /// axes, not their motion relative to the robot.
    pub fn object_states_into(&self, out: &mut [ObjectState]) -> usize {
        let objects = self.objects();
        let n = objects.len().min(out.len());
        for (state, object) in out.iter_mut().zip(objects) {
            *state = object.state();
        }
        n
    }
}
