//! ROS 2 messages in CDR ([`crate::cdr`]) with their `ros2msg` schemas:
//! the standard `sensor_msgs/msg/LaserScan` and `nav_msgs/msg/OccupancyGrid`
//! that every ROS 2 tool opens, and the project's own `deeptrack_msgs/msg/*`
//! for what the standard types lose (probabilities as `f32`, ground-truth
//! objects, weight versions, status).
//!
//! A schema text is the type's definition followed by each type it uses,
//! each after a line of 80 `=` and a `MSG: pkg/Type` line — the layout
//! `ros2 bag` (rosbag2_storage_mcap) writes and the MCAP tools parse.
//!
//! # The occupancy grid's frame
//!
//! The project's grid ([`common::geometry`]) counts rows from the top with
//! `+x` (forward) pointing up the grid (towards row 0) and `+y` (left)
//! towards column 0; the robot sits at the centre of cell `(robot_row,
//! robot_col)`. A `nav_msgs/OccupancyGrid` stores cell `(i, j)` (column `i`
//! along the map's `+x`, row `j` along its `+y`) at `data[j * width + i]`,
//! with the corner of cell `(0, 0)` at `info.origin`. So that the picture is
//! the same, the map's row `j` is the project's row `height - 1 - j` and its
//! column `i` the project's column `i`: the map's `+x` is the scanner's
//! `-y` and its `+y` the scanner's `+x`, a rotation by −90° about `z`. The
//! origin is the outer corner of the project's cell `(height - 1, 0)`
//! (behind the robot, on its left), in the scanner frame:
//! `x = (robot_row − height + ½)·resolution`, `y = (robot_col + ½)·resolution`,
//! orientation yaw −π/2. Probabilities become `round(100·p)`; the exact
//! `f32` values travel on the `deeptrack_msgs/msg/Occupancy` channel.

use common::geometry::GridSpecError;
use common::msg::{GridGeometry, OccupancyMsg, StatusMsg, TruthMsg, WeightsMsg};

mod pose;

pub use crate::cdr::CdrError;
use crate::cdr::{CdrReader, CdrWriter};
pub use pose::{Odometry, TfMessage, TransformStamped};

/// The line that separates a schema's definitions.
const SEPARATOR: &str =
    "================================================================================";

/// A ROS 2 message type this crate encodes and decodes in CDR.
pub trait CdrMessage: Sized {
    /// The ROS 2 type name, `pkg/msg/Type`: an MCAP schema's `name`.
    const TYPE_NAME: &'static str;
    /// The `.msg` definition of the type itself.
    const DEFINITION: &'static str;
    /// The types it uses, each as `(pkg/Type, definition)`, dependencies
    /// of dependencies included, in first-use order.
    const DEPENDENCIES: &'static [(&'static str, &'static str)];

    fn write(&self, w: &mut CdrWriter);
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError>;

    /// The full `ros2msg` schema text.
    fn schema() -> String {
        let mut text = Self::DEFINITION.to_owned();
        for (name, definition) in Self::DEPENDENCIES {
            text.push_str(&format!("{SEPARATOR}\nMSG: {name}\n{definition}"));
        }
        text
    }

    /// The message as CDR bytes, encapsulation header included.
    fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.write(&mut w);
        w.into_bytes()
    }

    /// Decodes one whole message; bytes beyond its alignment padding are an error.
    fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(Self::TYPE_NAME, bytes)?;
        let msg = Self::read(&mut r)?;
        r.finish()?;
        Ok(msg)
    }
}

