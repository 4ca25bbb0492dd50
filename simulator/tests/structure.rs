//! Static structure and the scanner's quirks: beams meet walls at their
//! analytic distance, walls and movers occlude each other (nearest hit
//! wins), the structure's truth rule holds on hand cases, the quirks give
//! the REP 117 values real devices send at the configured rates, and
//! stepping a structured world allocates nothing.

use common::geometry::GridSpec;
use common::msg::{MAX_BEAMS, MAX_OBJECTS, ObjectState};
use glam::Vec2;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use simulator::structure::{Block, Segment, Structure, rasterise_structure, ray_segment};
use simulator::truth::rasterise_onto;
use simulator::{
    NoReturn, Object, PEOPLE_INDOOR_GRID, Scanner, ScannerConfig, Shape, SimConfig, Simulator,
};

test_support::count_allocations!();

fn seg(ax: f32, ay: f32, bx: f32, by: f32) -> Segment {
    Segment {
        a: Vec2::new(ax, ay),
        b: Vec2::new(bx, by),
    }
}

// ------------------------------------------------------ ray / segment

#[test]
fn rays_meet_segments_at_the_analytic_distance() {
    // A wall along x = 5 from y = -10 to 10: the beam at bearing θ meets it
    // at 5 / cos θ while |5 tan θ| <= 10, and misses beyond.
    let wall = seg(5.0, -10.0, 5.0, 10.0);
    for k in -60..=60 {
        let theta = (k as f32).to_radians();
        let got = ray_segment(Vec2::from_angle(theta), &wall);
        let want = 5.0 / theta.cos();
        assert!((got - want).abs() < 1e-5 * want, "θ {k}°: {got} vs {want}");
    }
    let steep = 64f32.to_radians(); // 5·tan 64° = 10.25 > 10
    assert_eq!(ray_segment(Vec2::from_angle(steep), &wall), f32::INFINITY);
    // Behind the robot, and parallel to the ray: no hit.
    assert_eq!(ray_segment(-Vec2::X, &wall), f32::INFINITY);
    assert_eq!(
        ray_segment(Vec2::Y, &seg(1.0, 0.0, 1.0, 5.0)),
        f32::INFINITY
    );
    // Oblique segments: the hit point lies on both the ray and the segment.
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let mut hits = 0;
    for _ in 0..2000 {
        use rand::Rng;
        let s = seg(
            rng.random_range(-8.0..8.0),
            rng.random_range(-8.0..8.0),
            rng.random_range(-8.0..8.0),
            rng.random_range(-8.0..8.0),
        );
        let dir = Vec2::from_angle(rng.random_range(-std::f32::consts::PI..std::f32::consts::PI));
        let t = ray_segment(dir, &s);
        // Independent check: where does the segment's line cross the ray's line?
        let e = s.b - s.a;
        let u = s.a.perp_dot(dir) / dir.perp_dot(e);
        if t.is_finite() {
            hits += 1;
            let p = dir * t;
            let along = (p - s.a).dot(e) / e.length_squared();
            assert!(
                (-1e-4..=1.0 + 1e-4).contains(&along),
                "{s:?} {dir}: {along}"
            );
            assert!(
                (p - (s.a + e * along)).length() < 1e-3,
                "{s:?} {dir}: off the segment"
            );
        } else {
            // A miss: the lines cross outside the segment or behind the robot.
            let q = s.a + e * u;
            assert!(
                !(0.001..=0.999).contains(&u) || q.dot(dir) < 1e-3,
                "{s:?} {dir} missed"
            );
        }
    }
    assert!(hits > 300, "only {hits} hits");
}

// ----------------------------------------------------------- occlusion

/// A grid of 0.2 m cells, 60 × 60, the robot at the centre.
fn grid() -> GridSpec {
    GridSpec {
        width: 60,
        height: 60,
        resolution: 0.2,
        robot_row: 30,
        robot_col: 30,
    }
}

fn circle(x: f32, y: f32, r: f32) -> Object {
    Object::new(1, Shape::Circle, Vec2::new(x, y), Vec2::ZERO, r)
}

