//! The simulator's contract: objects never collide with each other or the
//! robot, the count stays in bounds with real turnover, motion is constant,
//! runs are reproducible, the scanner returns analytic ranges and the truth
//! raster follows the centre-inside rule.

use std::collections::{HashMap, HashSet};

use common::geometry::GridSpec;
use common::msg::{MAX_BEAMS, MAX_OBJECTS, ObjectState};
use common::scan::ScanError;
use glam::Vec2;
use simulator::{
    BufferTooSmall, Object, Scanner, ScannerConfig, ScannerConfigError, Shape, ShapeMode,
    SimConfig, SimConfigError, Simulator,
};

const SEEDS: [u64; 4] = [0, 1, 42, 0xdead_beef];
const STEPS: usize = 3000;

fn config(shape: ShapeMode) -> SimConfig {
    SimConfig {
        shape,
        ..SimConfig::default()
    }
}

fn all_modes() -> [ShapeMode; 3] {
    [ShapeMode::Circle, ShapeMode::Square, ShapeMode::Mixed]
}

// ---------------------------------------------------------------- world

#[test]
fn objects_never_overlap_each_other_or_the_robot() {
    for mode in all_modes() {
        let cfg = config(mode);
        let res = cfg.grid.resolution;
        for seed in SEEDS {
            let mut sim = Simulator::new(cfg.clone(), seed).unwrap();
            for _ in 0..STEPS {
                let objects = sim.objects();
                for (i, a) in objects.iter().enumerate() {
                    let to_robot = a.centre.length();
                    assert!(
                        to_robot > a.bounding_radius() + cfg.robot_radius_cells * res,
                        "seed {seed} step {}: object {} is {to_robot} m from the robot",
                        sim.step_index(),
                        a.id
                    );
                    for b in &objects[i + 1..] {
                        let gap = (a.centre - b.centre).length();
                        assert!(
                            gap > a.bounding_radius() + b.bounding_radius(),
                            "seed {seed} step {}: objects {} and {} overlap ({gap} m)",
                            sim.step_index(),
                            a.id,
                            b.id
                        );
                    }
                }
                sim.step();
            }
        }
    }
}

/// The exact shapes never overlap either: no cell centre of a fine raster
/// lies inside two objects. (Implied by the bounding test, checked
/// independently of it.)
#[test]
fn no_point_is_inside_two_objects() {
    let grid = GridSpec {
        width: 128,
        height: 128,
        resolution: 0.4,
        robot_row: 115,
        robot_col: 64,
    };
    let cfg = SimConfig {
        grid,
        shape: ShapeMode::Mixed,
        radius_cells: (2.5, 5.0),
        speed_cells: (0.75, 3.75),
        departure_margin_cells: 10.0,
        robot_radius_cells: 2.5,
        ..SimConfig::default()
    };
    let mut sim = Simulator::new(cfg, 7).unwrap();
    for _ in 0..300 {
        for row in 0..grid.height {
            for col in 0..grid.width {
                let p = grid.robot_from_cell(row, col);
                let inside = sim.objects().iter().filter(|o| o.contains(p)).count();
                assert!(
                    inside <= 1,
                    "step {}: {p} inside {inside} objects",
                    sim.step_index()
                );
            }
        }
        sim.step();
    }
}

#[test]
fn count_stays_in_bounds_with_arrivals_and_departures() {
    for mode in all_modes() {
        for seed in SEEDS {
            let cfg = config(mode);
            let mut sim = Simulator::new(cfg.clone(), seed).unwrap();
            let mut seen: HashSet<u32> = HashSet::new();
            let mut departures = 0usize;
            let mut previous: Vec<u32> = Vec::new();
            let mut counts = vec![0usize; cfg.max_objects + 1];
            for _ in 0..STEPS {
                let n = sim.objects().len();
                assert!(
                    (cfg.min_objects..=cfg.max_objects).contains(&n),
                    "seed {seed} step {}: {n} objects",
                    sim.step_index()
                );
                counts[n] += 1;
                let ids: Vec<u32> = sim.objects().iter().map(|o| o.id).collect();
                departures += previous.iter().filter(|id| !ids.contains(id)).count();
                for id in &ids {
                    seen.insert(*id);
                }
                previous = ids;
                sim.step();
            }
            let arrivals = seen.len();
            assert!(
                arrivals > 100,
                "seed {seed}: only {arrivals} objects in {STEPS} steps"
            );
            assert!(
                departures > 100,
                "seed {seed}: only {departures} departures"
            );
            // The count really varies: at least 4 different values occur.
            let distinct = counts.iter().filter(|&&c| c > 0).count();
            assert!(distinct >= 4, "seed {seed}: count histogram {counts:?}");
        }
    }
}

