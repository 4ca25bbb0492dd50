//! Scan → observation decoding against hand-built scans and a brute-force
//! reference that applies the rule of
//! docs/ARCHITECTURE.md#scan-decoding literally (nearest beam found by
//! trying every beam, angles wrapped with `rem_euclid`).

use std::f64::consts::PI;

use common::geometry::GridSpec;
use common::grid::Observation;
use common::msg::{MAX_BEAMS, ScanMsg};
use common::scan::{ScanDecoder, ScanError, ScanGeometry};

mod decode_support;

use decode_support::{cell, check_against_reference, scan_msg};
use test_support::allocations_during;

// Counts allocator calls for `allocations_during`.
test_support::count_allocations!();

// ---- helpers ----

const RANGE_MIN: f32 = 0.1;
const RANGE_MAX: f32 = 60.0;

fn full_circle(beams: usize) -> ScanGeometry {
    ScanGeometry::full_circle(beams, RANGE_MIN, RANGE_MAX)
}

/// Decodes through both passes (dispatching and portable), which must agree.
fn decode(grid: &GridSpec, geometry: &ScanGeometry, ranges: &[f32]) -> Observation {
    let decoder = ScanDecoder::new(grid, geometry).unwrap();
    let mut obs = Observation::empty(grid);
    obs.data.fill(7.0); // every cell must be overwritten
    decoder.decode(ranges, &mut obs).unwrap();
    let mut portable = Observation::empty(grid);
    portable.data.fill(7.0);
    decoder.decode_portable(ranges, &mut portable).unwrap();
    assert_eq!(obs, portable, "SIMD and portable passes differ");
    obs
}

/// Deterministic ranges of every REP 117 class, mostly real hits.
fn mixed_ranges(geometry: &ScanGeometry, seed: u64) -> Vec<f32> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..geometry.beam_count)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (state >> 40) as f32 / (1u64 << 24) as f32;
            match (state >> 33) % 16 {
                0 => f32::INFINITY,
                1 => f32::NAN,
                2 => f32::NEG_INFINITY,
                3 => geometry.range_min * u, // below range_min
                4 => geometry.range_max * (1.0 + u) + 0.01, // above range_max
                _ => geometry.range_min + u * (40.0 - geometry.range_min), // a hit
            }
        })
        .collect()
}

// ---- a single beam, by hand ----

/// 720 beams, all NaN except the forward one (index 360, bearing 0).
fn single_forward_beam(range: f32) -> Vec<f32> {
    let mut ranges = vec![f32::NAN; 720];
    ranges[360] = range;
    ranges
}

#[test]
fn a_hit_is_visible_and_occupied_with_free_space_before_and_nothing_beyond() {
    let grid = GridSpec::default();
    let obs = decode(&grid, &full_circle(720), &single_forward_beam(10.0));
    // Straight ahead, row 45 − d is d metres away.
    assert_eq!(cell(&obs, 35, 25), (1.0, 1.0), "the hit cell");
    for row in 36..45 {
        assert_eq!(cell(&obs, row, 25), (1.0, 0.0), "free cell in row {row}");
    }
    for row in 0..35 {
        assert_eq!(
            cell(&obs, row, 25),
            (0.0, 0.0),
            "occluded cell in row {row}"
        );
    }
    // The robot's cell is seen through the central (forward) beam: free.
    assert_eq!(cell(&obs, 45, 25), (1.0, 0.0));
    // No other cell takes beam 360: everything else is unobserved.
    let observed: usize = obs.visible().iter().map(|&v| v as usize).sum();
    assert_eq!(observed, 10 + 1);
}

