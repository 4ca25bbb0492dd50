//! Scan → observation decoding: the official code's v1.1 rule
//! (docs/ARCHITECTURE.md#scan-decoding) with REP 117 semantics for bad ranges.
//!
//! Every cell of the grid takes the beam whose bearing is nearest the bearing
//! of the cell centre in the robot frame. With `r` the distance of the cell
//! centre and `R` that beam's range, and `h = 0.7071 · resolution` (half a
//! cell diagonal):
//!
//! * `occupied = |R − r| < h` — the beam ends in (or next to) the cell;
//! * `visible  = r < R + h` — the beam passed through the cell or ended in it.
//!
//! REP 117 values:
//!
//! * `+inf` (no return): the beam travelled to `range_max` without hitting
//!   anything, so the cells whose centre lies *within* `range_max`
//!   (`r < range_max`) are visible and none is occupied. The limit is the
//!   cell centre, not `range_max + h`: a cell the beam only grazed at its
//!   near edge was not seen to be empty.
//! * NaN (measurement error), `−inf` (object too close) and finite values
//!   outside `[range_min, range_max]`: the beam says nothing, its cells stay
//!   unobserved ({0, 0}).
//!
//! Cells whose bearing lies more than half an increment outside the arc the
//! beams cover (partial fields of view) take no beam and stay unobserved.
//!
//! The robot's own cell (r = 0) has no bearing. It is decoded through the
//! *central* beam of the scan (index `beam_count / 2`, which points forward
//! for 360° scanners starting behind the robot and for symmetric partial
//! scanners, and always lies inside the field of view): it is visible whenever that beam returned a usable range, and
//! occupied only if that range is below `h` (something touching the
//! scanner). So an all-NaN scan leaves the whole grid, robot cell included,
//! unobserved.
//!
//! Decoding runs every filter step, so the per-geometry work (bearings,
//! nearest beams, distances) is done once into a flat lookup table
//! ([`ScanDecoder::new`]) and [`ScanDecoder::decode`] is a single
//! allocation-free pass over the cells: gather the beam's range, two
//! comparisons, two stores. The pass has an AVX-512 path (16 cells per
//! gather) chosen at run time, and a portable path; both give identical
//! results (tests compare them on every kind of range).

use std::f64::consts::TAU;

use thiserror::Error;

use crate::geometry::{GridSpec, GridSpecError};
use crate::grid::{OBSERVATION_CHANNELS, OCCUPIED, Observation, VISIBLE};
use crate::msg::{MAX_BEAMS, ScanMsg, ScanRejection};

/// Half the diagonal of a unit cell, the official rule's tolerance. The
/// official code's literal 0.7071 rather than 1/√2, so that grids decoded
/// here match its grids at the boundaries too.
#[allow(clippy::approx_constant)]
pub const HALF_DIAGONAL: f32 = 0.7071;

// The kernels write the visible plane first and the occupied plane second.
const _: () = assert!(VISIBLE == 0 && OCCUPIED == 1 && OBSERVATION_CHANNELS == 2);

/// Most full turns the beams of one scan may sweep. One turn plus overlap
/// is common (drivers that repeat the first bearing at the end); more than
/// two turns is no scanner, and the bound keeps the table build cheap.
const MAX_TURNS: f64 = 2.0;

/// The last turn [`ScanGeometry::nearest_beam`] looks at: with at least one
/// beam per turn, beam `last ≤ MAX_TURNS · beams_per_turn`, so a candidate
/// `u + turn · beams_per_turn` (with `u < beams_per_turn`) can reach
/// `last + 0.5` only for `turn ≤ MAX_TURNS`.
const LAST_CANDIDATE_TURN: i32 = MAX_TURNS as i32;

/// Slack, in increments, when deciding whether a bearing is within half an
/// increment of a beam: bearings exactly at the edge of the arc count as
/// covered despite rounding.
const COVER_SLACK: f64 = 1e-9;