#[test]
fn episodes_start_with_objects_inside_the_grid() {
    let cfg = SimConfig::default();
    let mut cells = vec![0u8; cfg.grid.cells()];
    for seed in 0..50 {
        let sim = Simulator::new(cfg.clone(), seed).unwrap();
        assert!(sim.objects().len() >= cfg.min_objects);
        sim.truth_into(&mut cells).unwrap();
        assert!(cells.contains(&1), "seed {seed}: empty first frame");
    }
}

/// The grid's outer border in the robot frame: (lo, hi) corners.
fn grid_rect(grid: &GridSpec) -> (Vec2, Vec2) {
    let res = grid.resolution;
    let hi = Vec2::new(
        (grid.robot_row as f32 + 0.5) * res,
        (grid.robot_col as f32 + 0.5) * res,
    );
    (
        hi - Vec2::new(grid.height as f32, grid.width as f32) * res,
        hi,
    )
}

/// Distance from `p` to the rectangle (0 inside).
fn distance_to_rect(p: Vec2, (lo, hi): (Vec2, Vec2)) -> f32 {
    (lo - p).max(p - hi).max(Vec2::ZERO).length()
}

#[test]
fn motion_is_constant_and_objects_arrive_and_leave_outside_the_grid() {
    for mode in all_modes() {
        let cfg = config(mode);
        let rect = grid_rect(&cfg.grid);
        for seed in SEEDS {
            let mut sim = Simulator::new(cfg.clone(), seed).unwrap();
            // id -> (first step, first centre, velocity, last object seen)
            let mut tracks: HashMap<u32, (u64, Vec2, Vec2, Object)> = HashMap::new();
            let mut gone: Vec<u32> = Vec::new();
            for _ in 0..STEPS {
                let step = sim.step_index();
                for o in sim.objects() {
                    assert!(!gone.contains(&o.id), "id {} came back", o.id);
                    let entry = tracks.entry(o.id).or_insert_with(|| {
                        if step > 0 {
                            // Arrivals touch the grid from outside at most.
                            let outside = distance_to_rect(o.centre, rect);
                            assert!(
                                outside >= o.bounding_radius() - 1e-4,
                                "seed {seed}: object {} arrived {outside} m from the grid",
                                o.id
                            );
                        }
                        (step, o.centre, o.velocity, *o)
                    });
                    assert_eq!(o.velocity, entry.2, "object {} changed velocity", o.id);
                    let expected = entry.1 + entry.2 * (step - entry.0) as f32;
                    assert!((o.centre - expected).length() < 1e-3);
                    entry.3 = *o;
                }
                let alive: Vec<u32> = sim.objects().iter().map(|o| o.id).collect();
                for (id, (_, _, _, last)) in &tracks {
                    if !alive.contains(id) && !gone.contains(id) {
                        // Its last position was still inside the departure
                        // region but the object was already off the grid or
                        // nearly so; its next one is past the margin.
                        let next = last.centre + last.velocity;
                        let margin = cfg.departure_margin_cells * cfg.grid.resolution;
                        assert!(distance_to_rect(next, rect) > margin - 1e-3);
                        assert!(distance_to_rect(next, rect) > last.bounding_radius());
                        gone.push(*id);
                    }
                }
                sim.step();
            }
            assert!(gone.len() > 50);
        }
    }
}

// ---------------------------------------------------------- determinism