#[test]
fn a_hit_between_cell_centres_occupies_both_neighbours() {
    let grid = GridSpec::default();
    // 10.5 m: |10.5 − 10| and |10.5 − 11| are both < 0.7071.
    let obs = decode(&grid, &full_circle(720), &single_forward_beam(10.5));
    assert_eq!(cell(&obs, 35, 25), (1.0, 1.0));
    assert_eq!(cell(&obs, 34, 25), (1.0, 1.0));
    assert_eq!(cell(&obs, 33, 25), (0.0, 0.0));
    assert_eq!(cell(&obs, 36, 25), (1.0, 0.0));
}

#[test]
fn the_rule_scales_with_the_resolution() {
    let grid = GridSpec {
        width: 40,
        height: 40,
        resolution: 0.25,
        robot_row: 30,
        robot_col: 20,
    };
    // 2.5 m ahead = 10 cells = row 20; tolerance 0.177 m.
    let obs = decode(&grid, &full_circle(720), &single_forward_beam(2.5));
    assert_eq!(cell(&obs, 20, 20), (1.0, 1.0));
    assert_eq!(cell(&obs, 21, 20), (1.0, 0.0));
    assert_eq!(cell(&obs, 19, 20), (0.0, 0.0));
}

#[test]
fn no_return_sees_up_to_range_max_and_occupies_nothing() {
    let grid = GridSpec::default();
    let geometry = ScanGeometry::full_circle(720, RANGE_MIN, 20.0);
    let obs = decode(&grid, &geometry, &vec![f32::INFINITY; 720]);
    for row in 0..grid.height {
        for col in 0..grid.width {
            let r = grid.robot_from_cell(row, col).length();
            let expected = if r < 20.0 { 1.0 } else { 0.0 };
            assert_eq!(
                cell(&obs, row, col),
                (expected, 0.0),
                "({row}, {col}) r={r}"
            );
        }
    }
    // Exactly at range_max is beyond reach (the limit is the cell centre).
    assert_eq!(cell(&obs, 25, 25), (0.0, 0.0));
    assert_eq!(cell(&obs, 26, 25), (1.0, 0.0));
}

#[test]
fn unusable_ranges_observe_nothing() {
    let grid = GridSpec::default();
    let geometry = ScanGeometry::full_circle(720, 0.5, 30.0);
    for bad in [f32::NAN, f32::NEG_INFINITY, 0.4, 0.0, -3.0, 30.5, 1e30] {
        let mut ranges = vec![f32::INFINITY; 720];
        ranges[360] = bad;
        let obs = decode(&grid, &geometry, &ranges);
        for row in 0..45 {
            assert_eq!(cell(&obs, row, 25), (0.0, 0.0), "range {bad}, row {row}");
        }
        // The robot cell shares the forward beam, so it is unobserved too.
        assert_eq!(cell(&obs, 45, 25), (0.0, 0.0), "range {bad}");
        // Neighbouring bearings still see through their +inf beams.
        assert_eq!(cell(&obs, 40, 24), (1.0, 0.0), "range {bad}");
    }
}

#[test]
fn limits_themselves_are_valid_ranges() {
    let grid = GridSpec::default();
    let geometry = ScanGeometry::full_circle(720, 3.0, 12.0);
    let at_min = decode(&grid, &geometry, &single_forward_beam(3.0));
    assert_eq!(cell(&at_min, 42, 25), (1.0, 1.0));
    let at_max = decode(&grid, &geometry, &single_forward_beam(12.0));
    assert_eq!(cell(&at_max, 33, 25), (1.0, 1.0));
}

#[test]
fn the_robot_cell_takes_the_central_beam() {
    let grid = GridSpec::default();
    let geometry = full_circle(720);
    let decoder = ScanDecoder::new(&grid, &geometry).unwrap();
    assert_eq!(decoder.beam_of_cell(45, 25), Some(360));
    // Something touching the scanner.
    let obs = decode(&grid, &geometry, &single_forward_beam(0.5));
    assert_eq!(cell(&obs, 45, 25), (1.0, 1.0));
    // A rear-facing 90° sector still observes the robot cell.
    let rear = ScanGeometry {
        beam_count: 91,
        angle_min: (0.75 * PI) as f32,
        angle_increment: (0.5 * PI / 90.0) as f32,
        range_min: RANGE_MIN,
        range_max: RANGE_MAX,
    };
    let decoder = ScanDecoder::new(&grid, &rear).unwrap();
    assert_eq!(decoder.beam_of_cell(45, 25), Some(45));
}