/// Why a scan cannot be decoded.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ScanError {
    /// The beam count is 0 or more than [`MAX_BEAMS`].
    #[error("Unable to decode the scan since it has {0} beams (must be 1..={MAX_BEAMS})")]
    BeamCount(usize),
    /// `angle_min` is NaN or infinite.
    #[error("Unable to decode the scan since angle_min = {0} rad is not finite")]
    AngleMin(f32),
    /// `angle_increment` is zero, NaN, infinite or more than a full turn.
    #[error(
        "Unable to decode the scan since angle_increment = {0} rad is zero, not finite or more than a full turn (2π)"
    )]
    AngleIncrement(f32),
    /// The beams sweep more than two full turns (`(beam_count − 1) · |angle_increment| > 4π`).
    #[error(
        "Unable to decode the scan since its {beam_count} beams {angle_increment} rad apart sweep more than two full turns"
    )]
    ArcTooWide {
        beam_count: usize,
        angle_increment: f32,
    },
    /// The valid range interval is not `0 ≤ range_min < range_max < ∞`.
    #[error(
        "Unable to decode the scan since its valid ranges [{range_min}, {range_max}] m are not 0 <= range_min < range_max < inf"
    )]
    RangeLimits { range_min: f32, range_max: f32 },
    /// The grid the decoder should fill is invalid.
    #[error("Unable to decode the scan since the grid is invalid: {0}")]
    Grid(#[from] GridSpecError),
    /// The number of ranges differs from the geometry's beam count.
    #[error("Unable to decode the scan since it carries {found} ranges for {expected} beams")]
    RangeCount { expected: usize, found: usize },
    /// The output observation is not a contiguous `[2, height, width]` array of the decoder's grid.
    #[error(
        "Unable to decode the scan since the observation has shape {found:?} (or is not contiguous), not [2, {height}, {width}]"
    )]
    ObservationShape {
        found: Vec<usize>,
        height: usize,
        width: usize,
    },
}

impl ScanError {
    /// The counter a rejected scan is counted under.
    pub fn rejection(&self) -> ScanRejection {
        match self {
            ScanError::BeamCount(_) => ScanRejection::BeamCount,
            ScanError::AngleMin(_) => ScanRejection::AngleMin,
            ScanError::AngleIncrement(_) => ScanRejection::AngleIncrement,
            ScanError::ArcTooWide { .. } => ScanRejection::ArcTooWide,
            ScanError::RangeLimits { .. } => ScanRejection::RangeLimits,
            ScanError::RangeCount { .. } => ScanRejection::RangeCount,
            ScanError::Grid(_) | ScanError::ObservationShape { .. } => ScanRejection::Internal,
        }
    }
}

/// The angular layout and range limits of a scan: the fields of
/// `sensor_msgs/LaserScan` the decoding depends on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanGeometry {
    /// Number of beams (entries of `ranges`).
    pub beam_count: usize,
    /// Bearing of beam 0 in the robot frame, radians, counter-clockwise from +x.
    pub angle_min: f32,
    /// Bearing step from one beam to the next, radians; negative for
    /// clockwise scanners.
    pub angle_increment: f32,
    /// Shortest valid range, metres.
    pub range_min: f32,
    /// Longest valid range, metres.
    pub range_max: f32,
}

impl From<&ScanMsg> for ScanGeometry {
    fn from(msg: &ScanMsg) -> Self {
        Self {
            beam_count: msg.beam_count as usize,
            angle_min: msg.angle_min,
            angle_increment: msg.angle_increment,
            range_min: msg.range_min,
            range_max: msg.range_max,
        }
    }
}

impl ScanGeometry {
    /// A 360° scanner: `beam_count` beams evenly spaced counter-clockwise
    /// from −π (straight behind), so beam `beam_count / 2` looks forward.
    pub fn full_circle(beam_count: usize, range_min: f32, range_max: f32) -> Self {
        Self {
            beam_count,
            angle_min: -std::f32::consts::PI,
            angle_increment: std::f32::consts::TAU / beam_count as f32,
            range_min,
            range_max,
        }
    }