/// Runs `steps` steps and returns every scan and truth raster.
fn record(cfg: &SimConfig, seed: u64, steps: usize) -> (Vec<u32>, Vec<u8>) {
    let mut sim = Simulator::new(cfg.clone(), seed).unwrap();
    let beams = sim.scan_geometry().beam_count;
    let cells = cfg.grid.cells();
    let mut scan = vec![0.0f32; beams];
    let mut truth = vec![0u8; cells];
    let mut scans = Vec::with_capacity(steps * beams);
    let mut truths = Vec::with_capacity(steps * cells);
    for _ in 0..steps {
        sim.scan_into(&mut scan).unwrap();
        sim.truth_into(&mut truth).unwrap();
        scans.extend(scan.iter().map(|r| r.to_bits()));
        truths.extend_from_slice(&truth);
        sim.step();
    }
    (scans, truths)
}

fn noisy_mixed() -> SimConfig {
    SimConfig {
        shape: ShapeMode::Mixed,
        scanner: ScannerConfig {
            noise: 0.01,
            ..ScannerConfig::default()
        },
        ..SimConfig::default()
    }
}

#[test]
fn same_seed_is_bit_identical_and_different_seeds_differ() {
    let cfg = noisy_mixed();
    let a = record(&cfg, 1234, 400);
    let b = record(&cfg, 1234, 400);
    assert!(a == b, "same seed, different output");
    let c = record(&cfg, 1235, 400);
    assert!(a.0 != c.0 && a.1 != c.1, "different seeds, same output");
}

#[test]
fn reset_replays_the_episode_of_its_seed() {
    let cfg = noisy_mixed();
    let mut sim = Simulator::new(cfg.clone(), 99).unwrap();
    for _ in 0..123 {
        sim.step();
    }
    sim.reset(5);
    assert_eq!(sim.step_index(), 0);
    let fresh = Simulator::new(cfg.clone(), 5).unwrap();
    assert_eq!(sim.objects(), fresh.objects());
    let mut scan = vec![0.0f32; 720];
    let mut replay = Vec::new();
    for _ in 0..200 {
        sim.scan_into(&mut scan).unwrap();
        replay.extend(scan.iter().map(|r| r.to_bits()));
        sim.step();
    }
    assert_eq!(replay, record(&cfg, 5, 200).0);
}

#[test]
fn world_does_not_depend_on_scanning() {
    let cfg = noisy_mixed();
    let mut scanned = Simulator::new(cfg.clone(), 3).unwrap();
    let mut unscanned = Simulator::new(cfg, 3).unwrap();
    let mut scan = vec![0.0f32; 720];
    for k in 0..1000 {
        if k % 3 != 0 {
            scanned.scan_into(&mut scan).unwrap();
        }
        assert_eq!(scanned.objects(), unscanned.objects());
        scanned.step();
        unscanned.step();
    }
}

// -------------------------------------------------------------- scanner

fn one_beam(bearing: f32) -> ScannerConfig {
    ScannerConfig {
        beam_count: 1,
        angle_min: bearing,
        angle_increment: 0.01,
        range_min: 0.05,
        range_max: Some(100.0),
        ..ScannerConfig::default()
    }
}

fn cast(config: &ScannerConfig, objects: &[Object]) -> Vec<f32> {
    let scanner = Scanner::new(config, &GridSpec::default()).unwrap();
    let mut ranges = vec![0.0; config.beam_count];
    scanner.cast_into(objects, &mut ranges).unwrap();
    ranges
}

fn circle(centre: Vec2, radius: f32) -> Object {
    Object::new(0, Shape::Circle, centre, Vec2::ZERO, radius)
}

fn square(centre: Vec2, half: f32) -> Object {
    Object::new(0, Shape::Square, centre, Vec2::ZERO, half)
}

#[test]
fn beam_towards_a_circle_returns_the_analytic_distance() {
    for k in 0..64 {
        let bearing = -3.1 + 0.097 * k as f32;
        let d = 3.0 + 0.5 * k as f32;
        let r = 1.0 + (k % 5) as f32 * 0.25;
        let centre = Vec2::from_angle(bearing) * d;
        let got = cast(&one_beam(bearing), &[circle(centre, r)])[0];
        assert!(
            (got - (d - r)).abs() < 1e-4,
            "bearing {bearing}: {got} vs {}",
            d - r
        );
        // Off-centre: the beam at offset angle a hits at d·cos a − √(r² − d²·sin² a).
        let a = 0.5 * (r / d).asin();
        let got = cast(&one_beam(bearing + a), &[circle(centre, r)])[0];
        let want = d * a.cos() - (r * r - d * d * a.sin().powi(2)).sqrt();
        assert!((got - want).abs() < 1e-3, "{got} vs {want}");
        // Just past the tangent: no return.
        let miss = (r / d).asin() + 1e-3;
        let got = cast(&one_beam(bearing + miss), &[circle(centre, r)])[0];
        assert_eq!(got, f32::INFINITY);
    }
}