const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
const HEADER: (&str, &str) = (
    "std_msgs/Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
);
const POSE: (&str, &str) = (
    "geometry_msgs/Pose",
    "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
);
const POINT: (&str, &str) = ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n");
const QUATERNION: (&str, &str) = (
    "geometry_msgs/Quaternion",
    "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
);
const MAP_META_DATA: (&str, &str) = (
    "nav_msgs/MapMetaData",
    "builtin_interfaces/Time map_load_time\nfloat32 resolution\nuint32 width\nuint32 height\ngeometry_msgs/Pose origin\n",
);
const GRID_GEOMETRY: (&str, &str) = (
    "deeptrack_msgs/GridGeometry",
    "# Cells: row-major, row 0 farthest ahead (+x up the grid, +y towards column 0);\n# the robot at the centre of cell (robot_row, robot_col).\nuint32 width\nuint32 height\nfloat32 resolution\nuint32 robot_row\nuint32 robot_col\n",
);
const OBJECT_STATE: (&str, &str) = (
    "deeptrack_msgs/ObjectState",
    "# Scanner frame, metres. shape: 0 circle, 1 axis-aligned square.\nuint32 id\nuint32 shape\nfloat32[2] centre\n# metres per step\nfloat32[2] velocity\n# radius, or half the side of a square\nfloat32 size\n",
);

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the clock's epoch as a `Time` (saturating at the
    /// `i32` seconds limit, year 2038 for Unix time).
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// The time in nanoseconds, `None` before the epoch or with
    /// `nanosec ≥ 10⁹`.
    pub fn to_ns(self) -> Option<u64> {
        if self.sec < 0 || self.nanosec >= 1_000_000_000 {
            return None;
        }
        Some(self.sec as u64 * 1_000_000_000 + self.nanosec as u64)
    }

    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }

    fn read(
        r: &mut CdrReader<'_>,
        sec: &'static str,
        nanosec: &'static str,
    ) -> Result<Self, CdrError> {
        Ok(Self {
            sec: r.i32(sec)?,
            nanosec: r.u32(nanosec)?,
        })
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    /// In CDR, or — for a ROS 1 writer — as ROS 1's `Header` (`seq` 0 first;
    /// the seconds, never negative here, have the same bytes as a `u32`).
    fn write(&self, w: &mut CdrWriter) {
        if w.is_ros1() {
            w.u32(0);
        }
        self.stamp.write(w);
        w.string(&self.frame_id);
    }

    /// In CDR, or ROS 1's `Header` (its `seq` skipped, its unsigned seconds
    /// saturating past 2038) for a ROS 1 reader.
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        if r.is_ros1() {
            r.u32("header.seq")?;
            return Ok(Self {
                stamp: Time {
                    sec: i32::try_from(r.u32("header.stamp.secs")?).unwrap_or(i32::MAX),
                    nanosec: r.u32("header.stamp.nsecs")?,
                },
                frame_id: r.string("header.frame_id")?,
            });
        }
        Ok(Self {
            stamp: Time::read(r, "header.stamp.sec", "header.stamp.nanosec")?,
            frame_id: r.string("header.frame_id")?,
        })
    }
}

/// `sensor_msgs/msg/LaserScan`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LaserScan {
    pub header: Header,
    pub angle_min: f32,
    pub angle_max: f32,
    pub angle_increment: f32,
    pub time_increment: f32,
    pub scan_time: f32,
    pub range_min: f32,
    pub range_max: f32,
    pub ranges: Vec<f32>,
    pub intensities: Vec<f32>,
}

impl CdrMessage for LaserScan {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/LaserScan";
    const DEFINITION: &'static str = "# Single scan from a planar laser range-finder\n\
std_msgs/Header header\n\
float32 angle_min\n\
float32 angle_max\n\
float32 angle_increment\n\
float32 time_increment\n\
float32 scan_time\n\
float32 range_min\n\
float32 range_max\n\
float32[] ranges\n\
float32[] intensities\n";
    const DEPENDENCIES: &'static [(&'static str, &'static str)] = &[HEADER, TIME];

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        for v in [
            self.angle_min,
            self.angle_max,
            self.angle_increment,
            self.time_increment,
            self.scan_time,
            self.range_min,
            self.range_max,
        ] {
            w.f32(v);
        }
        w.f32_seq(&self.ranges);
        w.f32_seq(&self.intensities);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            angle_min: r.f32("angle_min")?,
            angle_max: r.f32("angle_max")?,
            angle_increment: r.f32("angle_increment")?,
            time_increment: r.f32("time_increment")?,
            scan_time: r.f32("scan_time")?,
            range_min: r.f32("range_min")?,
            range_max: r.f32("range_max")?,
            ranges: r.f32_seq("ranges")?,
            intensities: r.f32_seq("intensities")?,
        })
    }
}