    /// Checks everything decoding relies on.
    pub fn validate(&self) -> Result<(), ScanError> {
        if self.beam_count == 0 || self.beam_count > MAX_BEAMS {
            return Err(ScanError::BeamCount(self.beam_count));
        }
        if !self.angle_min.is_finite() {
            return Err(ScanError::AngleMin(self.angle_min));
        }
        // Bounded above too: a one-beam scan sweeps nothing whatever its
        // increment, and `nearest_beam` steps through the candidate turns in
        // units of TAU / |increment|, which must stay at least 1.
        let increment = f64::from(self.angle_increment).abs();
        if !increment.is_finite() || increment == 0.0 || increment > TAU {
            return Err(ScanError::AngleIncrement(self.angle_increment));
        }
        let sweep = (self.beam_count - 1) as f64 * f64::from(self.angle_increment).abs();
        if sweep > MAX_TURNS * TAU {
            return Err(ScanError::ArcTooWide {
                beam_count: self.beam_count,
                angle_increment: self.angle_increment,
            });
        }
        // Written so that NaN fails too.
        let limits_ok =
            self.range_min >= 0.0 && self.range_min < self.range_max && self.range_max.is_finite();
        if !limits_ok {
            return Err(ScanError::RangeLimits {
                range_min: self.range_min,
                range_max: self.range_max,
            });
        }
        Ok(())
    }

    /// Index of the beam nearest `bearing` (radians, robot frame), or `None`
    /// if the bearing is more than half an increment outside the covered
    /// arc. Ties between overlapping beams go to the lower index.
    ///
    /// Works in units of increments measured from beam 0 in the scan's own
    /// direction, so negative increments and any `angle_min` need no special
    /// case; the candidates are the same bearing one turn back (the
    /// wrap-around from the last beam to the first) and every turn forward
    /// the beams reach.
    ///
    /// Closed-form in cost: a validated geometry has `|increment| ≤ 2π`
    /// (at least one beam per turn) and sweeps at most [`MAX_TURNS`], so the
    /// candidates are the turns −1..=[`LAST_CANDIDATE_TURN`]: at most four
    /// per bearing, whatever the header's values. Each candidate examined
    /// is added to `examined`, so that tests can check the bound.
    fn nearest_beam(&self, bearing: f64, examined: &mut usize) -> Option<usize> {
        let increment = f64::from(self.angle_increment);
        let step = increment.abs();
        let beams_per_turn = TAU / step;
        let last = (self.beam_count - 1) as f64;
        // Offset from beam 0 in the scan direction, in [0, 1) turns.
        let offset = ((bearing - f64::from(self.angle_min)) * increment.signum()).rem_euclid(TAU);
        let u = offset / step;
        let mut best: Option<(usize, f64)> = None;
        for turn in -1..=LAST_CANDIDATE_TURN {
            *examined += 1;
            let v = u + f64::from(turn) * beams_per_turn;
            if v > last + 0.5 + COVER_SLACK {
                break;
            }
            let k = v.round().clamp(0.0, last);
            let miss = (v - k).abs();
            if miss <= 0.5 + COVER_SLACK && best.is_none_or(|(_, b)| miss < b) {
                best = Some((k as usize, miss));
            }
        }
        best.map(|(k, _)| k)
    }
}

/// Range limits and tolerance of one decode pass, shared by the kernels.
#[derive(Debug, Clone, Copy)]
struct Limits {
    range_min: f32,
    range_max: f32,
    half_diagonal: f32,
}

/// Decodes scans of one geometry into observations of one grid.
///
/// Holds the per-cell lookup table as two flat row-major arrays (structure
/// of arrays, so the kernels load 16 beam indices and 16 distances per
/// vector): the beam of each cell and the distance of its centre. A cell
/// that no beam covers gets distance `+inf`, which makes both of its
/// comparisons false for every range, so the pass needs no branch for it.
#[derive(Debug, Clone)]
pub struct ScanDecoder {
    grid: GridSpec,
    geometry: ScanGeometry,
    /// Beam index per cell (0 for uncovered cells, whose distance is +inf).
    beam_of_cell: Vec<u16>,
    /// Distance from the robot to the cell centre, metres; +inf if uncovered.
    range_of_cell: Vec<f32>,
    /// Candidate beams the last table build examined (see
    /// [`ScanDecoder::table_candidates`]); the build's only running cost
    /// besides the cells themselves.
    table_candidates: usize,
}

impl ScanDecoder {
    /// Builds the lookup table of `geometry` on `grid`.
    pub fn new(grid: &GridSpec, geometry: &ScanGeometry) -> Result<Self, ScanError> {
        grid.validate()?;
        geometry.validate()?;
        let mut decoder = Self {
            grid: *grid,
            geometry: *geometry,
            beam_of_cell: vec![0; grid.cells()],
            range_of_cell: vec![0.0; grid.cells()],
            table_candidates: 0,
        };
        decoder.fill_table();
        Ok(decoder)
    }