#[test]
fn beam_towards_a_square_returns_the_analytic_distance() {
    let s = square(Vec2::new(10.0, 2.0), 1.0);
    // Along +x, inside the y slab [1, 3]? No: y = 0 misses.
    assert_eq!(cast(&one_beam(0.0), &[s])[0], f32::INFINITY);
    // Through (9, 2) on the near face x = 9.
    let b = 2.0f32.atan2(9.0);
    assert!((cast(&one_beam(b), &[s])[0] - 85f32.sqrt()).abs() < 1e-4);
    // Through (9, 1.2) on the near face.
    let b = 1.2f32.atan2(9.0);
    assert!((cast(&one_beam(b), &[s])[0] - (81.0f32 + 1.44).sqrt()).abs() < 1e-4);
    // Steep enough to enter through the side face y = 1: the point (10.5, 1).
    let sq = square(Vec2::new(11.0, 2.0), 1.0);
    let b = 1.0f32.atan2(10.5);
    assert!((cast(&one_beam(b), &[sq])[0] - (10.5f32 * 10.5 + 1.0).sqrt()).abs() < 1e-4);
    // Straight behind and to the right.
    let behind = square(Vec2::new(-6.0, -6.0), 1.0);
    let b = (-1.0f32).atan2(-1.0);
    let want = 5.0 * 2f32.sqrt(); // the corner (-5, -5)
    assert!((cast(&one_beam(b), &[behind])[0] - want).abs() < 1e-3);
    // Along the axes.
    let left = square(Vec2::new(0.0, 7.0), 1.5);
    assert!((cast(&one_beam(std::f32::consts::FRAC_PI_2), &[left])[0] - 5.5).abs() < 1e-4);
}

#[test]
fn nearest_object_wins_and_nothing_means_no_return() {
    let near = circle(Vec2::new(5.0, 0.0), 1.0);
    let far = square(Vec2::new(12.0, 0.0), 2.0);
    assert!((cast(&one_beam(0.0), &[far, near])[0] - 4.0).abs() < 1e-5);
    let all = cast(&ScannerConfig::default(), &[]);
    assert_eq!(all.len(), 720);
    assert!(all.iter().all(|&r| r == f32::INFINITY));
    // Beyond range_max is no return too; closer than range_min is "too close".
    let short = ScannerConfig {
        range_max: Some(3.0),
        ..one_beam(0.0)
    };
    assert_eq!(cast(&short, &[near])[0], f32::INFINITY);
    let touching = circle(Vec2::new(1.02, 0.0), 1.0);
    assert_eq!(cast(&one_beam(0.0), &[touching])[0], f32::NEG_INFINITY);
}

/// An independent reference: intersect each beam with every object, circles
/// by the quadratic, squares by their four edges. Also says whether the beam
/// grazes an object (nearly tangent to a circle, or through a square's
/// corner), where f32 rounding may legitimately turn a hit into a miss.
fn reference_ranges(
    config: &ScannerConfig,
    objects: &[Object],
    range_max: f32,
) -> Vec<(f32, bool)> {
    (0..config.beam_count)
        .map(|i| {
            let th = config.angle_min as f64 + i as f64 * config.angle_increment as f64;
            let d = glam::DVec2::new(th.cos(), th.sin());
            let mut best = f64::INFINITY;
            let mut grazing = false;
            for o in objects {
                let c = o.centre.as_dvec2();
                let s = o.size as f64;
                match o.shape {
                    Shape::Circle => {
                        // |t d - c|² = s²  →  t² - 2 t (d·c) + |c|² - s² = 0
                        let b = d.dot(c);
                        let disc = b * b - (c.length_squared() - s * s);
                        grazing |= b > 0.0 && disc.abs() < 0.01;
                        if disc >= 0.0 && b - disc.sqrt() >= 0.0 {
                            best = best.min(b - disc.sqrt());
                        }
                    }
                    Shape::Square => {
                        for (axis, face) in [(0, c.x - s), (0, c.x + s), (1, c.y - s), (1, c.y + s)]
                        {
                            let dc = if axis == 0 { d.x } else { d.y };
                            if dc.abs() < 1e-12 {
                                continue;
                            }
                            let t = face / dc;
                            let p = d * t;
                            let other = if axis == 0 {
                                (p.y - c.y).abs()
                            } else {
                                (p.x - c.x).abs()
                            };
                            grazing |= t > 0.0 && (other - s).abs() < 1e-3;
                            if t >= 0.0 && other <= s {
                                best = best.min(t);
                            }
                        }
                    }
                }
            }
            let range = if best > range_max as f64 {
                f32::INFINITY
            } else {
                best as f32
            };
            (range, grazing)
        })
        .collect()
}

