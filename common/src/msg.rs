//! The iceoryx2 payload types: the one definition of every message that
//! crosses a process boundary (docs/ARCHITECTURE.md#topics).
//!
//! Every payload is `#[repr(C)]`, fixed-size and self-contained (no pointers)
//! so it can live in shared memory, and carries an explicit `#[type_name]` so
//! that publishers and subscribers built from different crates agree on it.
//! Arrays are sized for the largest supported grid ([`MAX_CELLS`]) and the
//! largest scanner ([`MAX_BEAMS`]); a count field says how much is in use.
//! Publishers write in place into a loaned sample (see [`crate::ipc`]), so the
//! unused tail costs shared memory, not copying.
//!
//! Timestamps are `CLOCK_MONOTONIC` nanoseconds ([`runtime::clock::now_ns`]),
//! comparable between processes on one machine.

use iceoryx2::prelude::ZeroCopySend;

use crate::geometry::{GridSpec, GridSpecError, MAX_CELLS};

/// Most beams a `scan` can carry.
/// Convolution parameters a weights snapshot carries: the network crate's
/// `model::PARAMETER_COUNT`, which checks at compile time that the two agree
/// (the contract fixes the message size; the model must fit it).
pub const PARAMETER_COUNT: usize = 11_193;
/// Belief channels of a snapshot's initial belief (`model::BELIEF_CHANNELS`,
/// checked the same way).
pub const BELIEF_CHANNELS: usize = 16;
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
    /// The scanner's pose in an odometry frame at `stamp_ns`, if the
    /// publisher knows it: the filter keeps its belief attached to the world
    /// as the scanner moves (docs/ARCHITECTURE.md#ego-motion). All-zero
    /// bytes (a zeroed sample) are "no pose": a scanner that is not moving.
    pub pose: ScanPose,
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

/// The scanner's pose in an odometry frame (ROS: `/odom` or tf at the
/// scan's stamp; CARMEN logs carry it on every laser line): `x`, `y` in
/// metres, `yaw` in radians counter-clockwise. The frame may drift but must
/// be continuous between scans; a jump (a relocalisation) resets the
/// filter's belief. A pose with `valid == 0` is absent, and the filter
/// treats the scanner as not moving.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("deeptrack::ScanPose")]
#[repr(C)]
pub struct ScanPose {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// 1: the pose is known; 0: it is not (the other fields mean nothing).
    pub valid: u32,
    /// Keeps the layout free of implicit padding (zero).
    pub _pad: u32,
}

impl ScanPose {
    /// No pose: what an all-zero sample holds.
    pub const NONE: Self = Self {
        x: 0.0,
        y: 0.0,
        yaw: 0.0,
        valid: 0,
        _pad: 0,
    };

    /// A known pose.
    pub const fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self {
            x,
            y,
            yaw,
            valid: 1,
            _pad: 0,
        }
    }

    /// `(x, y, yaw)` if the pose is known.
    pub fn get(&self) -> Option<(f64, f64, f64)> {
        (self.valid != 0).then_some((self.x, self.y, self.yaw))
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
    /// The [`run_id`](runtime::run::run_id) of the filter process that
    /// answered: a consumer tells a filter restart (new id, seq from the
    /// scanner) from lost answers.
    pub run_id: u64,
    /// `seq` of the scan this answers.
    pub seq: u64,
    /// `stamp_ns` of the scan this answers.
    pub scan_stamp_ns: u64,
    /// When the filter finished writing this answer, just before sending
    /// it, `CLOCK_MONOTONIC` ns (the "written" stamp of
    /// `filter_process::deadline`): a stamp carried in the message cannot be
    /// taken after the send, so the filter judges its deadline on a later
    /// stamp, taken once `send()` and `notify()` have returned.
    pub publish_stamp_ns: u64,
    pub episode: u64,
    /// Version of the weights that produced it (0 = the weights the filter started with).
    pub weights_version: u64,
    /// Run id of the trainer that published those weights (0 = the weights
    /// the filter started with).
    pub weights_run_id: u64,
    /// Decode + network step, ns: from the scan received to the step
    /// returned (`filter_process::deadline`).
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
    /// The [`run_id`](runtime::run::run_id) of the trainer process that
    /// published it: `(run_id, version)` names a snapshot, so a restarted
    /// trainer's v1 is not mistaken for the v1 seen before.
    pub run_id: u64,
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
    /// The convolution parameters, flattened in the network's canonical order
    /// (`network::model::TENSOR_NAMES`).
    pub parameters: [f32; PARAMETER_COUNT],
    /// Initial belief, `[16, height, width]` row-major, `16 * width * height` used.
    pub initial_belief: [f32; BELIEF_CHANNELS * MAX_CELLS],
}

