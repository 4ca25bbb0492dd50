//! The iceoryx2 payload types: the one definition of every message that
//! crosses a process boundary (DESIGN.md, "Messages and services").
//!
//! Every payload is `#[repr(C)]`, fixed-size and self-contained (no pointers)
//! so it can live in shared memory, and carries an explicit `#[type_name]` so
//! that publishers and subscribers built from different crates agree on it.
//! Arrays are sized for the largest supported grid ([`MAX_CELLS`]) and the
//! largest scanner ([`MAX_BEAMS`]); a count field says how much is in use.
//! Publishers write in place into a loaned sample (see [`crate::ipc`]), so the
//! unused tail costs shared memory, not copying.
//!
//! Timestamps are `CLOCK_MONOTONIC` nanoseconds ([`crate::clock::now_ns`]),
//! comparable between processes on one machine.

use iceoryx2::prelude::ZeroCopySend;

use crate::geometry::{GridSpec, GridSpecError, MAX_CELLS};
use crate::net::model::{BELIEF_CHANNELS, PARAMETER_COUNT};

/// Most beams a `scan` can carry.
pub const MAX_BEAMS: usize = 2048;
/// Most objects a `truth` message lists.
pub const MAX_OBJECTS: usize = 32;

/// `ScanMsg::flags` bit: the stream starts over (new episode, scanner
/// restart, replay rewind); the filter resets its belief.
pub const SCAN_FLAG_RESET: u32 = 1;

/// One laser scan, exactly what a real scanner publishes (the fields of ROS
/// `sensor_msgs/LaserScan`, REP 117 semantics for the ranges).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("deeptrack::ScanMsg")]
#[repr(C)]
pub struct ScanMsg {
    /// Monotonic per publisher; a gap means lost scans, a backwards jump a restart.
    pub seq: u64,
    /// When the scan was taken, `CLOCK_MONOTONIC` ns.
    pub stamp_ns: u64,
    /// Episode id: a change means a new, unrelated sequence.
    pub episode: u64,
    /// Bit set of `SCAN_FLAG_*`.
    pub flags: u32,
    /// Number of valid entries at the front of `ranges`.
    pub beam_count: u32,
    /// Bearing of beam 0 in the robot frame, radians, counter-clockwise from +x.
    pub angle_min: f32,
    /// Bearing step between consecutive beams, radians (may be negative).
    pub angle_increment: f32,
    /// Shortest valid range, metres.
    pub range_min: f32,
    /// Longest valid range, metres.
    pub range_max: f32,
    /// Time between two scans, seconds.
    pub scan_time: f32,
    /// Time between two beams, seconds.
    pub time_increment: f32,
    /// Ranges in metres. REP 117: `+inf` no return, `-inf` too close, NaN error.
    pub ranges: [f32; MAX_BEAMS],
}

impl ScanMsg {
    /// The valid part of `ranges`, clamped to [`MAX_BEAMS`] so that a
    /// corrupt count cannot index out of bounds.
    pub fn ranges(&self) -> &[f32] {
        &self.ranges[..(self.beam_count as usize).min(MAX_BEAMS)]
    }

    pub fn is_reset(&self) -> bool {
        self.flags & SCAN_FLAG_RESET != 0
    }
}

/// Grid geometry as it travels in messages.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("deeptrack::GridGeometry")]
#[repr(C)]
pub struct GridGeometry {
    pub width: u32,
    pub height: u32,
    pub resolution: f32,
    pub robot_row: u32,
    pub robot_col: u32,
}

impl From<&GridSpec> for GridGeometry {
    fn from(g: &GridSpec) -> Self {
        Self {
            width: g.width as u32,
            height: g.height as u32,
            resolution: g.resolution,
            robot_row: g.robot_row as u32,
            robot_col: g.robot_col as u32,
        }
    }
}

impl GridGeometry {
    /// The validated spec; fails on a geometry no consumer can use.
    pub fn spec(&self) -> Result<GridSpec, GridSpecError> {
        let spec = GridSpec {
            width: self.width as usize,
            height: self.height as usize,
            resolution: self.resolution,
            robot_row: self.robot_row as usize,
            robot_col: self.robot_col as usize,
        };
        spec.validate()?;
        Ok(spec)
    }
}

/// `ObjectState::shape` values.
pub const SHAPE_CIRCLE: u32 = 0;
pub const SHAPE_SQUARE: u32 = 1;

/// One simulated object, robot frame.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("deeptrack::ObjectState")]
#[repr(C)]
pub struct ObjectState {
    /// Stable id for the object's lifetime.
    pub id: u32,
    /// `SHAPE_CIRCLE` or `SHAPE_SQUARE` (axis-aligned).
    pub shape: u32,
    /// Centre, metres.
    pub centre: [f32; 2],
    /// Velocity, metres per step.
    pub velocity: [f32; 2],
    /// Radius of a circle or half the side of a square, metres.
    pub size: f32,
}

/// The ground truth that goes with the scan of the same `seq`: for
/// evaluation and supervised training only; a real scanner has none.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("deeptrack::TruthMsg")]
#[repr(C)]
pub struct TruthMsg {
    pub seq: u64,
    pub stamp_ns: u64,
    pub episode: u64,
    pub geometry: GridGeometry,
    pub object_count: u32,
    pub objects: [ObjectState; MAX_OBJECTS],
    /// Row-major occupancy, 1 = occupied, `geometry.width * geometry.height` used.
    pub cells: [u8; MAX_CELLS],
}

/// The filter's answer to one scan.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("deeptrack::OccupancyMsg")]
#[repr(C)]
pub struct OccupancyMsg {
    /// `seq` of the scan this answers.
    pub seq: u64,
    /// `stamp_ns` of the scan this answers.
    pub scan_stamp_ns: u64,
    /// When this message was published, `CLOCK_MONOTONIC` ns.
    pub publish_stamp_ns: u64,
    pub episode: u64,
    /// Version of the weights that produced it (0 = the weights the filter started with).
    pub weights_version: u64,
    /// Decode + network step, ns.
    pub compute_ns: u64,
    pub geometry: GridGeometry,
    /// Steps ahead of `forecast` (0 = no forecast).
    pub predict_ahead: u32,
    /// Row-major probabilities `p_t`, `width * height` used.
    pub probabilities: [f32; MAX_CELLS],
    /// Row-major probabilities `predict_ahead` steps ahead, if any.
    pub forecast: [f32; MAX_CELLS],
}

/// A complete weight snapshot from the trainer.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("deeptrack::WeightsMsg")]
#[repr(C)]
pub struct WeightsMsg {
    /// Strictly increasing per trainer run.
    pub version: u64,
    /// Training iteration the snapshot was taken at.
    pub iteration: u64,
    /// Running training loss at that iteration.
    pub loss: f32,
    pub geometry: GridGeometry,
    /// CRC-32 (IEEE) over the little-endian bytes of `parameters[..PARAMETER_COUNT]`
    /// followed by `initial_belief[..16 * width * height]`.
    pub checksum: u32,
    /// Must equal [`PARAMETER_COUNT`].
    pub parameter_count: u32,
    /// The convolution parameters, flattened in [`crate::net::model`]'s canonical order.
    pub parameters: [f32; PARAMETER_COUNT],
    /// Initial belief, `[16, height, width]` row-major, `16 * width * height` used.
    pub initial_belief: [f32; BELIEF_CHANNELS * MAX_CELLS],
}