#[test]
fn scans_match_an_independent_reference_over_a_long_run() {
    let fans = [
        ScannerConfig::default(),
        ScannerConfig::field_of_view(271, 270f32.to_radians()),
        ScannerConfig {
            angle_min: 3.0,
            angle_increment: -0.004,
            beam_count: MAX_BEAMS,
            ..ScannerConfig::default()
        },
        ScannerConfig::field_of_view(7, 0.3),
    ];
    for fan in fans {
        let cfg = SimConfig {
            shape: ShapeMode::Mixed,
            scanner: fan,
            ..SimConfig::default()
        };
        let mut sim = Simulator::new(cfg.clone(), 11).unwrap();
        let range_max = sim.scan_geometry().range_max;
        let mut scan = vec![0.0f32; fan.beam_count];
        let (mut compared, mut hits, mut grazing) = (0usize, 0usize, 0usize);
        for _ in 0..300 {
            sim.scan_into(&mut scan).unwrap();
            let want = reference_ranges(&fan, sim.objects(), range_max);
            for (i, (g, (w, graze))) in scan.iter().zip(&want).enumerate() {
                if *graze {
                    grazing += 1;
                    continue;
                }
                let ok = g == w || (g - w).abs() < 1e-3;
                assert!(
                    ok,
                    "step {} beam {i}: {g} vs reference {w}",
                    sim.step_index()
                );
                compared += 1;
                hits += w.is_finite() as usize;
            }
            sim.step();
        }
        assert!(grazing * 100 < compared, "{grazing} grazing of {compared}");
        assert!(hits * 20 > compared, "only {hits} hits of {compared} beams");
    }
}

#[test]
fn reversed_fan_gives_reversed_ranges() {
    let step = 0.5f32.to_radians();
    let forward = ScannerConfig::default();
    let backward = ScannerConfig {
        angle_min: std::f32::consts::PI - step,
        angle_increment: -step,
        ..forward
    };
    let objects = [
        circle(Vec2::new(8.0, 3.0), 1.5),
        square(Vec2::new(-4.0, -9.0), 1.2),
        circle(Vec2::new(-20.0, 0.0), 2.0), // straddles the ±π seam
    ];
    let a = cast(&forward, &objects);
    let mut b = cast(&backward, &objects);
    b.reverse();
    for (x, y) in a.iter().zip(&b) {
        assert!(x == y || (x - y).abs() < 1e-3, "{x} vs {y}");
    }
    assert!(a.iter().filter(|r| r.is_finite()).count() > 50);
}