/// Why a scan was rejected: the index of its counter in
/// [`StatusMsg::rejections`] (stable: tools and watchdogs read it by index).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum ScanRejection {
    /// Beam count 0 or above [`MAX_BEAMS`].
    BeamCount,
    /// `angle_min` not finite.
    AngleMin,
    /// `angle_increment` zero, not finite or above a full turn.
    AngleIncrement,
    /// The beams sweep more than two turns.
    ArcTooWide,
    /// `range_min`/`range_max` not `0 <= min < max < inf`.
    RangeLimits,
    /// The ranges do not match the beam count.
    RangeCount,
    /// The filter's own buffers or grid refused the step (a bug, counted
    /// rather than a panic).
    Internal,
}

impl ScanRejection {
    /// Every reason, in counter order.
    pub const ALL: [ScanRejection; SCAN_REJECTION_REASONS] = [
        ScanRejection::BeamCount,
        ScanRejection::AngleMin,
        ScanRejection::AngleIncrement,
        ScanRejection::ArcTooWide,
        ScanRejection::RangeLimits,
        ScanRejection::RangeCount,
        ScanRejection::Internal,
    ];

    /// The reason's name in status lines and summary JSON.
    pub fn name(self) -> &'static str {
        match self {
            ScanRejection::BeamCount => "beam_count",
            ScanRejection::AngleMin => "angle_min",
            ScanRejection::AngleIncrement => "angle_increment",
            ScanRejection::ArcTooWide => "arc_too_wide",
            ScanRejection::RangeLimits => "range_limits",
            ScanRejection::RangeCount => "range_count",
            ScanRejection::Internal => "internal",
        }
    }

    /// Its counter's index.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// How many [`ScanRejection`] reasons there are.
pub const SCAN_REJECTION_REASONS: usize = 7;

crate::named_values! {
    /// Which process a [`StatusMsg`] is about ([`StatusMsg::role`]; the
    /// discriminant is the wire value).
    #[repr(u32)]
    pub enum Role {
        Sim = 1 => "sim",
        Filter = 2 => "filter",
        Trainer = 3 => "trainer",
        /// `deeptrack-bridge`: one status per robot it serves, on that
        /// robot's instance.
        Bridge = 4 => "bridge",
    }
}

impl Role {
    /// The role of a [`StatusMsg::role`] value, `None` for an unknown one.
    pub fn from_wire(value: u32) -> Option<Role> {
        Role::ALL.into_iter().find(|r| *r as u32 == value)
    }
}

crate::named_values! {
    /// What a role is doing ([`StatusMsg::state`]; the discriminant is the
    /// wire value).
    #[repr(u32)]
    pub enum RoleState {
        /// Doing its work: scans published, answered, iterations run.
        Running = 1 => "running",
        /// Up, but its input has not come for a status window (no scans for the
        /// filter, no live data for the trainer).
        Waiting = 2 => "waiting",
        /// Shutting down.
        Stopping = 3 => "stopping",
    }
}

impl RoleState {
    /// The state of a [`StatusMsg::state`] value, `None` for an unknown one.
    pub fn from_wire(value: u32) -> Option<RoleState> {
        RoleState::ALL.into_iter().find(|s| *s as u32 == value)
    }
}

crate::named_values! {
    /// What became of one real-time setting a role asked for (pinning its
    /// hot thread to a core, SCHED_FIFO): [`StatusMsg::pinned`] and
    /// [`StatusMsg::sched_fifo`] (the discriminant is the wire value) and the
    /// filter's summary. Without it a run on a shared, unprivileged machine
    /// reads like a run with the guarantees it asked for.
    #[repr(u32)]
    pub enum RtGrant {
        /// Not asked for (`--core` not given, `--fifo-priority 0`).
        NotAsked = 0 => "not_asked",
        /// Asked for and in effect.
        Granted = 1 => "granted",
        /// Asked for and not in effect: the system refused it, or the role
        /// did not use it (the filter spinning under real-time throttling);
        /// the role's log says which.
        Refused = 2 => "refused",
    }
}

/// A summary built before the step thread started asked for nothing yet.
impl Default for RtGrant {
    fn default() -> Self {
        RtGrant::NotAsked
    }
}

impl RtGrant {
    /// The grant of a setting that was asked for (`asked`) and is in effect (`got`).
    pub fn of(asked: bool, got: bool) -> RtGrant {
        match (asked, got) {
            (false, _) => RtGrant::NotAsked,
            (true, true) => RtGrant::Granted,
            (true, false) => RtGrant::Refused,
        }
    }

    /// The grant of a [`StatusMsg::pinned`]/[`StatusMsg::sched_fifo`] value,
    /// `None` for an unknown one.
    pub fn from_wire(value: u32) -> Option<RtGrant> {
        RtGrant::ALL.into_iter().find(|g| *g as u32 == value)
    }
}