/// `geometry_msgs/Pose`: position `(x, y, z)` and orientation quaternion
/// `(x, y, z, w)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

impl Pose {
    /// A pose in the plane: position `(x, y, 0)`, rotation `yaw` about `z`.
    pub fn planar(x: f64, y: f64, yaw: f64) -> Self {
        let half = yaw / 2.0;
        Self {
            position: [x, y, 0.0],
            orientation: [0.0, 0.0, half.sin(), half.cos()],
        }
    }

    /// The rotation about `z` (radians), assuming a planar orientation.
    pub fn yaw(&self) -> f64 {
        let [x, y, z, w] = self.orientation;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }
}

/// `nav_msgs/MapMetaData`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MapMetaData {
    pub map_load_time: Time,
    pub resolution: f32,
    pub width: u32,
    pub height: u32,
    pub origin: Pose,
}

/// `nav_msgs/msg/OccupancyGrid`: `data` row-major from the origin's
/// corner, values 0..=100 (probability in percent) or −1 (unknown).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OccupancyGrid {
    pub header: Header,
    pub info: MapMetaData,
    pub data: Vec<i8>,
}

impl CdrMessage for OccupancyGrid {
    const TYPE_NAME: &'static str = "nav_msgs/msg/OccupancyGrid";
    const DEFINITION: &'static str = "# A 2-D grid map, in which each cell represents the probability of occupancy.\n\
std_msgs/Header header\n\
nav_msgs/MapMetaData info\n\
int8[] data\n";
    const DEPENDENCIES: &'static [(&'static str, &'static str)] =
        &[HEADER, TIME, MAP_META_DATA, POSE, POINT, QUATERNION];

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        let info = &self.info;
        info.map_load_time.write(w);
        w.f32(info.resolution);
        w.u32(info.width);
        w.u32(info.height);
        for v in info.origin.position.iter().chain(&info.origin.orientation) {
            w.f64(*v);
        }
        w.i8_seq(&self.data);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let header = Header::read(r)?;
        let map_load_time = Time::read(r, "info.map_load_time.sec", "info.map_load_time.nanosec")?;
        let resolution = r.f32("info.resolution")?;
        let width = r.u32("info.width")?;
        let height = r.u32("info.height")?;
        let position = [
            r.f64("info.origin.position.x")?,
            r.f64("info.origin.position.y")?,
            r.f64("info.origin.position.z")?,
        ];
        let orientation = [
            r.f64("info.origin.orientation.x")?,
            r.f64("info.origin.orientation.y")?,
            r.f64("info.origin.orientation.z")?,
            r.f64("info.origin.orientation.w")?,
        ];
        let data_offset = r.offset();
        let data = r.i8_seq("data")?;
        if data.len() as u64 != width as u64 * height as u64 {
            return Err(r.bad_value(
                "data",
                data_offset,
                format!("holds {} cells but info says {width}x{height}", data.len()),
            ));
        }
        Ok(Self {
            header,
            info: MapMetaData {
                map_load_time,
                resolution,
                width,
                height,
                origin: Pose {
                    position,
                    orientation,
                },
            },
            data,
        })
    }
}

impl OccupancyGrid {
    /// The standard-type view of the filter's answer, in the frame the
    /// module docs describe, stamped with the answered scan's stamp.
    /// Fails on a geometry no consumer could use.
    pub fn from_occupancy(msg: &OccupancyMsg, frame_id: &str) -> Result<Self, GridSpecError> {
        let g = msg.geometry;
        let spec = g.spec()?;
        let (width, height) = (spec.width, spec.height);
        let cells = spec.cells();
        let probabilities = &msg.probabilities[..cells];
        let mut data = vec![-1i8; cells];
        for (row, line) in probabilities.chunks(width.max(1)).enumerate() {
            let j = height - 1 - row;
            for (col, p) in line.iter().enumerate() {
                data[j * width + col] = if p.is_finite() {
                    (p.clamp(0.0, 1.0) * 100.0).round() as i8
                } else {
                    -1
                };
            }
        }
        let stamp = Time::from_ns(msg.scan_stamp_ns);
        Ok(Self {
            header: Header {
                stamp,
                frame_id: frame_id.to_owned(),
            },
            info: MapMetaData {
                map_load_time: stamp,
                resolution: g.resolution,
                width: g.width,
                height: g.height,
                origin: grid_origin(&g),
            },
            data,
        })
    }
}

