//! Property tests over arbitrary scan headers: whatever a `ScanMsg` says
//! (any f32 bit pattern in its angles and range limits, any beam count),
//! the decoder gives an error or a decoder, never panics, and builds its
//! table with a bounded number of beam-lookup candidates (at most four per
//! cell, counted by the decoder itself, not timed); a refused header leaves
//! the previous geometry in place, and the next valid scan decodes. For
//! valid geometries the table and the cells agree with the brute-force
//! reference.

mod decode_support;

use std::f32::consts::{PI, TAU};

use common::geometry::GridSpec;
use common::grid::Observation;
use common::msg::MAX_BEAMS;
use common::scan::{ScanDecoder, ScanGeometry};
use decode_support::{check_decoder_against_reference, scan_msg};
use proptest::prelude::*;
use proptest::sample::select;

/// Candidate beams the table build may examine per cell.
const CANDIDATES_PER_CELL: usize = 4;

/// The grids the filter might run: the default, an odd one with the robot
/// in a corner, a fine one with the robot in the middle.
fn grids() -> impl Strategy<Value = GridSpec> {
    select(vec![
        GridSpec::default(),
        GridSpec {
            width: 33,
            height: 17,
            resolution: 2.0,
            robot_row: 0,
            robot_col: 32,
        },
        GridSpec {
            width: 51,
            height: 51,
            resolution: 0.5,
            robot_row: 25,
            robot_col: 25,
        },
    ])
}

/// Values a hostile or broken driver may put in a float field.
fn special_f32() -> impl Strategy<Value = f32> {
    select(vec![
        f32::NAN,
        -f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        0.0,
        -0.0,
        f32::MIN_POSITIVE,
        -f32::MIN_POSITIVE,
        f32::from_bits(1), // the smallest subnormal
        -f32::from_bits(1),
        1e-30,
        f32::MAX,
        f32::MIN,
        1e30,
        -1e30,
        1e5,
        PI,
        -PI,
        TAU,
        -TAU,
        TAU * (1.0 + f32::EPSILON),
        2.0 * TAU,
        1.0,
        60.0,
    ])
}

/// Any f32: every bit pattern, the special values, and ordinary numbers.
fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        2 => any::<u32>().prop_map(f32::from_bits),
        2 => special_f32(),
        1 => -10.0f32..10.0,
    ]
}

/// Beam counts around the valid range, and far beyond it.
fn any_beam_count() -> impl Strategy<Value = u32> {
    prop_oneof![
        4 => 0..=(MAX_BEAMS as u32 + 5),
        1 => any::<u32>(),
    ]
}

fn any_geometry() -> impl Strategy<Value = ScanGeometry> {
    (any_beam_count(), any_f32(), any_f32(), any_f32(), any_f32()).prop_map(
        |(beam_count, angle_min, angle_increment, range_min, range_max)| ScanGeometry {
            beam_count: beam_count as usize,
            angle_min,
            angle_increment,
            range_min,
            range_max,
        },
    )
}

/// A range of every REP 117 class relative to the limits `[0.5, 40]`
/// (and some arbitrary bit patterns).
fn any_range() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => 0.0f32..45.0,
        1 => special_f32(),
        1 => any::<u32>().prop_map(f32::from_bits),
    ]
}

/// `count` ranges (at most [`MAX_BEAMS`], what a message holds).
fn ranges(count: usize) -> impl Strategy<Value = Vec<f32>> {
    proptest::collection::vec(any_range(), count.min(MAX_BEAMS))
}