    pub fn grid(&self) -> &GridSpec {
        &self.grid
    }

    pub fn geometry(&self) -> &ScanGeometry {
        &self.geometry
    }

    /// How many candidate beams the last table build examined: at most four
    /// per cell whatever the geometry's values (a hostile header must not
    /// stall the step that adopts it), which tests check without timing.
    /// [`ScanDecoder::decode`] does no such search.
    pub fn table_candidates(&self) -> usize {
        self.table_candidates
    }

    /// The beam cell `(row, col)` is decoded from, `None` if no beam covers it.
    pub fn beam_of_cell(&self, row: usize, col: usize) -> Option<usize> {
        let i = self.grid.index(row, col);
        self.range_of_cell[i]
            .is_finite()
            .then_some(usize::from(self.beam_of_cell[i]))
    }

    /// Switches to `geometry`, rebuilding the table only if it differs from
    /// the current one. The table's size depends on the grid alone, so even
    /// a rebuild reuses the buffers and allocates nothing. On error the
    /// decoder keeps its previous geometry.
    pub fn ensure_geometry(&mut self, geometry: &ScanGeometry) -> Result<(), ScanError> {
        if *geometry == self.geometry {
            return Ok(());
        }
        geometry.validate()?;
        self.geometry = *geometry;
        self.fill_table();
        Ok(())
    }

    /// Decodes one scan message, adopting its geometry first (see
    /// [`ScanDecoder::ensure_geometry`]). Allocation-free.
    pub fn decode_msg(&mut self, msg: &ScanMsg, out: &mut Observation) -> Result<(), ScanError> {
        self.ensure_geometry(&ScanGeometry::from(msg))?;
        self.decode(msg.ranges(), out)
    }

    /// Decodes `ranges` (one per beam, REP 117) into `out`, overwriting
    /// every cell. Allocation-free; uses the fastest pass the CPU supports.
    pub fn decode(&self, ranges: &[f32], out: &mut Observation) -> Result<(), ScanError> {
        self.decode_with(ranges, out, kernel::decode_cells)
    }

    /// [`ScanDecoder::decode`] with the occupied channel set by the *behind*
    /// rule, `R ≤ r < R + h`: only the cells whose centre lies at or beyond
    /// the beam's end are occupied, and the cells the beam passed through
    /// (`r < R`) are free, as the beam showed them to be. The official rule's
    /// `|R − r| < h` also marks the cell centres up to `h` in front of the
    /// hit, which are outside the object (against the simulator's truth,
    /// occupied iff the centre is inside an object, only 49% of the official
    /// rule's occupied cells are occupied; 95% of the behind rule's). The
    /// visible channel is the official one. For training targets, not the
    /// filter's input; portable pass only.
    pub fn decode_behind(&self, ranges: &[f32], out: &mut Observation) -> Result<(), ScanError> {
        self.decode_with(ranges, out, kernel::portable_behind)
    }

    /// [`ScanDecoder::decode`] through the portable pass only: the reference
    /// the SIMD pass is tested and benchmarked against.
    pub fn decode_portable(&self, ranges: &[f32], out: &mut Observation) -> Result<(), ScanError> {
        self.decode_with(ranges, out, kernel::portable)
    }

    fn decode_with(
        &self,
        ranges: &[f32],
        out: &mut Observation,
        pass: kernel::Pass,
    ) -> Result<(), ScanError> {
        if ranges.len() != self.geometry.beam_count {
            return Err(ScanError::RangeCount {
                expected: self.geometry.beam_count,
                found: ranges.len(),
            });
        }
        let shape_ok =
            out.data.shape() == [OBSERVATION_CHANNELS, self.grid.height, self.grid.width];
        let planes = out.data.as_slice_mut().filter(|_| shape_ok);
        let Some(planes) = planes else {
            return Err(ScanError::ObservationShape {
                found: out.data.shape().to_vec(),
                height: self.grid.height,
                width: self.grid.width,
            });
        };
        let (visible, occupied) = planes.split_at_mut(self.grid.cells());
        let limits = Limits {
            range_min: self.geometry.range_min,
            range_max: self.geometry.range_max,
            half_diagonal: HALF_DIAGONAL * self.grid.resolution,
        };
        pass(
            &self.beam_of_cell,
            &self.range_of_cell,
            ranges,
            limits,
            visible,
            occupied,
        );
        Ok(())
    }

