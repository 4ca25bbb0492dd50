//! `std_msgs/msg/Float32MultiArray`: the filter's probabilities at full
//! precision on `--probabilities-topic`, a standard type every ROS 2 node
//! decodes (the project's own `deeptrack_msgs/msg/Occupancy` would need a
//! message package on the robot).
//!
//! The cells are in the order of the `nav_msgs/OccupancyGrid` published
//! beside it (`data[j * width + i]`, row `j` from the grid's origin; see
//! [`recording::ros2`]), so the grid's `info` places them; the layout has
//! two dimensions, `height` (stride `width * height`) then `width` (stride
//! `width`), and offset 0.

use common::geometry::GridSpecError;
use common::msg::OccupancyMsg;
use recording::cdr::{CdrReader, CdrWriter};
use recording::ros2::{CdrError, CdrMessage};

/// `std_msgs/MultiArrayDimension`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Dimension {
    pub label: String,
    pub size: u32,
    pub stride: u32,
}

/// `std_msgs/msg/Float32MultiArray`.
#[derive(Debug, Clone, PartialEq)]
pub struct Float32MultiArray {
    pub dim: Vec<Dimension>,
    pub data_offset: u32,
    pub data: Vec<f32>,
}

/// The fewest bytes a `MultiArrayDimension` takes (an empty label's length
/// and NUL, size, stride): bounds a declared count before anything is read.
const MIN_DIMENSION_BYTES: usize = 13;

impl CdrMessage for Float32MultiArray {
    const TYPE_NAME: &'static str = "std_msgs/msg/Float32MultiArray";
    const DEFINITION: &'static str = "MultiArrayLayout  layout\nfloat32[]         data\n";
    const DEPENDENCIES: &'static [(&'static str, &'static str)] = &[
        (
            "std_msgs/MultiArrayLayout",
            "MultiArrayDimension[] dim\nuint32 data_offset\n",
        ),
        (
            "std_msgs/MultiArrayDimension",
            "string label\nuint32 size\nuint32 stride\n",
        ),
    ];

    fn write(&self, w: &mut CdrWriter) {
        w.count(self.dim.len());
        for d in &self.dim {
            w.string(&d.label);
            w.u32(d.size);
            w.u32(d.stride);
        }
        w.u32(self.data_offset);
        w.f32_seq(&self.data);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let n = r.count("layout.dim", MIN_DIMENSION_BYTES, 4)?;
        let mut dim = Vec::with_capacity(n);
        for _ in 0..n {
            dim.push(Dimension {
                label: r.string("layout.dim.label")?,
                size: r.u32("layout.dim.size")?,
                stride: r.u32("layout.dim.stride")?,
            });
        }
        Ok(Self {
            dim,
            data_offset: r.u32("layout.data_offset")?,
            data: r.f32_seq("data")?,
        })
    }
}

impl Float32MultiArray {
    /// The answer's probabilities in the grid's cell order (module docs).
    pub fn from_occupancy(msg: &OccupancyMsg) -> Result<Self, GridSpecError> {
        let spec = msg.geometry.spec()?;
        let (width, height) = (spec.width, spec.height);
        let rows = &msg.probabilities[..spec.cells()];
        // Map row j is the project's row height - 1 - j.
        let data = rows.chunks(width).rev().flatten().copied().collect();
        Ok(Self {
            dim: vec![
                Dimension {
                    label: "height".into(),
                    size: height as u32,
                    stride: (width * height) as u32,
                },
                Dimension {
                    label: "width".into(),
                    size: width as u32,
                    stride: width as u32,
                },
            ],
            data_offset: 0,
            data,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::GridGeometry;
    use recording::ros2::OccupancyGrid;

    #[test]
    fn cells_follow_the_grid_and_survive_a_round_trip() {
        // SAFETY: OccupancyMsg is plain old data, valid as all-zero bytes.
        let mut occ: Box<OccupancyMsg> = unsafe { Box::new_zeroed().assume_init() };
        occ.geometry = GridGeometry {
            width: 3,
            height: 2,
            resolution: 0.5,
            robot_row: 1,
            robot_col: 1,
        };
        for i in 0..6 {
            occ.probabilities[i] = 0.1 + i as f32 * 0.15;
        }
        let array = Float32MultiArray::from_occupancy(&occ).unwrap();
        let grid = OccupancyGrid::from_occupancy(&occ, "laser").unwrap();
        assert_eq!(array.data.len(), grid.data.len());
        for (p, percent) in array.data.iter().zip(&grid.data) {
            assert_eq!((p * 100.0).round() as i8, *percent);
        }
        assert_eq!(array.data[..3], occ.probabilities[3..6]);
        let decoded = Float32MultiArray::decode(&array.encode()).unwrap();
        assert_eq!(decoded, array);
    }

    #[test]
    fn a_hostile_dimension_count_is_refused() {
        let mut w = CdrWriter::new();
        w.u32(u32::MAX);
        let err = Float32MultiArray::decode(&w.into_bytes()).unwrap_err();
        assert!(matches!(err, CdrError::BadCount { .. }), "{err}");
    }
}
