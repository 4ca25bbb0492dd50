//! The brute-force decoding reference shared by the decoding tests (the
//! hand-built cases in `decode.rs`, the property tests over arbitrary
//! headers in `scan_header_properties.rs`): the rule of
//! docs/ARCHITECTURE.md#scan-decoding applied literally,
//! nearest beam found by trying every beam, angles wrapped with
//! `rem_euclid`. Test binaries that include it include `support` too.
#![allow(dead_code)] // each test binary uses its own subset

use std::f64::consts::PI;

use common::geometry::GridSpec;
use common::grid::Observation;
use common::msg::ScanMsg;
use common::scan::{HALF_DIAGONAL, ScanDecoder, ScanGeometry};

use test_support::boxed_filled;

/// Bearings this close (radians) to a tie between two beams, or to the edge
/// of the field of view, are left out of the comparison: the decoder's own
/// slack at the edge is 1e-9 increments, up to 6.3e-9 rad for one beam per
/// turn, and either answer is right there.
const TIE_TOLERANCE: f64 = 1e-8;

/// `(visible, occupied)` of cell `(row, col)`.
pub fn cell(obs: &Observation, row: usize, col: usize) -> (f32, f32) {
    (obs.visible()[[row, col]], obs.occupied()[[row, col]])
}

/// Signed angle a − b wrapped to (−π, π].
fn wrap(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w == -PI { PI } else { w }
}

/// The nearest beam by brute force, with the angular miss of the best and
/// the second-best candidate (to recognise ties).
pub fn reference_nearest(geometry: &ScanGeometry, bearing: f64) -> (usize, f64, f64) {
    let mut best = (usize::MAX, f64::INFINITY);
    let mut second = f64::INFINITY;
    for k in 0..geometry.beam_count {
        let beam = f64::from(geometry.angle_min) + k as f64 * f64::from(geometry.angle_increment);
        let miss = wrap(bearing - beam).abs();
        if miss < best.1 {
            second = best.1;
            best = (k, miss);
        } else if miss < second {
            second = miss;
        }
    }
    (best.0, best.1, second)
}

/// What docs/ARCHITECTURE.md#scan-decoding says a cell at distance `r` on a beam of range `range` is.
fn reference_cell(range: f32, r: f32, geometry: &ScanGeometry, res: f32) -> (f32, f32) {
    let h = HALF_DIAGONAL * res;
    let b = |x: bool| if x { 1.0 } else { 0.0 };
    if range == f32::INFINITY {
        (b(r < geometry.range_max), 0.0)
    } else if range.is_finite() && range >= geometry.range_min && range <= geometry.range_max {
        (b(r < range + h), b((range - r).abs() < h))
    } else {
        (0.0, 0.0)
    }
}

/// [`check_decoder_against_reference`] on a decoder built for `geometry`.
pub fn check_against_reference(grid: &GridSpec, geometry: &ScanGeometry, ranges: &[f32]) -> usize {
    check_decoder_against_reference(&ScanDecoder::new(grid, geometry).unwrap(), ranges)
}

/// Compares the decoder's table and output (both passes) with the
/// brute-force reference on every cell except near-ties (bearing equally
/// close to two beams, or exactly at the edge of the field of view), whose
/// count is returned.
pub fn check_decoder_against_reference(decoder: &ScanDecoder, ranges: &[f32]) -> usize {
    let grid = decoder.grid();
    let geometry = decoder.geometry();
    let mut fast = Observation::empty(grid);
    let mut portable = Observation::empty(grid);
    decoder.decode(ranges, &mut fast).unwrap();
    decoder.decode_portable(ranges, &mut portable).unwrap();
    assert_eq!(fast, portable, "SIMD and portable passes differ");
    let half_step = f64::from(geometry.angle_increment).abs() / 2.0;
    let mut ties = 0;
    for row in 0..grid.height {
        for col in 0..grid.width {
            if (row, col) == (grid.robot_row, grid.robot_col) {
                continue;
            }
            let p = grid.robot_from_cell(row, col);
            let bearing = f64::from(p.y).atan2(f64::from(p.x));
            let (beam, miss, second) = reference_nearest(geometry, bearing);
            let covered_tie = miss < half_step && second - miss < TIE_TOLERANCE;
            if covered_tie || (miss - half_step).abs() < TIE_TOLERANCE {
                ties += 1;
                continue;
            }
            let covered = miss <= half_step;
            let expected_beam = covered.then_some(beam);
            assert_eq!(
                decoder.beam_of_cell(row, col),
                expected_beam,
                "cell ({row}, {col}) at bearing {bearing}, {geometry:?}"
            );
            let expected = match expected_beam {
                Some(k) => reference_cell(ranges[k], p.length(), geometry, grid.resolution),
                None => (0.0, 0.0),
            };
            assert_eq!(
                cell(&fast, row, col),
                expected,
                "cell ({row}, {col}) beam {expected_beam:?}"
            );
        }
    }
    ties
}

/// A heap scan message with `geometry`'s header and `ranges` (at most
/// `MAX_BEAMS` of them); the beam count is the geometry's, whatever the
/// number of ranges.
pub fn scan_msg(geometry: &ScanGeometry, ranges: &[f32]) -> Box<ScanMsg> {
    // SAFETY: ScanMsg is plain integers and floats: all-zero is valid.
    let mut msg: Box<ScanMsg> = unsafe { boxed_filled(0) };
    msg.beam_count = geometry.beam_count as u32;
    msg.angle_min = geometry.angle_min;
    msg.angle_increment = geometry.angle_increment;
    msg.range_min = geometry.range_min;
    msg.range_max = geometry.range_max;
    msg.ranges[..ranges.len()].copy_from_slice(ranges);
    msg
}