    /// Fills the lookup table for the current grid and geometry.
    fn fill_table(&mut self) {
        let grid = self.grid;
        let central_beam = self.geometry.beam_count / 2;
        let mut examined = 0;
        for row in 0..grid.height {
            for col in 0..grid.width {
                let i = grid.index(row, col);
                let cell_in_robot = grid.robot_from_cell(row, col);
                let (beam, range) = if (row, col) == (grid.robot_row, grid.robot_col) {
                    (Some(central_beam), 0.0)
                } else {
                    let bearing = f64::from(cell_in_robot.y).atan2(f64::from(cell_in_robot.x));
                    (
                        self.geometry.nearest_beam(bearing, &mut examined),
                        cell_in_robot.length(),
                    )
                };
                match beam {
                    Some(beam) => {
                        // MAX_BEAMS (validated) fits in u16.
                        self.beam_of_cell[i] = beam as u16;
                        self.range_of_cell[i] = range;
                    }
                    None => {
                        self.beam_of_cell[i] = 0;
                        self.range_of_cell[i] = f32::INFINITY;
                    }
                }
            }
        }
        self.table_candidates = examined;
    }
}

/// The per-cell pass, portable and AVX-512.
mod kernel {
    use super::Limits;

    /// Signature of a per-cell pass.
    pub(super) type Pass = fn(&[u16], &[f32], &[f32], Limits, &mut [f32], &mut [f32]);

    /// Decodes every cell; all slices have one entry per cell except
    /// `ranges` (one per beam), and every entry of `beams` indexes `ranges`.
    pub(super) fn decode_cells(
        beams: &[u16],
        cell_ranges: &[f32],
        ranges: &[f32],
        limits: Limits,
        visible: &mut [f32],
        occupied: &mut [f32],
    ) {
        #[cfg(target_arch = "x86_64")]
        if avx512::available() {
            // SAFETY: the CPU supports the enabled features (checked above).
            unsafe { avx512::decode_cells(beams, cell_ranges, ranges, limits, visible, occupied) };
            return;
        }
        portable(beams, cell_ranges, ranges, limits, visible, occupied);
    }

    /// Plain per-cell loop: the reference the SIMD path is tested against.
    pub(super) fn portable(
        beams: &[u16],
        cell_ranges: &[f32],
        ranges: &[f32],
        limits: Limits,
        visible: &mut [f32],
        occupied: &mut [f32],
    ) {
        each_cell(beams, cell_ranges, ranges, visible, occupied, |range, r| {
            decode_cell(range, r, limits)
        });
    }

    /// [`portable`] with the behind rule for the occupied channel (see
    /// [`super::ScanDecoder::decode_behind`]).
    pub(super) fn portable_behind(
        beams: &[u16],
        cell_ranges: &[f32],
        ranges: &[f32],
        limits: Limits,
        visible: &mut [f32],
        occupied: &mut [f32],
    ) {
        each_cell(beams, cell_ranges, ranges, visible, occupied, |range, r| {
            let (v, o) = decode_cell(range, r, limits);
            // Only a usable hit is occupied by the official rule, so `o`
            // already excludes NaN, ±inf and out-of-limits ranges.
            (v, f32::from(u8::from(o == 1.0 && r >= range)))
        });
    }

    /// Writes `rule(range of the cell's beam, r)` into every cell.
    #[inline(always)]
    fn each_cell(
        beams: &[u16],
        cell_ranges: &[f32],
        ranges: &[f32],
        visible: &mut [f32],
        occupied: &mut [f32],
        rule: impl Fn(f32, f32) -> (f32, f32),
    ) {
        let cells = beams
            .iter()
            .zip(cell_ranges)
            .zip(visible.iter_mut().zip(occupied.iter_mut()));
        for ((&beam, &r), (vis, occ)) in cells {
            (*vis, *occ) = rule(ranges[usize::from(beam)], r);
        }
    }