/// The scanner-frame pose of an `OccupancyGrid` showing the project's grid
/// `g` (module docs, "The occupancy grid's frame").
pub fn grid_origin(g: &GridGeometry) -> Pose {
    let res = g.resolution as f64;
    Pose::planar(
        (g.robot_row as f64 - g.height as f64 + 0.5) * res,
        (g.robot_col as f64 + 0.5) * res,
        -std::f64::consts::FRAC_PI_2,
    )
}

fn write_geometry(w: &mut CdrWriter, g: &GridGeometry) {
    w.u32(g.width);
    w.u32(g.height);
    w.f32(g.resolution);
    w.u32(g.robot_row);
    w.u32(g.robot_col);
}

/// Reads a grid geometry and checks it is one a consumer can use.
fn read_geometry(r: &mut CdrReader<'_>) -> Result<GridGeometry, CdrError> {
    let offset = r.offset();
    let g = GridGeometry {
        width: r.u32("geometry.width")?,
        height: r.u32("geometry.height")?,
        resolution: r.f32("geometry.resolution")?,
        robot_row: r.u32("geometry.robot_row")?,
        robot_col: r.u32("geometry.robot_col")?,
    };
    g.spec()
        .map_err(|e| r.bad_value("geometry", offset, format!("is unusable: {e}")))?;
    Ok(g)
}

/// A cell array of a message, whose length must match its geometry.
fn check_cells(
    r: &CdrReader<'_>,
    field: &'static str,
    offset: usize,
    len: usize,
    g: &GridGeometry,
) -> Result<(), CdrError> {
    let cells = g.width as usize * g.height as usize;
    if len != cells {
        return Err(r.bad_value(
            field,
            offset,
            format!(
                "holds {len} cells but the geometry is {}x{}",
                g.width, g.height
            ),
        ));
    }
    Ok(())
}

/// `deeptrack_msgs/msg/Occupancy`: the filter's answer at full precision
/// ([`OccupancyMsg`] with its probabilities as `f32`).
#[derive(Debug, Clone, PartialEq)]
pub struct Occupancy {
    /// Stamp of the answered scan; `frame_id` the scanner's frame.
    pub header: Header,
    pub run_id: u64,
    pub seq: u64,
    pub publish_stamp_ns: u64,
    pub episode: u64,
    pub weights_version: u64,
    pub weights_run_id: u64,
    pub compute_ns: u64,
    pub geometry: GridGeometry,
    pub predict_ahead: u32,
    /// Row-major, the project's cell order, `width * height` values.
    pub probabilities: Vec<f32>,
    /// Row-major, empty when `predict_ahead` is 0.
    pub forecast: Vec<f32>,
}

impl Occupancy {
    /// Fails on a geometry no consumer could use.
    pub fn from_msg(msg: &OccupancyMsg, frame_id: &str) -> Result<Self, GridSpecError> {
        let cells = msg.geometry.spec()?.cells();
        let forecast = if msg.predict_ahead > 0 {
            msg.forecast[..cells].to_vec()
        } else {
            Vec::new()
        };
        Ok(Self {
            header: Header {
                stamp: Time::from_ns(msg.scan_stamp_ns),
                frame_id: frame_id.to_owned(),
            },
            run_id: msg.run_id,
            seq: msg.seq,
            publish_stamp_ns: msg.publish_stamp_ns,
            episode: msg.episode,
            weights_version: msg.weights_version,
            weights_run_id: msg.weights_run_id,
            compute_ns: msg.compute_ns,
            geometry: msg.geometry,
            predict_ahead: msg.predict_ahead,
            probabilities: msg.probabilities[..cells].to_vec(),
            forecast,
        })
    }
}