// ---- the nearest-beam table, by hand ----

#[test]
fn nearest_beam_on_hand_checked_cells() {
    let grid = GridSpec::default();
    let decoder = ScanDecoder::new(&grid, &full_circle(720)).unwrap();
    assert_eq!(decoder.beam_of_cell(35, 25), Some(360), "ahead, 0°");
    assert_eq!(decoder.beam_of_cell(45, 15), Some(540), "left, +90°");
    assert_eq!(decoder.beam_of_cell(45, 35), Some(180), "right, −90°");
    assert_eq!(decoder.beam_of_cell(35, 15), Some(450), "ahead-left, +45°");
    assert_eq!(decoder.beam_of_cell(49, 25), Some(0), "behind, ±180°");
    // atan2(1, −4) = 165.96° → (165.96 + 180) / 0.5 = 691.9
    assert_eq!(decoder.beam_of_cell(49, 24), Some(692));
    // atan2(−1, −4) = −165.96° → 14.04 / 0.5 = 28.07
    assert_eq!(decoder.beam_of_cell(49, 26), Some(28));
    // atan2(3, 20) = 8.53° → 188.53 / 0.5 = 377.06
    assert_eq!(decoder.beam_of_cell(25, 22), Some(377));
}

/// Eight beams 45° apart starting at −174.27°: the last beam is at 140.73°,
/// so bearings in (163.23°, 180°] are nearest beam 0 *across* the ±π wrap.
#[test]
fn nearest_beam_across_the_wrap() {
    let grid = GridSpec::default();
    let inc = (PI / 4.0) as f32;
    let ccw = ScanGeometry {
        beam_count: 8,
        angle_min: (-PI + 0.1) as f32,
        angle_increment: inc,
        range_min: RANGE_MIN,
        range_max: RANGE_MAX,
    };
    let decoder = ScanDecoder::new(&grid, &ccw).unwrap();
    // (x, y) = (−4, 1): 165.96°, 19.8° from beam 0 across the wrap, 25.2° from beam 7.
    assert_eq!(decoder.beam_of_cell(49, 24), Some(0));
    // (−4, 2): 153.43°, 12.7° from beam 7.
    assert_eq!(decoder.beam_of_cell(49, 23), Some(7));
    // (−4, −1): −165.96°, 8.3° from beam 0.
    assert_eq!(decoder.beam_of_cell(49, 26), Some(0));

    // The same beams listed clockwise: beam 0 at 174.27°, beam 7 at −140.73°.
    let cw = ScanGeometry {
        angle_min: (PI - 0.1) as f32,
        angle_increment: -inc,
        ..ccw
    };
    let decoder = ScanDecoder::new(&grid, &cw).unwrap();
    assert_eq!(
        decoder.beam_of_cell(49, 24),
        Some(0),
        "165.96°: 8.3° from beam 0"
    );
    // −165.96°: 19.8° from beam 0 (174.27° ≡ −185.73°) across the wrap, 25.2° from beam 7.
    assert_eq!(decoder.beam_of_cell(49, 26), Some(0));
    // −153.43°: 12.7° from beam 7.
    assert_eq!(decoder.beam_of_cell(49, 27), Some(7));
}