    /// `(visible, occupied)` of a cell at distance `r` on a beam of range `range`.
    #[inline(always)]
    pub(super) fn decode_cell(range: f32, r: f32, limits: Limits) -> (f32, f32) {
        // False for NaN, ±inf and out-of-limits values alike.
        let usable = range >= limits.range_min && range <= limits.range_max;
        let visible_to = if usable {
            range + limits.half_diagonal
        } else if range == f32::INFINITY {
            limits.range_max
        } else {
            f32::NEG_INFINITY
        };
        let hit = if usable { range } else { f32::INFINITY };
        let visible = r < visible_to;
        let occupied = (hit - r).abs() < limits.half_diagonal;
        (f32::from(u8::from(visible)), f32::from(u8::from(occupied)))
    }

    #[cfg(target_arch = "x86_64")]
    pub(super) mod avx512 {
        use std::arch::x86_64::*;

        use super::Limits;

        pub(crate) fn available() -> bool {
            is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512bw")
                && is_x86_feature_detected!("avx512vl")
        }

        /// 16 cells per step: widen 16 beam indices, gather their ranges,
        /// evaluate the rule as mask operations, store 0/1 with zero-masked
        /// moves. The tail runs the same code under a lane mask.
        ///
        /// # Safety
        /// The CPU must support AVX-512F, BW and VL; the slices must
        /// satisfy [`super::decode_cells`]'s contract.
        #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
        pub(crate) unsafe fn decode_cells(
            beams: &[u16],
            cell_ranges: &[f32],
            ranges: &[f32],
            limits: Limits,
            visible: &mut [f32],
            occupied: &mut [f32],
        ) {
            let n = beams.len();
            assert!(cell_ranges.len() == n && visible.len() == n && occupied.len() == n);
            // The gathers below read ranges[beam] unchecked.
            debug_assert!(beams.iter().all(|&b| usize::from(b) < ranges.len()));
            let range_min = _mm512_set1_ps(limits.range_min);
            let range_max = _mm512_set1_ps(limits.range_max);
            let half_diagonal = _mm512_set1_ps(limits.half_diagonal);
            let inf = _mm512_set1_ps(f32::INFINITY);
            let neg_inf = _mm512_set1_ps(f32::NEG_INFINITY);
            let one = _mm512_set1_ps(1.0);
            let mut i = 0;
            while i < n {
                let lanes: __mmask16 = if n - i >= 16 {
                    0xFFFF
                } else {
                    (1u16 << (n - i)) - 1
                };
                // SAFETY: every access is masked to lanes i..min(i + 16, n),
                // in bounds of the per-cell slices; gathered indices are beam
                // numbers < ranges.len() (the decoder's table invariant).
                unsafe {
                    let beam16 = _mm256_maskz_loadu_epi16(lanes, beams.as_ptr().add(i).cast());
                    let beam = _mm512_cvtepu16_epi32(beam16);
                    let range = _mm512_mask_i32gather_ps::<4>(
                        _mm512_setzero_ps(),
                        lanes,
                        beam,
                        ranges.as_ptr(),
                    );
                    let r = _mm512_maskz_loadu_ps(lanes, cell_ranges.as_ptr().add(i));
                    let usable = _mm512_cmp_ps_mask::<_CMP_GE_OQ>(range, range_min)
                        & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(range, range_max);
                    let no_return = _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(range, inf);
                    let visible_to = _mm512_mask_blend_ps(no_return, neg_inf, range_max);
                    let visible_to = _mm512_mask_blend_ps(
                        usable,
                        visible_to,
                        _mm512_add_ps(range, half_diagonal),
                    );
                    let hit = _mm512_mask_blend_ps(usable, inf, range);
                    let distance = _mm512_abs_ps(_mm512_sub_ps(hit, r));
                    let is_visible = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(r, visible_to);
                    let is_occupied = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(distance, half_diagonal);
                    _mm512_mask_storeu_ps(
                        visible.as_mut_ptr().add(i),
                        lanes,
                        _mm512_maskz_mov_ps(is_visible, one),
                    );
                    _mm512_mask_storeu_ps(
                        occupied.as_mut_ptr().add(i),
                        lanes,
                        _mm512_maskz_mov_ps(is_occupied, one),
                    );
                }
                i += 16;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            range_min: 0.1,
            range_max: 30.0,
            half_diagonal: HALF_DIAGONAL,
        }
    }