/// Geometries `validate` accepts, spread over the whole accepted space:
/// every beam count, increments from subnormal to a full turn either way
/// (up to the two-turn sweep), full circles, and offsets within ±100 rad
/// (beyond that the reference's f64 bearings `angle_min + k · increment`
/// lose the beam index, and neither answer means anything).
fn valid_geometry() -> impl Strategy<Value = ScanGeometry> {
    let increment = prop_oneof![
        4 => 1e-3f64..=1.0,
        1 => Just(1.0),
        1 => 1e-30f64..1e-6,
        1 => Just(1e-40),
    ];
    (
        1..=MAX_BEAMS,
        increment,
        any::<bool>(),
        any::<bool>(),
        prop_oneof![3 => -100.0f32..100.0, 1 => select(vec![-PI, 0.0, PI, 0.5 * PI])],
        0.0f32..5.0,
        0.1f32..60.0,
    )
        .prop_map(
            |(beam_count, fraction, full_circle, clockwise, angle_min, range_min, span)| {
                let widest = if beam_count == 1 {
                    std::f64::consts::TAU
                } else {
                    (2.0 * std::f64::consts::TAU / (beam_count - 1) as f64)
                        .min(std::f64::consts::TAU)
                };
                let magnitude = if full_circle {
                    std::f64::consts::TAU / beam_count as f64
                } else {
                    fraction * widest
                };
                let sign = if clockwise { -1.0 } else { 1.0 };
                ScanGeometry {
                    beam_count,
                    angle_min,
                    // Rounding to f32 may step just over a bound: filtered below.
                    angle_increment: (sign * magnitude) as f32,
                    range_min,
                    range_max: range_min + span,
                }
            },
        )
        .prop_filter("accepted by validate", |g| g.validate().is_ok())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn any_header_gives_an_error_or_a_decoder_built_in_bounded_work(
        grid in grids(),
        (geometry, ranges) in any_geometry().prop_flat_map(|g| (Just(g), ranges(g.beam_count))),
    ) {
        match ScanDecoder::new(&grid, &geometry) {
            Err(e) => {
                prop_assert!(geometry.validate().is_err());
                prop_assert!(e.to_string().starts_with("Unable to decode the scan since"), "{}", e);
            }
            Ok(decoder) => {
                prop_assert!(geometry.validate().is_ok());
                prop_assert!(decoder.table_candidates() <= CANDIDATES_PER_CELL * grid.cells());
                let mut obs = Observation::empty(&grid);
                obs.data.fill(7.0);
                decoder.decode(&ranges, &mut obs).unwrap();
                prop_assert!(obs.data.iter().all(|&v| v == 0.0 || v == 1.0));
            }
        }
    }

    #[test]
    fn a_refused_header_keeps_the_geometry_and_the_next_valid_scan_decodes(
        grid in grids(),
        (hostile, hostile_ranges) in any_geometry().prop_flat_map(|g| (Just(g), ranges(g.beam_count))),
        (valid, valid_ranges) in valid_geometry().prop_flat_map(|g| (Just(g), ranges(g.beam_count))),
    ) {
        let mut decoder = ScanDecoder::new(&grid, &valid).unwrap();
        let mut obs = Observation::empty(&grid);
        match decoder.decode_msg(&scan_msg(&hostile, &hostile_ranges), &mut obs) {
            Err(_) => prop_assert_eq!(decoder.geometry(), &valid),
            Ok(()) => {
                prop_assert!(hostile.validate().is_ok());
                prop_assert!(decoder.table_candidates() <= CANDIDATES_PER_CELL * grid.cells());
            }
        }
        decoder.decode_msg(&scan_msg(&valid, &valid_ranges), &mut obs).unwrap();
        let mut fresh = Observation::empty(&grid);
        ScanDecoder::new(&grid, &valid).unwrap().decode(&valid_ranges, &mut fresh).unwrap();
        prop_assert_eq!(obs, fresh);
    }
}

proptest! {
    // Each case runs the brute-force reference: cells × beams.
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn valid_geometries_decode_as_the_reference_says(
        grid in grids(),
        (geometry, ranges) in valid_geometry().prop_flat_map(|g| (Just(g), ranges(g.beam_count))),
        previous in valid_geometry(),
    ) {
        // Adopted through a message, as the filter does, from another geometry.
        let mut decoder = ScanDecoder::new(&grid, &previous).unwrap();
        let mut obs = Observation::empty(&grid);
        decoder.decode_msg(&scan_msg(&geometry, &ranges), &mut obs).unwrap();
        prop_assert!(decoder.table_candidates() <= CANDIDATES_PER_CELL * grid.cells());
        check_decoder_against_reference(&decoder, &ranges);
    }
}