#[test]
fn a_full_scan_listed_clockwise_decodes_like_the_same_scan_counter_clockwise() {
    let grid = GridSpec::default();
    let ccw = full_circle(720);
    let ranges = mixed_ranges(&ccw, 3);
    // Beam k of the clockwise scan looks where beam (720 − k) % 720 of the other does.
    let cw = ScanGeometry {
        angle_min: ccw.angle_min,
        angle_increment: -ccw.angle_increment,
        ..ccw
    };
    let cw_ranges: Vec<f32> = (0..720).map(|k| ranges[(720 - k) % 720]).collect();
    let a = decode(&grid, &ccw, &ranges);
    let b = decode(&grid, &cw, &cw_ranges);
    // Identical except possibly the robot cell, whose central beam differs.
    let mut diff = 0;
    for row in 0..grid.height {
        for col in 0..grid.width {
            if (row, col) != (45, 25) && cell(&a, row, col) != cell(&b, row, col) {
                diff += 1;
            }
        }
    }
    assert_eq!(diff, 0);
}

// ---- beam counts and fields of view against the reference ----

#[test]
fn full_circles_of_any_beam_count_match_the_reference() {
    let grid = GridSpec::default();
    for beams in [720, 360, 1081, 2048, 7] {
        let geometry = full_circle(beams);
        let ties = check_against_reference(&grid, &geometry, &mixed_ranges(&geometry, 11));
        assert!(ties < 20, "{beams} beams: {ties} ties");
        // Every cell of a full circle is covered.
        let decoder = ScanDecoder::new(&grid, &geometry).unwrap();
        for row in 0..grid.height {
            for col in 0..grid.width {
                assert!(decoder.beam_of_cell(row, col).is_some());
            }
        }
    }
}

#[test]
fn a_270_degree_front_scanner_leaves_the_rear_unobserved() {
    let grid = GridSpec::default();
    // Hokuyo-style: 1081 beams, −135°..+135°.
    let geometry = ScanGeometry {
        beam_count: 1081,
        angle_min: (-0.75 * PI) as f32,
        angle_increment: (1.5 * PI / 1080.0) as f32,
        range_min: RANGE_MIN,
        range_max: RANGE_MAX,
    };
    let ties = check_against_reference(&grid, &geometry, &mixed_ranges(&geometry, 5));
    assert!(ties < 20, "{ties} ties");
    let obs = decode(&grid, &geometry, &vec![f32::INFINITY; 1081]);
    assert_eq!(cell(&obs, 49, 25), (0.0, 0.0), "straight behind");
    assert_eq!(cell(&obs, 47, 24), (0.0, 0.0), "153° behind-left");
    assert_eq!(
        cell(&obs, 47, 27),
        (1.0, 0.0),
        "−135° exactly: the first beam"
    );
    assert_eq!(cell(&obs, 45, 0), (1.0, 0.0), "left");
    assert_eq!(cell(&obs, 0, 25), (1.0, 0.0), "ahead");
}

#[test]
fn sectors_and_odd_layouts_match_the_reference() {
    let grid = GridSpec::default();
    let deg = PI / 180.0;
    let sector = |beams: usize, start: f64, inc: f64| ScanGeometry {
        beam_count: beams,
        angle_min: start as f32,
        angle_increment: inc as f32,
        range_min: RANGE_MIN,
        range_max: RANGE_MAX,
    };
    let cases = [
        sector(91, 45.0 * deg, 1.0 * deg),    // 90° to the left
        sector(91, 135.0 * deg, -deg),        // the same, clockwise
        sector(181, 135.0 * deg, 0.5 * deg),  // across the ±π wrap, behind
        sector(7, -30.0 * deg, 10.0 * deg),   // 7 coarse beams ahead
        sector(1, 0.0, 2.0 * deg),            // one beam
        sector(300, 1000.0, 0.3 * deg),       // angle_min many turns away
        sector(2048, -PI, 2.0 * PI / 2000.0), // more than a full turn: overlap
        sector(361, -PI, 2.0 * PI / 360.0),   // first bearing repeated at the end
        sector(720, 0.3, -2.0 * PI / 720.0),  // full circle, clockwise, offset
    ];
    for geometry in &cases {
        let ties = check_against_reference(&grid, geometry, &mixed_ranges(geometry, 17));
        assert!(ties < 20, "{geometry:?}: {ties} ties");
    }
}