    #[test]
    fn one_cell_follows_the_rule() {
        let l = limits();
        // Hit at 10 m: cells before are free, the hit cell occupied, beyond unseen.
        assert_eq!(kernel::decode_cell(10.0, 5.0, l), (1.0, 0.0));
        assert_eq!(kernel::decode_cell(10.0, 10.0, l), (1.0, 1.0));
        assert_eq!(kernel::decode_cell(10.0, 10.7, l), (1.0, 1.0));
        assert_eq!(kernel::decode_cell(10.0, 10.71, l), (0.0, 0.0));
        assert_eq!(kernel::decode_cell(10.0, 12.0, l), (0.0, 0.0));
        // No return: visible up to range_max (cell centre), never occupied.
        assert_eq!(kernel::decode_cell(f32::INFINITY, 29.9, l), (1.0, 0.0));
        assert_eq!(kernel::decode_cell(f32::INFINITY, 30.1, l), (0.0, 0.0));
        // Unusable ranges observe nothing.
        for bad in [f32::NAN, f32::NEG_INFINITY, 0.05, 30.5, -1.0] {
            assert_eq!(kernel::decode_cell(bad, 0.0, l), (0.0, 0.0), "{bad}");
            assert_eq!(kernel::decode_cell(bad, 5.0, l), (0.0, 0.0), "{bad}");
        }
        // Uncovered cells (distance +inf) are unobserved whatever the range.
        for range in [10.0, f32::INFINITY, f32::NAN, f32::NEG_INFINITY] {
            assert_eq!(kernel::decode_cell(range, f32::INFINITY, l), (0.0, 0.0));
        }
    }

    #[test]
    fn simd_matches_portable_on_every_kind_of_range() {
        #[cfg(target_arch = "x86_64")]
        {
            if !kernel::avx512::available() {
                eprintln!("AVX-512 not available: only the portable path exists here");
                return;
            }
            // Ranges of every class, cells at distances around them, odd
            // lengths so that the masked tail runs.
            let ranges = [
                0.0,
                0.05,
                0.1,
                3.0,
                10.0,
                29.99,
                30.0,
                30.01,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::NAN,
                -2.0,
            ];
            for n in [1, 15, 16, 17, 100, 2501] {
                let beams: Vec<u16> = (0..n).map(|i| ((i * 7) % ranges.len()) as u16).collect();
                let cell_ranges: Vec<f32> = (0..n)
                    .map(|i| match i % 9 {
                        8 => f32::INFINITY,
                        k => 0.37 * (i % 97) as f32 + 0.1 * k as f32,
                    })
                    .collect();
                let mut expected = (vec![9.0; n], vec![9.0; n]);
                let mut simd = (vec![9.0; n], vec![9.0; n]);
                kernel::portable(
                    &beams,
                    &cell_ranges,
                    &ranges,
                    limits(),
                    &mut expected.0,
                    &mut expected.1,
                );
                // SAFETY: availability checked above.
                unsafe {
                    kernel::avx512::decode_cells(
                        &beams,
                        &cell_ranges,
                        &ranges,
                        limits(),
                        &mut simd.0,
                        &mut simd.1,
                    )
                };
                assert_eq!(expected, simd, "n = {n}");
            }
        }
    }

    #[test]
    fn nearest_beam_unit_arithmetic() {
        let g = ScanGeometry {
            beam_count: 4,
            angle_min: 0.0,
            angle_increment: 0.5,
            range_min: 0.0,
            range_max: 10.0,
        };
        let nearest = |bearing| g.nearest_beam(bearing, &mut 0);
        assert_eq!(nearest(0.0), Some(0));
        assert_eq!(nearest(0.74), Some(1));
        assert_eq!(nearest(0.76), Some(2));
        assert_eq!(nearest(1.74), Some(3));
        assert_eq!(nearest(1.76), None);
        assert_eq!(nearest(-0.24), Some(0));
        assert_eq!(nearest(-0.26), None);
        // Same bearings a turn away.
        assert_eq!(nearest(0.74 + TAU), Some(1));
        assert_eq!(nearest(0.74 - 2.0 * TAU), Some(1));
    }
}