impl CdrMessage for Occupancy {
    const TYPE_NAME: &'static str = "deeptrack_msgs/msg/Occupancy";
    const DEFINITION: &'static str = "# deeptrack's filter answer at full precision: P(occupied) per cell.\n\
# header.stamp: the answered scan's stamp.\n\
std_msgs/Header header\n\
uint64 run_id\n\
uint64 seq\n\
uint64 publish_stamp_ns\n\
uint64 episode\n\
uint64 weights_version\n\
uint64 weights_run_id\n\
uint64 compute_ns\n\
deeptrack_msgs/GridGeometry geometry\n\
uint32 predict_ahead\n\
# row-major, width*height\n\
float32[] probabilities\n\
# row-major, width*height when predict_ahead > 0, else empty\n\
float32[] forecast\n";
    const DEPENDENCIES: &'static [(&'static str, &'static str)] = &[HEADER, TIME, GRID_GEOMETRY];

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        for v in [
            self.run_id,
            self.seq,
            self.publish_stamp_ns,
            self.episode,
            self.weights_version,
            self.weights_run_id,
            self.compute_ns,
        ] {
            w.u64(v);
        }
        write_geometry(w, &self.geometry);
        w.u32(self.predict_ahead);
        w.f32_seq(&self.probabilities);
        w.f32_seq(&self.forecast);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let header = Header::read(r)?;
        let run_id = r.u64("run_id")?;
        let seq = r.u64("seq")?;
        let publish_stamp_ns = r.u64("publish_stamp_ns")?;
        let episode = r.u64("episode")?;
        let weights_version = r.u64("weights_version")?;
        let weights_run_id = r.u64("weights_run_id")?;
        let compute_ns = r.u64("compute_ns")?;
        let geometry = read_geometry(r)?;
        let predict_ahead = r.u32("predict_ahead")?;
        let offset = r.offset();
        let probabilities = r.f32_seq("probabilities")?;
        check_cells(r, "probabilities", offset, probabilities.len(), &geometry)?;
        let offset = r.offset();
        let forecast = r.f32_seq("forecast")?;
        if predict_ahead > 0 || !forecast.is_empty() {
            check_cells(r, "forecast", offset, forecast.len(), &geometry)?;
        }
        Ok(Self {
            header,
            run_id,
            seq,
            publish_stamp_ns,
            episode,
            weights_version,
            weights_run_id,
            compute_ns,
            geometry,
            predict_ahead,
            probabilities,
            forecast,
        })
    }
}

/// One object of a [`Truth`] (the fields of [`common::msg::ObjectState`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthObject {
    pub id: u32,
    pub shape: u32,
    pub centre: [f32; 2],
    pub velocity: [f32; 2],
    pub size: f32,
}

/// `deeptrack_msgs/msg/Truth`: a simulated scan's ground truth ([`TruthMsg`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub header: Header,
    pub seq: u64,
    pub episode: u64,
    pub geometry: GridGeometry,
    pub objects: Vec<TruthObject>,
    /// Row-major, 1 = occupied, `width * height` values.
    pub cells: Vec<u8>,
}

impl Truth {
    /// Fails on a geometry no consumer could use.
    pub fn from_msg(msg: &TruthMsg, frame_id: &str) -> Result<Self, GridSpecError> {
        let cells = msg.geometry.spec()?.cells();
        let objects = msg.objects[..(msg.object_count as usize).min(msg.objects.len())]
            .iter()
            .map(|o| TruthObject {
                id: o.id,
                shape: o.shape,
                centre: o.centre,
                velocity: o.velocity,
                size: o.size,
            })
            .collect();
        Ok(Self {
            header: Header {
                stamp: Time::from_ns(msg.stamp_ns),
                frame_id: frame_id.to_owned(),
            },
            seq: msg.seq,
            episode: msg.episode,
            geometry: msg.geometry,
            objects,
            cells: msg.cells[..cells].to_vec(),
        })
    }
}