#[test]
fn noise_fraction_matches_the_configured_probability() {
    for (noise, scans) in [(0.01f32, 2000usize), (0.3, 200), (1.0, 10), (1e-30, 10)] {
        let cfg = SimConfig {
            min_objects: 0,
            max_objects: 0,
            scanner: ScannerConfig {
                noise,
                ..ScannerConfig::default()
            },
            ..SimConfig::default()
        };
        let mut sim = Simulator::new(cfg, 8).unwrap();
        let g = *sim.scan_geometry();
        let mut scan = vec![0.0f32; g.beam_count];
        let mut noisy = 0usize;
        let mut per_beam = vec![0usize; g.beam_count];
        for _ in 0..scans {
            sim.scan_into(&mut scan).unwrap();
            for (i, &r) in scan.iter().enumerate() {
                if r.is_finite() {
                    assert!((g.range_min..=g.range_max).contains(&r));
                    noisy += 1;
                    per_beam[i] += 1;
                }
            }
            sim.step();
        }
        let n = (scans * g.beam_count) as f64;
        let p = noise as f64;
        let fraction = noisy as f64 / n;
        // Six standard errors (1.44 M beams at 1%: 5e-4).
        let tolerance = 6.0 * (p * (1.0 - p) / n).sqrt() + 1e-12;
        assert!(
            (fraction - p).abs() <= tolerance,
            "noise {noise}: fraction {fraction}"
        );
        if noise == 0.3 {
            // Spread over the scan, not bunched: every beam is hit sometimes.
            assert!(per_beam.iter().all(|&c| c > 20), "{per_beam:?}");
        }
    }
}

#[test]
fn scan_buffers_are_checked_and_only_the_prefix_written() {
    let mut sim = Simulator::new(SimConfig::default(), 0).unwrap();
    let mut short = vec![0.0f32; 719];
    assert_eq!(
        sim.scan_into(&mut short),
        Err(BufferTooSmall {
            needed: 720,
            got: 719
        })
    );
    let mut long = vec![-7.0f32; MAX_BEAMS];
    sim.scan_into(&mut long).unwrap();
    assert!(long[720..].iter().all(|&r| r == -7.0));
    let mut cells = vec![9u8; 100];
    assert!(sim.truth_into(&mut cells).is_err());
    let mut states = [ObjectState {
        id: 0,
        shape: 0,
        centre: [0.0; 2],
        velocity: [0.0; 2],
        size: 0.0,
    }; MAX_OBJECTS];
    let n = sim.object_states_into(&mut states);
    assert_eq!(n, sim.objects().len());
    for (s, o) in states.iter().zip(sim.objects()) {
        assert_eq!(*s, o.state());
    }
}

// ---------------------------------------------------------------- truth

fn raster(grid: &GridSpec, objects: &[Object]) -> Vec<u8> {
    let mut cells = vec![7u8; grid.cells()];
    simulator::truth::rasterise_into(grid, objects, &mut cells).unwrap();
    cells
}

fn occupied(grid: &GridSpec, cells: &[u8]) -> Vec<(usize, usize)> {
    let mut v = Vec::new();
    for row in 0..grid.height {
        for col in 0..grid.width {
            if cells[grid.index(row, col)] == 1 {
                v.push((row, col));
            }
        }
    }
    v
}

#[test]
fn truth_follows_the_centre_inside_rule_on_hand_cases() {
    let g = GridSpec::default();
    let at = |row, col| g.robot_from_cell(row, col);
    // Radius exactly 1 on a cell centre: the 4 neighbours sit on the
    // boundary, which counts as outside.
    assert_eq!(
        occupied(&g, &raster(&g, &[circle(at(10, 10), 1.0)])),
        vec![(10, 10)]
    );
    // A little more: the plus shape.
    assert_eq!(
        occupied(&g, &raster(&g, &[circle(at(10, 10), 1.01)])),
        vec![(9, 10), (10, 9), (10, 10), (10, 11), (11, 10)]
    );
    // Past √2: the 3×3 block.
    assert_eq!(
        occupied(&g, &raster(&g, &[circle(at(10, 10), 1.5)])).len(),
        9
    );
    // A square of half side 1 on a cell centre: only that cell; 1.5: 3×3.
    assert_eq!(
        occupied(&g, &raster(&g, &[square(at(3, 4), 1.0)])),
        vec![(3, 4)]
    );
    assert_eq!(occupied(&g, &raster(&g, &[square(at(3, 4), 1.5)])).len(), 9);
    // A square centred on a cell corner with half side 1: the 2×2 block.
    let corner = at(20, 20) + Vec2::new(0.5, 0.5);
    assert_eq!(
        occupied(&g, &raster(&g, &[square(corner, 1.0)])),
        vec![(19, 19), (19, 20), (20, 19), (20, 20)]
    );
    // Partly off the grid (top-left corner): clipped, no panic.
    assert_eq!(
        occupied(
            &g,
            &raster(&g, &[square(at(0, 0) + Vec2::new(1.0, 1.0), 1.2)])
        ),
        vec![(0, 0)]
    );
    // Entirely off the grid.
    assert!(occupied(&g, &raster(&g, &[circle(Vec2::new(100.0, 0.0), 2.0)])).is_empty());
}