#[test]
fn a_sector_listed_either_way_decodes_identically() {
    let grid = GridSpec::default();
    let deg = (PI / 180.0) as f32;
    let left = ScanGeometry {
        beam_count: 91,
        angle_min: 45.0 * deg,
        angle_increment: deg,
        range_min: RANGE_MIN,
        range_max: RANGE_MAX,
    };
    let reversed = ScanGeometry {
        angle_min: 135.0 * deg,
        angle_increment: -deg,
        ..left
    };
    let ranges = mixed_ranges(&left, 23);
    let reversed_ranges: Vec<f32> = ranges.iter().rev().copied().collect();
    let a = decode(&grid, &left, &ranges);
    let b = decode(&grid, &reversed, &reversed_ranges);
    assert_eq!(a, b);
    // Outside the sector nothing is observed, inside something is.
    assert_eq!(cell(&a, 30, 25), (0.0, 0.0), "ahead");
    assert_eq!(cell(&a, 45, 40), (0.0, 0.0), "right");
    assert!(a.visible().iter().any(|&v| v == 1.0));
}

#[test]
fn other_grids_match_the_reference() {
    let grid = GridSpec {
        width: 51,
        height: 51,
        resolution: 0.5,
        robot_row: 25,
        robot_col: 25,
    };
    let geometry = full_circle(720);
    check_against_reference(&grid, &geometry, &mixed_ranges(&geometry, 29));
    let corner = GridSpec {
        width: 33,
        height: 17,
        resolution: 2.0,
        robot_row: 0,
        robot_col: 32,
    };
    check_against_reference(&corner, &geometry, &mixed_ranges(&geometry, 31));
}

// ---- scan messages and changing geometry ----

#[test]
fn messages_rebuild_the_table_only_when_the_geometry_changes() {
    let grid = GridSpec::default();
    let a = full_circle(720);
    let b = ScanGeometry {
        angle_min: a.angle_min + 0.3,
        ..a
    };
    let msg_a = scan_msg(&a, &mixed_ranges(&a, 1));
    let msg_b = scan_msg(&b, &mixed_ranges(&b, 2));
    let mut decoder = ScanDecoder::new(&grid, &a).unwrap();
    let mut obs = Observation::empty(&grid);
    let check = |decoder: &mut ScanDecoder,
                 obs: &mut Observation,
                 msg: &ScanMsg,
                 geometry: &ScanGeometry| {
        let (allocs, ()) = allocations_during(|| decoder.decode_msg(msg, obs).unwrap());
        assert_eq!(allocs, 0);
        assert_eq!(decoder.geometry(), geometry);
        assert_eq!(*obs, decode(&grid, geometry, msg.ranges()));
    };
    check(&mut decoder, &mut obs, &msg_a, &a);
    check(&mut decoder, &mut obs, &msg_a, &a);
    check(&mut decoder, &mut obs, &msg_b, &b);
    check(&mut decoder, &mut obs, &msg_a, &a);

    // A broken geometry is refused and the previous one kept.
    let mut bad = scan_msg(&a, &mixed_ranges(&a, 1));
    bad.angle_increment = 0.0;
    assert_eq!(
        decoder.decode_msg(&bad, &mut obs),
        Err(ScanError::AngleIncrement(0.0))
    );
    assert_eq!(decoder.geometry(), &a);
    check(&mut decoder, &mut obs, &msg_a, &a);
}

#[test]
fn decoding_allocates_nothing() {
    let grid = GridSpec::default();
    let geometry = full_circle(720);
    let decoder = ScanDecoder::new(&grid, &geometry).unwrap();
    let ranges = mixed_ranges(&geometry, 9);
    let mut obs = Observation::empty(&grid);
    let (allocs, ()) = allocations_during(|| {
        for _ in 0..10 {
            decoder.decode(&ranges, &mut obs).unwrap();
        }
    });
    assert_eq!(allocs, 0);
}