/// Scan (no noise, no quirks) and truth of `objects` among `structure`.
fn scene(structure: &Structure, objects: &[Object]) -> (Scanner, Vec<f32>, Vec<u8>) {
    let g = grid();
    let config = ScannerConfig {
        range_max: Some(20.0),
        ..ScannerConfig::field_of_view(720, std::f32::consts::TAU)
    };
    let scanner = Scanner::new(&config, &g).unwrap();
    let mut base = vec![0.0f32; 720];
    scanner.structure_ranges_into(structure, &mut base).unwrap();
    let mut ranges = vec![0.0f32; 720];
    scanner.cast_onto_into(&base, objects, &mut ranges).unwrap();
    let mut static_cells = vec![0u8; g.cells()];
    rasterise_structure(&g, structure, &mut static_cells);
    let mut cells = vec![0u8; g.cells()];
    rasterise_onto(&g, &static_cells, objects, &mut cells).unwrap();
    (scanner, ranges, cells)
}

fn beam_towards(p: Vec2) -> usize {
    // 720 beams from -π at 0.5°.
    let bearing = p.y.atan2(p.x);
    ((bearing + std::f32::consts::PI) / 0.5f32.to_radians()).round() as usize % 720
}

#[test]
fn walls_hide_movers_and_movers_hide_walls() {
    let wall = seg(3.0, -2.0, 3.0, 2.0);
    let structure = Structure::from_parts(&[wall], &[]);
    let g = grid();
    // Behind the wall: in truth, not in the scan (the beam stops at the wall).
    let behind = circle(4.0, 0.0, 0.3);
    let (_, ranges, cells) = scene(&structure, &[behind]);
    let (row, col) = g.cell_from_robot(behind.centre).unwrap();
    assert_eq!(
        cells[g.index(row, col)],
        1,
        "hidden mover missing from truth"
    );
    let i = beam_towards(behind.centre);
    assert!((ranges[i] - 3.0).abs() < 1e-4, "beam {i} saw {}", ranges[i]);
    // No beam ends behind the wall (the mover is entirely behind it).
    for (i, &r) in ranges.iter().enumerate() {
        let bearing = -std::f32::consts::PI + i as f32 * 0.5f32.to_radians();
        let x = r * bearing.cos();
        assert!(
            !(r.is_finite() && x > 3.001),
            "beam {i} ended at x = {x}, past the wall"
        );
    }
    // In front of the wall: the mover wins.
    let front = circle(2.0, 0.0, 0.3);
    let (_, ranges, _) = scene(&structure, &[front]);
    assert!((ranges[beam_towards(front.centre)] - 1.7).abs() < 1e-4);
    // A box hides what is behind it too, and beams miss past its sides.
    let block = Block {
        centre: Vec2::new(0.0, 3.0),
        half: Vec2::new(0.5, 0.25),
        angle: 0.0,
    };
    let structure = Structure::from_parts(&[], &[block]);
    let hidden = circle(0.0, 4.5, 0.3);
    let (_, ranges, cells) = scene(&structure, &[hidden]);
    assert!((ranges[beam_towards(Vec2::Y)] - 2.75).abs() < 1e-4);
    let (row, col) = g.cell_from_robot(hidden.centre).unwrap();
    assert_eq!(cells[g.index(row, col)], 1);
    assert_eq!(ranges[beam_towards(-Vec2::Y)], f32::INFINITY);
}