#[test]
fn truth_matches_brute_force_on_a_fine_grid() {
    let grid = GridSpec {
        width: 37,
        height: 23,
        resolution: 0.3,
        robot_row: 20,
        robot_col: 11,
    };
    let cfg = SimConfig {
        grid,
        shape: ShapeMode::Mixed,
        ..SimConfig::default()
    };
    let mut sim = Simulator::new(cfg, 21).unwrap();
    let mut cells = vec![0u8; grid.cells()];
    for _ in 0..500 {
        sim.truth_into(&mut cells).unwrap();
        for row in 0..grid.height {
            for col in 0..grid.width {
                let p = grid.robot_from_cell(row, col);
                let want = sim.objects().iter().any(|o| o.contains(p)) as u8;
                assert_eq!(cells[grid.index(row, col)], want);
            }
        }
        sim.step();
    }
}

// ------------------------------------------------------------ validation

#[test]
fn invalid_configs_are_rejected_with_their_reason() {
    let ok = SimConfig::default();
    ok.validate().unwrap();
    type Expect = fn(&SimConfigError) -> bool;
    let cases: Vec<(SimConfig, Expect)> = vec![
        (
            SimConfig {
                min_objects: 5,
                max_objects: 4,
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::ObjectCounts { min: 5, max: 4 }),
        ),
        (
            SimConfig {
                max_objects: MAX_OBJECTS + 1,
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::TooManyObjects(_)),
        ),
        (
            SimConfig {
                radius_cells: (2.0, 1.0),
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::Radius(..)),
        ),
        (
            SimConfig {
                radius_cells: (0.0, 1.0),
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::Radius(..)),
        ),
        (
            SimConfig {
                speed_cells: (0.0, 1.0),
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::Speed(..)),
        ),
        (
            SimConfig {
                speed_cells: (f32::NAN, 1.0),
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::Speed(..)),
        ),
        (
            SimConfig {
                arrival_probability: 1.5,
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::ArrivalProbability(_)),
        ),
        (
            SimConfig {
                shape: ShapeMode::Square,
                departure_margin_cells: 2.5,
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::DepartureMargin { .. }),
        ),
        (
            SimConfig {
                robot_radius_cells: -1.0,
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::RobotRadius(_)),
        ),
        (
            SimConfig {
                clearance_cells: f32::INFINITY,
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::Clearance(_)),
        ),
        (
            SimConfig {
                spawn_attempts: 0,
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::SpawnAttempts),
        ),
        (
            SimConfig {
                grid: GridSpec {
                    resolution: -1.0,
                    ..GridSpec::default()
                },
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::Grid(_)),
        ),
        (
            SimConfig {
                scanner: ScannerConfig {
                    noise: 1.01,
                    ..ScannerConfig::default()
                },
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::Scanner(ScannerConfigError::Noise(_))),
        ),
        (
            SimConfig {
                scanner: ScannerConfig {
                    noise: f32::NAN,
                    ..ScannerConfig::default()
                },
                ..ok.clone()
            },
            |e| matches!(e, SimConfigError::Scanner(ScannerConfigError::Noise(_))),
        ),
        (
            SimConfig {
                scanner: ScannerConfig {
                    beam_count: MAX_BEAMS + 1,
                    ..ScannerConfig::default()
                },
                ..ok.clone()
            },
            |e| {
                matches!(
                    e,
                    SimConfigError::Scanner(ScannerConfigError::Geometry(ScanError::BeamCount(_)))
                )
            },
        ),
        (
            SimConfig {
                scanner: ScannerConfig {
                    beam_count: 0,
                    ..ScannerConfig::default()
                },
                ..ok.clone()
            },
            |e| {
                matches!(
                    e,
                    SimConfigError::Scanner(ScannerConfigError::Geometry(ScanError::BeamCount(0)))
                )
            },
        ),
        (
            SimConfig {
                scanner: ScannerConfig {
                    angle_increment: 0.0,
                    ..ScannerConfig::default()
                },
                ..ok.clone()
            },
            |e| {
                matches!(
                    e,
                    SimConfigError::Scanner(ScannerConfigError::Geometry(
                        ScanError::AngleIncrement(_)
                    ))
                )
            },
        ),
        (
            SimConfig {
                scanner: ScannerConfig {
                    angle_min: f32::NAN,
                    ..ScannerConfig::default()
                },
                ..ok.clone()
            },
            |e| {
                matches!(
                    e,
                    SimConfigError::Scanner(ScannerConfigError::Geometry(ScanError::AngleMin(_)))
                )
            },
        ),
        (
            SimConfig {
                scanner: ScannerConfig {
                    range_min: 5.0,
                    range_max: Some(4.0),
                    ..ScannerConfig::default()
                },
                ..ok.clone()
            },
            |e| {
                matches!(
                    e,
                    SimConfigError::Scanner(ScannerConfigError::Geometry(
                        ScanError::RangeLimits { .. }
                    ))
                )
            },
        ),
    ];
    for (cfg, is_expected) in cases {
        let err = Simulator::new(cfg.clone(), 0).unwrap_err();
        assert!(is_expected(&err), "{cfg:?} gave {err:?}");
        // Compared as text: NaN payloads are not equal to themselves.
        assert_eq!(cfg.validate().unwrap_err().to_string(), err.to_string());
        let message = err.to_string();
        assert!(
            message.starts_with("Unable to") && message.contains(" since "),
            "{message}"
        );
    }
}