// ---- errors ----

#[test]
fn bad_geometries_are_named() {
    let grid = GridSpec::default();
    let good = full_circle(720);
    let cases: [(ScanGeometry, ScanError); 12] = [
        (
            ScanGeometry {
                beam_count: 0,
                ..good
            },
            ScanError::BeamCount(0),
        ),
        (
            ScanGeometry {
                beam_count: MAX_BEAMS + 1,
                ..good
            },
            ScanError::BeamCount(MAX_BEAMS + 1),
        ),
        (
            ScanGeometry {
                angle_min: f32::NAN,
                ..good
            },
            ScanError::AngleMin(f32::NAN),
        ),
        (
            ScanGeometry {
                angle_increment: 0.0,
                ..good
            },
            ScanError::AngleIncrement(0.0),
        ),
        (
            ScanGeometry {
                angle_increment: f32::INFINITY,
                ..good
            },
            ScanError::AngleIncrement(f32::INFINITY),
        ),
        // One beam sweeps nothing whatever its increment, so the sweep
        // bound alone let these through (and the beam lookup then looped
        // for seconds): the increment itself is bounded by a full turn.
        (
            ScanGeometry {
                beam_count: 1,
                angle_increment: 1e30,
                ..good
            },
            ScanError::AngleIncrement(1e30),
        ),
        (
            ScanGeometry {
                beam_count: 1,
                angle_increment: -7.0,
                ..good
            },
            ScanError::AngleIncrement(-7.0),
        ),
        (
            ScanGeometry {
                angle_increment: 0.1,
                beam_count: 200,
                ..good
            },
            ScanError::ArcTooWide {
                beam_count: 200,
                angle_increment: 0.1,
            },
        ),
        (
            ScanGeometry {
                range_min: -0.1,
                ..good
            },
            ScanError::RangeLimits {
                range_min: -0.1,
                range_max: RANGE_MAX,
            },
        ),
        (
            ScanGeometry {
                range_min: RANGE_MAX,
                ..good
            },
            ScanError::RangeLimits {
                range_min: RANGE_MAX,
                range_max: RANGE_MAX,
            },
        ),
        (
            ScanGeometry {
                range_max: f32::INFINITY,
                ..good
            },
            ScanError::RangeLimits {
                range_min: RANGE_MIN,
                range_max: f32::INFINITY,
            },
        ),
        (
            ScanGeometry {
                range_min: f32::NAN,
                ..good
            },
            ScanError::RangeLimits {
                range_min: f32::NAN,
                range_max: RANGE_MAX,
            },
        ),
    ];
    for (geometry, expected) in cases {
        let err = ScanDecoder::new(&grid, &geometry).unwrap_err();
        // NaN fields make PartialEq useless: compare the messages.
        assert_eq!(err.to_string(), expected.to_string());
        assert!(
            err.to_string()
                .starts_with("Unable to decode the scan since")
        );
    }
    let bad_grid = GridSpec {
        robot_row: 50,
        ..grid
    };
    assert!(matches!(
        ScanDecoder::new(&bad_grid, &good),
        Err(ScanError::Grid(_))
    ));
}