#[test]
fn structure_truth_is_the_cells_near_a_wall_and_box_interiors() {
    let g = grid();
    let occupied = |structure: &Structure| {
        let mut cells = vec![0u8; g.cells()];
        rasterise_structure(&g, structure, &mut cells);
        let mut v = Vec::new();
        for row in 0..g.height {
            for col in 0..g.width {
                if cells[g.index(row, col)] == 1 {
                    v.push((row, col));
                }
            }
        }
        v
    };
    // A wall along x = 1.0 (through the centres of row 25) from y = -0.1
    // to 0.1: the centres of columns 29..=31 are within h = 0.1414 m of it
    // (column 29's at 0.1 m from the end y = 0.1), rows 24 and 26 at 0.2 m.
    let on_centre = Structure::from_parts(&[seg(1.0, -0.1, 1.0, 0.1)], &[]);
    assert_eq!(occupied(&on_centre), vec![(25, 29), (25, 30), (25, 31)]);
    // Along a cell border (x = 1.1), 0.1 m from both rows' centres.
    let on_border = Structure::from_parts(&[seg(1.1, -0.05, 1.1, 0.05)], &[]);
    assert_eq!(occupied(&on_border), vec![(24, 30), (25, 30)]);
    // A box of half side 0.25 m on a cell centre: the 3 × 3 centres inside
    // it; the next ring is 0.15 m > h from its sides.
    let block = Block {
        centre: g.robot_from_cell(10, 10),
        half: Vec2::splat(0.25),
        angle: 0.0,
    };
    let cells = occupied(&Structure::from_parts(&[], &[block]));
    assert_eq!(cells.len(), 9, "{cells:?}");
    assert!(cells.contains(&(10, 10)) && cells.contains(&(9, 9)) && cells.contains(&(11, 11)));
    // Entirely off the grid: nothing, no panic.
    assert!(occupied(&Structure::from_parts(&[seg(50.0, 0.0, 60.0, 1.0)], &[])).is_empty());
}

/// Every cell a noise-free scan of a people-indoor episode's structure
/// marks occupied is occupied in truth: the scan and the truth rule agree
/// on structure. (No people: a beam ends on a person's outline, whose cell
/// the centre-inside rule may leave free; the paper's tests bound that.)
#[test]
fn scanned_structure_is_in_truth() {
    use common::grid::Observation;
    use common::scan::ScanDecoder;
    let config = SimConfig {
        scanner: ScannerConfig {
            dropout: 0.0,
            error_rate: 0.0,
            ..ScannerConfig::legtracker()
        },
        min_objects: 0,
        max_objects: 0,
        ..SimConfig::people_indoor(PEOPLE_INDOOR_GRID)
    };
    let g = config.grid;
    let mut occupied = 0;
    let mut missed = 0;
    for seed in 0..40 {
        let mut sim = Simulator::new(config.clone(), seed).unwrap();
        let decoder = ScanDecoder::new(&g, sim.scan_geometry()).unwrap();
        let mut obs = Observation::empty(&g);
        let mut ranges = vec![0.0f32; 768];
        let mut cells = vec![0u8; g.cells()];
        for _ in 0..5 {
            sim.scan_into(&mut ranges).unwrap();
            sim.truth_into(&mut cells).unwrap();
            decoder.decode(&ranges, &mut obs).unwrap();
            for ((row, col), &v) in obs.occupied().indexed_iter() {
                if v == 1.0 {
                    occupied += 1;
                    missed += usize::from(cells[g.index(row, col)] == 0);
                }
            }
            sim.step();
        }
    }
    // The decoder measures along the nearest beam, up to half a beam
    // spacing off the cell's bearing; allow a sliver of cells from that.
    assert!(occupied > 10_000, "only {occupied} occupied cells");
    assert!(
        missed * 200 < occupied,
        "{missed} of {occupied} scanned cells not in truth"
    );
}

// -------------------------------------------------------------- quirks

/// A closed square room 4 m a side around the robot: every beam hits a wall.
fn closed_room() -> Structure {
    Structure::from_parts(
        &[
            seg(-2.0, -2.0, 2.0, -2.0),
            seg(2.0, -2.0, 2.0, 2.0),
            seg(2.0, 2.0, -2.0, 2.0),
            seg(-2.0, 2.0, -2.0, -2.0),
        ],
        &[],
    )
}