/// One role's health, published about once a second on
/// `deeptrack/<instance>/status` by every role (the topic has several
/// writers; `role`, `pid` and `run_id` tell them apart). Small and
/// fixed-size, for `deeptrack topic echo status`, the launcher and any
/// watchdog. Counters are totals since the process started; rates and
/// percentiles cover the last `window_ns`.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("deeptrack::StatusMsg")]
#[repr(C)]
pub struct StatusMsg {
    /// Per publisher, from 1.
    pub seq: u64,
    /// When the status was taken, `CLOCK_MONOTONIC` ns.
    pub stamp_ns: u64,
    /// The publishing process's run id.
    pub run_id: u64,
    pub pid: u32,
    /// [`Role`] as `u32`.
    pub role: u32,
    /// [`RoleState`] as `u32`.
    pub state: u32,
    /// Whether the step thread got the core and SCHED_FIFO priority it
    /// asked for (filter; 1 = yes, 0 = no or not asked).
    pub realtime: u32,
    /// The window `rate_hz` and the percentiles cover, ns.
    pub window_ns: u64,
    /// Work items per second over the window: answers (filter), scans
    /// (sim), training iterations (trainer).
    pub rate_hz: f32,
    /// Work items since start.
    pub total: u64,
    /// Filter: step compute (decode + network) over the window, ns;
    /// trainer: iteration time; sim: work per step.
    pub step_p50_ns: u64,
    pub step_p99_ns: u64,
    pub step_max_ns: u64,
    /// Answers later than the budget (filter): `misses_late_input +
    /// misses_slow_step`.
    pub misses: u64,
    /// Scans missing from the stream (filter) or overruns (sim).
    pub gaps: u64,
    /// Belief resets (filter).
    pub resets: u64,
    /// Scans rejected, by [`ScanRejection`] index.
    pub rejections: [u64; SCAN_REJECTION_REASONS],
    /// Scans whose stamp lay outside a sane window of the receiver's clock
    /// (zero, from the future, or far in the past): answered, but their
    /// age could not be judged.
    pub stamps_flagged: u64,
    /// Weight snapshots refused (filter: invalid on arrival) or held back
    /// (trainer: rejected by its snapshot gate).
    pub rejected_snapshots: u64,
    /// Version and trainer run id of the weights in use (filter) or last
    /// published (trainer).
    pub weights_version: u64,
    pub weights_run_id: u64,
    /// Log lines this process could not write ([`runtime::log::dropped_lines`]).
    pub log_lines_dropped: u64,
    /// Misses whose scan was already older than the budget when the filter
    /// received it: the time went before the step (publisher, transport,
    /// queued behind earlier scans), not in it (filter).
    pub misses_late_input: u64,
    /// Misses whose scan arrived within the budget: the step, send and
    /// notify took it over (filter).
    pub misses_slow_step: u64,
    /// [`RtGrant`] of pinning the step thread to its core (filter).
    pub pinned: u32,
    /// [`RtGrant`] of SCHED_FIFO for the step thread (filter).
    pub sched_fifo: u32,
    /// Empty steps run for scans the stream missed, before the next one
    /// (filter, `--gap-fill`).
    pub gap_steps: u64,
    /// Belief resets on an outage longer than `--max-gap-steps` (filter;
    /// also counted in `resets`).
    pub gap_resets: u64,
    /// Times the writer of a key the bridge reads went away: its link
    /// dropped or it stopped (bridge).
    pub links_lost: u64,
    /// Times a new writer took over a key the bridge reads (bridge).
    pub peer_restarts: u64,
    /// Other bridges seen writing a key this bridge writes: two robots
    /// given one name (bridge).
    pub duplicate_writers: u64,
    /// Zenoh samples refused: another build's wire format or layout (bridge).
    pub refused_samples: u64,
}

/// The layout every `status` publisher and subscriber shares. iceoryx2
/// refuses to connect ports whose payload sizes differ, so a field added
/// here (208 bytes before the miss causes and grants, 232 before the gap
/// fill counters, 248 before the bridge's) keeps processes
/// built before it off the topic instead of misreading it: change the size
/// only together with the fields.
const _: () = assert!(std::mem::size_of::<StatusMsg>() == 280);

impl StatusMsg {
    pub fn role(&self) -> Option<Role> {
        Role::from_wire(self.role)
    }

    pub fn state(&self) -> Option<RoleState> {
        RoleState::from_wire(self.state)
    }

    pub fn pinned(&self) -> Option<RtGrant> {
        RtGrant::from_wire(self.pinned)
    }

    pub fn sched_fifo(&self) -> Option<RtGrant> {
        RtGrant::from_wire(self.sched_fifo)
    }

    /// Scans rejected for any reason.
    pub fn rejected(&self) -> u64 {
        self.rejections.iter().sum()
    }
}