impl CdrMessage for Truth {
    const TYPE_NAME: &'static str = "deeptrack_msgs/msg/Truth";
    const DEFINITION: &'static str = "# deeptrack's ground truth for the scan of the same seq (simulated runs only).\n\
std_msgs/Header header\n\
uint64 seq\n\
uint64 episode\n\
deeptrack_msgs/GridGeometry geometry\n\
deeptrack_msgs/ObjectState[] objects\n\
# row-major, width*height, 1 = occupied\n\
uint8[] cells\n";
    const DEPENDENCIES: &'static [(&'static str, &'static str)] =
        &[HEADER, TIME, GRID_GEOMETRY, OBJECT_STATE];

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.u64(self.seq);
        w.u64(self.episode);
        write_geometry(w, &self.geometry);
        w.count(self.objects.len());
        for o in &self.objects {
            w.u32(o.id);
            w.u32(o.shape);
            for v in o.centre.iter().chain(&o.velocity) {
                w.f32(*v);
            }
            w.f32(o.size);
        }
        w.u8_seq(&self.cells);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let header = Header::read(r)?;
        let seq = r.u64("seq")?;
        let episode = r.u64("episode")?;
        let geometry = read_geometry(r)?;
        // Each object is 7 four-byte fields.
        let count = r.count("objects", 28, 4)?;
        let objects = (0..count)
            .map(|_| {
                Ok(TruthObject {
                    id: r.u32("objects.id")?,
                    shape: r.u32("objects.shape")?,
                    centre: [r.f32("objects.centre")?, r.f32("objects.centre")?],
                    velocity: [r.f32("objects.velocity")?, r.f32("objects.velocity")?],
                    size: r.f32("objects.size")?,
                })
            })
            .collect::<Result<Vec<_>, CdrError>>()?;
        let offset = r.offset();
        let cells = r.u8_seq("cells")?;
        check_cells(r, "cells", offset, cells.len(), &geometry)?;
        Ok(Self {
            header,
            seq,
            episode,
            geometry,
            objects,
            cells,
        })
    }
}

/// `deeptrack_msgs/msg/WeightsVersion`: which weight snapshot a trainer
/// published (the parameters themselves stay in the weight files).
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsVersion {
    pub header: Header,
    pub run_id: u64,
    pub version: u64,
    pub iteration: u64,
    pub loss: f32,
    pub geometry: GridGeometry,
    pub checksum: u32,
}

impl WeightsVersion {
    /// The version of `msg`, stamped `stamp_ns` (when it was seen).
    pub fn from_msg(msg: &WeightsMsg, stamp_ns: u64) -> Self {
        Self {
            header: Header {
                stamp: Time::from_ns(stamp_ns),
                frame_id: String::new(),
            },
            run_id: msg.run_id,
            version: msg.version,
            iteration: msg.iteration,
            loss: msg.loss,
            geometry: msg.geometry,
            checksum: msg.checksum,
        }
    }
}

impl CdrMessage for WeightsVersion {
    const TYPE_NAME: &'static str = "deeptrack_msgs/msg/WeightsVersion";
    const DEFINITION: &'static str = "# A weight snapshot deeptrack's trainer published; (run_id, version) names it.\n\
std_msgs/Header header\n\
uint64 run_id\n\
uint64 version\n\
uint64 iteration\n\
float32 loss\n\
deeptrack_msgs/GridGeometry geometry\n\
# CRC-32 of the parameters and initial belief\n\
uint32 checksum\n";
    const DEPENDENCIES: &'static [(&'static str, &'static str)] = &[HEADER, TIME, GRID_GEOMETRY];

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.u64(self.run_id);
        w.u64(self.version);
        w.u64(self.iteration);
        w.f32(self.loss);
        write_geometry(w, &self.geometry);
        w.u32(self.checksum);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            run_id: r.u64("run_id")?,
            version: r.u64("version")?,
            iteration: r.u64("iteration")?,
            loss: r.f32("loss")?,
            geometry: read_geometry(r)?,
            checksum: r.u32("checksum")?,
        })
    }
}

/// `deeptrack_msgs/msg/Status`: one role's health ([`StatusMsg`], field for field).
#[derive(Debug, Clone, PartialEq)]
pub struct Status {
    pub header: Header,
    pub seq: u64,
    pub run_id: u64,
    pub pid: u32,
    pub role: u32,
    pub state: u32,
    pub realtime: u32,
    pub window_ns: u64,
    pub rate_hz: f32,
    pub total: u64,
    pub step_p50_ns: u64,
    pub step_p99_ns: u64,
    pub step_max_ns: u64,
    pub misses: u64,
    pub gaps: u64,
    pub resets: u64,
    pub rejections: Vec<u64>,
    pub stamps_flagged: u64,
    pub rejected_snapshots: u64,
    pub weights_version: u64,
    pub weights_run_id: u64,
    pub log_lines_dropped: u64,
    pub misses_late_input: u64,
    pub misses_slow_step: u64,
    pub pinned: u32,
    pub sched_fifo: u32,
}