#[test]
fn an_empty_world_is_allowed() {
    let cfg = SimConfig {
        min_objects: 0,
        max_objects: 0,
        ..SimConfig::default()
    };
    let mut sim = Simulator::new(cfg, 0).unwrap();
    for _ in 0..100 {
        assert!(sim.objects().is_empty());
        sim.step();
    }
}

// ------------------------------------------------ agreement with decoding

/// Distance from `p` to the outline of `o`.
fn distance_to_outline(o: &Object, p: Vec2) -> f32 {
    let d = p - o.centre;
    match o.shape {
        Shape::Circle => (d.length() - o.size).abs(),
        Shape::Square => {
            let q = d.abs() - Vec2::splat(o.size);
            if q.x > 0.0 || q.y > 0.0 {
                q.max(Vec2::ZERO).length()
            } else {
                -q.max_element()
            }
        }
    }
}

/// The simulator and the decoder agree on frames and bearings: every cell
/// the decoder marks occupied from a noise-free simulated scan lies on an
/// object's outline, within the decoder's tolerance (half a cell diagonal
/// radially, half a beam spacing laterally).
#[test]
fn decoded_scans_put_occupied_cells_on_object_outlines() {
    use common::grid::Observation;
    use common::scan::ScanDecoder;
    for shape in all_modes() {
        let cfg = config(shape);
        let mut sim = Simulator::new(cfg.clone(), 77).unwrap();
        let decoder = ScanDecoder::new(&cfg.grid, sim.scan_geometry()).unwrap();
        let mut obs = Observation::empty(&cfg.grid);
        let mut ranges = vec![0.0f32; 720];
        let mut occupied_cells = 0;
        for _ in 0..300 {
            sim.scan_into(&mut ranges).unwrap();
            decoder.decode(&ranges, &mut obs).unwrap();
            for ((row, col), &v) in obs.occupied().indexed_iter() {
                if v == 0.0 {
                    continue;
                }
                occupied_cells += 1;
                let p = cfg.grid.robot_from_cell(row, col);
                let nearest = sim
                    .objects()
                    .iter()
                    .map(|o| distance_to_outline(o, p))
                    .fold(f32::INFINITY, f32::min);
                assert!(
                    nearest <= 0.75 * cfg.grid.resolution,
                    "{shape:?} step {}: occupied cell ({row}, {col}) is {nearest} m from every outline",
                    sim.step_index()
                );
            }
            sim.step();
        }
        assert!(
            occupied_cells > 3000,
            "{shape:?}: only {occupied_cells} occupied cells"
        );
    }
}