#[test]
fn wrong_lengths_and_shapes_are_errors_not_panics() {
    let grid = GridSpec::default();
    let decoder = ScanDecoder::new(&grid, &full_circle(720)).unwrap();
    let mut obs = Observation::empty(&grid);
    for len in [0, 719, 721, 2048] {
        assert_eq!(
            decoder.decode(&vec![1.0; len], &mut obs),
            Err(ScanError::RangeCount {
                expected: 720,
                found: len
            })
        );
    }
    let mut small = Observation::empty(&GridSpec { width: 49, ..grid });
    assert_eq!(
        decoder.decode(&[1.0; 720], &mut small),
        Err(ScanError::ObservationShape {
            found: vec![2, 50, 49],
            height: 50,
            width: 50
        })
    );
    // The right shape in column-major order is refused too.
    let mut fortran = Observation {
        data: ndarray::Array3::zeros(ndarray::ShapeBuilder::f((2, 50, 50))),
    };
    assert!(matches!(
        decoder.decode(&[1.0; 720], &mut fortran),
        Err(ScanError::ObservationShape { .. })
    ));
    // A message whose beam count exceeds the buffer fails on geometry, not indexing.
    let mut msg = scan_msg(&full_circle(720), &[1.0; 720]);
    msg.beam_count = u32::MAX;
    let mut decoder = decoder;
    assert_eq!(
        decoder.decode_msg(&msg, &mut obs),
        Err(ScanError::BeamCount(u32::MAX as usize))
    );
}

// ---- the behind rule (training targets) ----

#[test]
fn the_behind_rule_occupies_only_cells_at_or_beyond_the_hit() {
    let grid = GridSpec::default();
    let decoder = ScanDecoder::new(&grid, &full_circle(720)).unwrap();
    let behind = |range: f32| {
        let mut obs = Observation::empty(&grid);
        obs.data.fill(7.0); // every cell must be overwritten
        decoder
            .decode_behind(&single_forward_beam(range), &mut obs)
            .unwrap();
        obs
    };
    // 10.5 m: the official rule occupies rows 35 (10 m) and 34 (11 m); the
    // beam passed through row 35's centre, so only row 34 is behind the hit.
    let obs = behind(10.5);
    assert_eq!(cell(&obs, 34, 25), (1.0, 1.0));
    assert_eq!(cell(&obs, 35, 25), (1.0, 0.0));
    assert_eq!(cell(&obs, 33, 25), (0.0, 0.0));
    // 10.0 m: the hit is at the centre of row 35, which stays occupied.
    let obs = behind(10.0);
    assert_eq!(cell(&obs, 35, 25), (1.0, 1.0));
    assert_eq!(cell(&obs, 36, 25), (1.0, 0.0));
    // 9.6 m: row 35's centre (10 m) is 0.4 m behind the hit.
    let obs = behind(9.6);
    assert_eq!(cell(&obs, 35, 25), (1.0, 1.0));
    assert_eq!(cell(&obs, 36, 25), (1.0, 0.0));
}

#[test]
fn the_behind_rule_is_the_official_rule_minus_the_cells_before_each_hit() {
    // Every kind of range: the visible channel is the official one, and a
    // cell is occupied iff the official rule occupies it and its centre
    // is not in front of the beam's end.
    let grid = GridSpec::default();
    let geometry = full_circle(720);
    let decoder = ScanDecoder::new(&grid, &geometry).unwrap();
    for seed in 0..4 {
        let ranges = mixed_ranges(&geometry, seed);
        let mut official = Observation::empty(&grid);
        let mut behind = Observation::empty(&grid);
        decoder.decode_portable(&ranges, &mut official).unwrap();
        decoder.decode_behind(&ranges, &mut behind).unwrap();
        assert_eq!(behind.visible(), official.visible(), "seed {seed}");
        let mut dropped = 0;
        for row in 0..grid.height {
            for col in 0..grid.width {
                let Some(beam) = decoder.beam_of_cell(row, col) else {
                    assert_eq!(cell(&behind, row, col), (0.0, 0.0));
                    continue;
                };
                let r = grid.robot_from_cell(row, col).length();
                let in_front = r < ranges[beam];
                let expected = official.occupied()[[row, col]] == 1.0 && !in_front;
                assert_eq!(
                    behind.occupied()[[row, col]],
                    f32::from(u8::from(expected)),
                    "seed {seed} cell ({row}, {col})"
                );
                dropped += usize::from(official.occupied()[[row, col]] == 1.0 && in_front);
            }
        }
        assert!(dropped > 0, "seed {seed}: the case must drop some cells");
    }
}
