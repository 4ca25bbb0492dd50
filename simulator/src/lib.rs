//! The simulator of the paper's scenario (§Experimental Results): a static
//! robot at the robot-frame origin with a 2D laser scanner, and a varying
//! number of circles and/or axis-aligned squares moving past it at constant
//! velocities without ever colliding.
//!
//! * [`world`] — objects, arrivals, departures and the collision-free
//!   look-ahead;
//! * [`scanner`] — analytic ray casting with REP 117 ranges and noise;
//! * [`truth`] — the ground-truth raster (a cell is occupied iff its centre
//!   lies inside an object).
//!
//! **Determinism.** A [`Simulator`] is a pure function of its config and
//! seed: the same seed gives bit-identical scans and truth on every run and
//! machine ([`Pcg64Mcg`] and rand's float sampling are portable). The seed
//! is split into two independent streams, one for the world and one for the
//! scanner noise, so the world's evolution does not depend on whether, how
//! often, or with how much noise it is scanned.
//!
//! **Cost.** Nothing allocates after construction: the object list has room
//! for `max_objects`, and scans and truth are written into caller buffers.
//!
//! One step of the paper's scenario, in order: every object moves, objects
//! past the departure margin leave, and at most one new object may arrive.

pub mod cli;
pub mod scanner;
pub mod truth;
pub mod world;

use rand::{RngCore, SeedableRng};
use rand_pcg::Pcg64Mcg;
use thiserror::Error;

use common::geometry::{GridSpec, GridSpecError};
use common::msg::{MAX_OBJECTS, ObjectState, ScanMsg};
use common::scan::ScanGeometry;

pub use scanner::{Scanner, ScannerConfig, ScannerConfigError};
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

/// Everything that defines a simulated scenario; sizes are in cells (scaled
/// by the grid resolution) so a scenario keeps its look on any grid.
/// `Default` is the paper's scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    pub grid: GridSpec,
    pub shape: ShapeMode,
    /// Fewest objects: below it an arrival is attempted every step.
    pub min_objects: usize,
    /// Most objects, at most [`MAX_OBJECTS`] (what a `truth` message lists).
    pub max_objects: usize,
    /// Range of the radius of a circle / half side of a square, cells, drawn uniformly.
    pub radius_cells: (f32, f32),
    /// Range of the speed, cells per step, drawn uniformly. Must be positive
    /// so that every object eventually leaves.
    pub speed_cells: (f32, f32),
    /// Per-step probability of an arrival with `min_objects` present; it falls
    /// linearly to 0 at `max_objects`.
    pub arrival_probability: f32,
    /// How far outside the grid border (cells) an object's centre must be
    /// before it leaves; must exceed the largest bounding radius so that
    /// objects leave (and arrive) fully outside the grid.
    pub departure_margin_cells: f32,
    /// No object's bounding circle ever comes within this distance (cells) of
    /// the robot.
    pub robot_radius_cells: f32,
    /// Extra gap (cells) kept between the bounding circles of any two objects.
    pub clearance_cells: f32,
    /// Candidates drawn per attempted spawn before giving up until the next step.
    pub spawn_attempts: u32,
    pub scanner: ScannerConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            grid: GridSpec::default(),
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
}

impl SimConfig {
    /// Checks every parameter; [`Simulator::new`] calls it.
    pub fn validate(&self) -> Result<(), SimConfigError> {
        self.grid.validate()?;
        self.scanner.resolve(&self.grid)?;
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
}

/// A caller's buffer is shorter than the data to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("Unable to write {needed} values since the buffer holds only {got}")]
pub struct BufferTooSmall {
    pub needed: usize,
    pub got: usize,
}

/// The world plus its scanner, stepping one scan period at a time.
#[derive(Debug, Clone)]
pub struct Simulator {
    config: SimConfig,
    scanner: Scanner,
    world: world::World,
    sensor_rng: Pcg64Mcg,
}

/// The independent world and sensor streams of a seed.
fn streams(seed: u64) -> (Pcg64Mcg, Pcg64Mcg) {
    let mut master = Pcg64Mcg::seed_from_u64(seed);
    let world = Pcg64Mcg::seed_from_u64(master.next_u64());
    let sensor = Pcg64Mcg::seed_from_u64(master.next_u64());
    (world, sensor)
}

impl Simulator {
    /// A simulator at step 0 of the episode of `seed`, with its initial
    /// objects already inside the grid.
    pub fn new(config: SimConfig, seed: u64) -> Result<Self, SimConfigError> {
        config.validate()?;
        let scanner = Scanner::new(&config.scanner, &config.grid)?;
        let (world_rng, sensor_rng) = streams(seed);
        let world = world::World::new(&config, world_rng);
        Ok(Self {
            config,
            scanner,
            world,
            sensor_rng,
        })
    }

    /// Starts the episode of `seed` at step 0, exactly as [`Simulator::new`]
    /// would, reusing the buffers.
    pub fn reset(&mut self, seed: u64) {
        let (world_rng, sensor_rng) = streams(seed);
        self.world.reset(world_rng);
        self.sensor_rng = sensor_rng;
    }

    /// Advances one step: move, depart, arrive.
    pub fn step(&mut self) {
        self.world.advance();
    }

    /// Steps since the episode started (0 right after `new`/`reset`).
    pub fn step_index(&self) -> u64 {
        self.world.step_index()
    }

    /// The objects at the current step, in order of arrival.
    pub fn objects(&self) -> &[Object] {
        self.world.objects()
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
        self.scanner.cast_into(self.world.objects(), ranges)?;
        self.scanner.add_noise(&mut self.sensor_rng, ranges);
        Ok(())
    }

    /// Scans the current step into a scan message: the scanner's geometry
    /// fields and the ranges (a `ScanMsg` always has room for every beam).
    /// The stream fields (`seq`, `stamp_ns`, `episode`, `flags`,
    /// `scan_time`) are the publisher's to set.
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
    }

    /// The ground-truth raster of the current step into the first
    /// `grid.cells()` entries of `cells` (see [`truth`] for the rule).
    pub fn truth_into(&self, cells: &mut [u8]) -> Result<(), BufferTooSmall> {
        truth::rasterise_into(&self.config.grid, self.world.objects(), cells)
    }

    /// Writes the current objects as message states into `out`, returning
    /// how many were written (all of them if `out` has `max_objects` room).
    pub fn object_states_into(&self, out: &mut [ObjectState]) -> usize {
        let objects = self.world.objects();
        let n = objects.len().min(out.len());
        for (state, object) in out.iter_mut().zip(objects) {
            *state = object.state();
        }
        n
    }
}