impl Status {
    pub fn from_msg(m: &StatusMsg) -> Self {
        Self {
            header: Header {
                stamp: Time::from_ns(m.stamp_ns),
                frame_id: String::new(),
            },
            seq: m.seq,
            run_id: m.run_id,
            pid: m.pid,
            role: m.role,
            state: m.state,
            realtime: m.realtime,
            window_ns: m.window_ns,
            rate_hz: m.rate_hz,
            total: m.total,
            step_p50_ns: m.step_p50_ns,
            step_p99_ns: m.step_p99_ns,
            step_max_ns: m.step_max_ns,
            misses: m.misses,
            gaps: m.gaps,
            resets: m.resets,
            rejections: m.rejections.to_vec(),
            stamps_flagged: m.stamps_flagged,
            rejected_snapshots: m.rejected_snapshots,
            weights_version: m.weights_version,
            weights_run_id: m.weights_run_id,
            log_lines_dropped: m.log_lines_dropped,
            misses_late_input: m.misses_late_input,
            misses_slow_step: m.misses_slow_step,
            pinned: m.pinned,
            sched_fifo: m.sched_fifo,
        }
    }
}

impl CdrMessage for Status {
    const TYPE_NAME: &'static str = "deeptrack_msgs/msg/Status";
    const DEFINITION: &'static str = "# One deeptrack role's health (deeptrack's StatusMsg); header.stamp: CLOCK_MONOTONIC.\n\
std_msgs/Header header\n\
uint64 seq\n\
uint64 run_id\n\
uint32 pid\n\
# 1 sim, 2 filter, 3 trainer\n\
uint32 role\n\
# 1 running, 2 waiting, 3 stopping\n\
uint32 state\n\
uint32 realtime\n\
uint64 window_ns\n\
float32 rate_hz\n\
uint64 total\n\
uint64 step_p50_ns\n\
uint64 step_p99_ns\n\
uint64 step_max_ns\n\
uint64 misses\n\
uint64 gaps\n\
uint64 resets\n\
# by reason: beam_count angle_min angle_increment arc_too_wide range_limits range_count internal\n\
uint64[] rejections\n\
uint64 stamps_flagged\n\
uint64 rejected_snapshots\n\
uint64 weights_version\n\
uint64 weights_run_id\n\
uint64 log_lines_dropped\n\
uint64 misses_late_input\n\
uint64 misses_slow_step\n\
# 0 not asked, 1 granted, 2 refused\n\
uint32 pinned\n\
uint32 sched_fifo\n";
    const DEPENDENCIES: &'static [(&'static str, &'static str)] = &[HEADER, TIME];

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.u64(self.seq);
        w.u64(self.run_id);
        for v in [self.pid, self.role, self.state, self.realtime] {
            w.u32(v);
        }
        w.u64(self.window_ns);
        w.f32(self.rate_hz);
        for v in [
            self.total,
            self.step_p50_ns,
            self.step_p99_ns,
            self.step_max_ns,
            self.misses,
            self.gaps,
            self.resets,
        ] {
            w.u64(v);
        }
        w.u64_seq(&self.rejections);
        for v in [
            self.stamps_flagged,
            self.rejected_snapshots,
            self.weights_version,
            self.weights_run_id,
            self.log_lines_dropped,
            self.misses_late_input,
            self.misses_slow_step,
        ] {
            w.u64(v);
        }
        w.u32(self.pinned);
        w.u32(self.sched_fifo);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            seq: r.u64("seq")?,
            run_id: r.u64("run_id")?,
            pid: r.u32("pid")?,
            role: r.u32("role")?,
            state: r.u32("state")?,
            realtime: r.u32("realtime")?,
            window_ns: r.u64("window_ns")?,
            rate_hz: r.f32("rate_hz")?,
            total: r.u64("total")?,
            step_p50_ns: r.u64("step_p50_ns")?,
            step_p99_ns: r.u64("step_p99_ns")?,
            step_max_ns: r.u64("step_max_ns")?,
            misses: r.u64("misses")?,
            gaps: r.u64("gaps")?,
            resets: r.u64("resets")?,
            rejections: r.u64_seq("rejections")?,
            stamps_flagged: r.u64("stamps_flagged")?,
            rejected_snapshots: r.u64("rejected_snapshots")?,
            weights_version: r.u64("weights_version")?,
            weights_run_id: r.u64("weights_run_id")?,
            log_lines_dropped: r.u64("log_lines_dropped")?,
            misses_late_input: r.u64("misses_late_input")?,
            misses_slow_step: r.u64("misses_slow_step")?,
            pinned: r.u32("pinned")?,
            sched_fifo: r.u32("sched_fifo")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;

    #[test]
    fn laser_scan_layout_matches_hand_computed_bytes() {
        let scan = LaserScan {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "ab".into(),
            },
            ranges: vec![1.5],
            ..LaserScan::default()
        };
        let bytes = scan.encode();
        // header 4, sec 4, nanosec 4, strlen 4, "ab\0" 3, pad 1, 7 floats 28,
        // ranges count 4 + 4, intensities count 4.
        assert_eq!(bytes.len(), 4 + 8 + 4 + 3 + 1 + 28 + 8 + 4);
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(&bytes[12..16], &3u32.to_le_bytes());
        assert_eq!(&bytes[16..20], b"ab\0\0");
        assert_eq!(LaserScan::decode(&bytes).unwrap(), scan);
    }