#[test]
fn quirks_give_real_devices_values_at_their_rates() {
    let g = grid();
    for (dropout, error_rate, no_return) in [
        (0.05f32, 0.001f32, NoReturn::Zero),
        (0.2, 0.05, NoReturn::Infinity),
    ] {
        let config = ScannerConfig {
            dropout,
            error_rate,
            no_return,
            ..ScannerConfig::legtracker()
        };
        let scanner = Scanner::new(&config, &g).unwrap();
        let mut base = vec![0.0f32; 768];
        scanner
            .structure_ranges_into(&closed_room(), &mut base)
            .unwrap();
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let mut ranges = vec![0.0f32; 768];
        let (mut none, mut errors, mut hits) = (0usize, 0usize, 0usize);
        let scans = 2000;
        for _ in 0..scans {
            scanner.cast_onto_into(&base, &[], &mut ranges).unwrap();
            scanner.add_quirks(&mut rng, &mut ranges);
            for &r in &ranges {
                let no = match no_return {
                    NoReturn::Zero => r == 0.0,
                    NoReturn::Infinity => r == f32::INFINITY,
                };
                if no {
                    none += 1;
                } else if r.is_nan() {
                    errors += 1;
                } else {
                    assert!((2.0..=2.0 * 2f32.sqrt() + 1e-4).contains(&r), "{r}");
                    hits += 1;
                }
            }
        }
        let n = (scans * 768) as f64;
        let check = |what, count: usize, p: f64| {
            let f = count as f64 / n;
            let tol = 6.0 * (p * (1.0 - p) / n).sqrt();
            assert!((f - p).abs() <= tol, "{what}: {f} vs {p}");
        };
        // Errors are drawn after dropouts, so a beam is NaN with p_err and
        // no-return with p_drop·(1 − p_err).
        let (pd, pe) = (f64::from(dropout), f64::from(error_rate));
        check("no return", none, pd * (1.0 - pe));
        check("errors", errors, pe);
        assert_eq!(none + errors + hits, scans * 768);
    }
    // With the "0 = no return" convention, nothing within range and too
    // close both read 0, never ±inf.
    let config = ScannerConfig {
        dropout: 0.0,
        error_rate: 0.0,
        ..ScannerConfig::legtracker()
    };
    let scanner = Scanner::new(&config, &g).unwrap();
    let mut ranges = vec![0.0f32; 768];
    let around_the_scanner = circle(0.0, 0.01, 0.02);
    for objects in [&[][..], &[around_the_scanner][..]] {
        scanner.cast_into(objects, &mut ranges).unwrap();
        let raw = ranges[0];
        assert!(ranges.iter().all(|&r| r == raw && r.is_infinite()));
        scanner.add_quirks(&mut Pcg64Mcg::seed_from_u64(2), &mut ranges);
        assert!(ranges.iter().all(|&r| r == 0.0), "{raw} became {ranges:?}");
    }
    // The legtracker layout: 768 beams from -135°, the last at +134.6°.
    let geometry = scanner.geometry();
    assert_eq!(geometry.beam_count, 768);
    let last = geometry.angle_min + 767.0 * geometry.angle_increment;
    assert!(
        (last.to_degrees() - 134.6).abs() < 1e-3,
        "{}",
        last.to_degrees()
    );
    assert_eq!((geometry.range_min, geometry.range_max), (0.03, 11.0));
}

// ------------------------------------------------------ no allocation

#[test]
fn stepping_scanning_and_resetting_do_not_allocate() {
    for config in [
        SimConfig::default(),
        SimConfig::people_indoor(PEOPLE_INDOOR_GRID),
    ] {
        let mut sim = Simulator::new(config.clone(), 1).unwrap();
        let mut ranges = vec![0.0f32; MAX_BEAMS];
        let mut cells = vec![0u8; config.grid.cells()];
        let mut states = [ObjectState {
            id: 0,
            shape: 0,
            centre: [0.0; 2],
            velocity: [0.0; 2],
            size: 0.0,
        }; MAX_OBJECTS];
        // The counter works: building a simulator allocates.
        let (counted, _) = test_support::allocations_during(|| Simulator::new(config.clone(), 2));
        assert!(counted > 0);
        let (allocations, listed) = test_support::allocations_during(|| {
            let mut listed = 0;
            for episode in 0..5 {
                sim.reset(100 + episode);
                for _ in 0..200 {
                    sim.step();
                    sim.scan_into(&mut ranges).unwrap();
                    sim.truth_into(&mut cells).unwrap();
                    listed += sim.object_states_into(&mut states);
                }
            }
            listed
        });
        assert_eq!(allocations, 0, "{:?}", config.motion);
        assert!(listed > 1000);
    }
}