    #[test]
    fn grid_origin_maps_cell_centres_to_the_project_frame() {
        let spec = GridSpec {
            width: 7,
            height: 5,
            resolution: 0.5,
            robot_row: 3,
            robot_col: 2,
        };
        let origin = grid_origin(&GridGeometry::from(&spec));
        let yaw = origin.yaw();
        for row in 0..spec.height {
            for col in 0..spec.width {
                // Map cell (i, j) = (col, height-1-row), centre in map coordinates.
                let (i, j) = (col as f64, (spec.height - 1 - row) as f64);
                let (mx, my) = ((i + 0.5) * 0.5, (j + 0.5) * 0.5);
                let x = origin.position[0] + mx * yaw.cos() - my * yaw.sin();
                let y = origin.position[1] + mx * yaw.sin() + my * yaw.cos();
                let expect = spec.robot_from_cell(row, col);
                assert!((x - expect.x as f64).abs() < 1e-9, "row {row} col {col}");
                assert!((y - expect.y as f64).abs() < 1e-9, "row {row} col {col}");
            }
        }
    }

    #[test]
    fn schemas_carry_every_dependency() {
        let schema = OccupancyGrid::schema();
        for name in [
            "MSG: std_msgs/Header",
            "MSG: builtin_interfaces/Time",
            "MSG: nav_msgs/MapMetaData",
            "MSG: geometry_msgs/Pose",
            "MSG: geometry_msgs/Point",
            "MSG: geometry_msgs/Quaternion",
        ] {
            assert!(schema.contains(&format!("{SEPARATOR}\n{name}\n")), "{name}");
        }
    }

    #[test]
    fn hostile_counts_and_strings_are_named() {
        let mut bytes = LaserScan::default().encode();
        // The ranges count sits after header (12 bytes incl. "\0" frame id + pad) and 7 floats.
        let at = 4 + 8 + 4 + 1 + 3 + 28;
        bytes[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        let err = LaserScan::decode(&bytes).unwrap_err().to_string();
        assert!(err.contains("`ranges` at byte 48"), "{err}");
        let mut bytes = LaserScan::default().encode();
        bytes[12..16].copy_from_slice(&0u32.to_le_bytes());
        let err = LaserScan::decode(&bytes).unwrap_err().to_string();
        assert!(err.contains("header.frame_id"), "{err}");
        let err = LaserScan::decode(&[0, 0, 0, 0]).unwrap_err().to_string();
        assert!(err.contains("encapsulation"), "{err}");
    }
}
