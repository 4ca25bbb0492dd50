//! The moving-robot mode (`--robot-motion drive`): the pose follows the
//! profile and is reproducible from the seed, the robot never enters a
//! wall, a box or a person and keeps structure and people in view, scans
//! and truth are in the current sensor frame, the published pose is the
//! true one unless noise or drift is asked for, the robot standing still is
//! bit-identical to before the mode existed, and bad flags give one-line
//! errors naming the flag. In the paper's world: no object ever comes near
//! the driving robot or another object, objects move in straight lines in
//! the odometry frame and arrive and leave out of sight, counts stay within
//! bounds, and the robot gets about.

use clap::Parser;
use common::geometry::GridSpec;
use common::msg::{MAX_BEAMS, ScanMsg, ScanPose};
use glam::{DAffine2, Vec2};
use simulator::cli::{WorldArgs, WorldError, config_flag};
use simulator::structure::point_segment_distance;
use simulator::{
    DriveConfig, Motion, PEOPLE_INDOOR_GRID, PeopleConfig, RobotMotion, RobotPose, ScannerConfig,
    ShapeMode, SimConfig, Simulator,
};

test_support::count_allocations!();

/// FNV-1a, 64 bits: a stable hash that needs no dependency.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn f32(&mut self, x: f32) {
        self.bytes(&x.to_bits().to_le_bytes());
    }
}

fn zeroed_scan() -> Box<ScanMsg> {
    // SAFETY: all-zero bytes are a valid ScanMsg (integers and floats only).
    unsafe { Box::new_zeroed().assume_init() }
}

/// Hash of `steps` steps of each seed (the second half after a `reset`):
/// every scan message's ranges and pose, truth raster and object state.
fn hash(config: &SimConfig, seeds: &[u64], steps: usize) -> u64 {
    let mut h = Fnv::new();
    let mut msg = zeroed_scan();
    let mut cells = vec![0u8; config.grid.cells()];
    let mut sim = Simulator::new(config.clone(), seeds[0]).unwrap();
    for &seed in seeds {
        sim.reset(seed);
        for _ in 0..steps {
            sim.scan_into_msg(&mut msg);
            sim.truth_into(&mut cells).unwrap();
            msg.ranges().iter().for_each(|&r| h.f32(r));
            h.bytes(&msg.pose.valid.to_le_bytes());
            h.bytes(&cells);
            for o in sim.objects() {
                let s = o.state();
                h.bytes(&s.id.to_le_bytes());
                s.centre.iter().chain(&s.velocity).for_each(|&x| h.f32(x));
                h.f32(s.size);
            }
            sim.step();
        }
    }
    h.0
}

const SEEDS: [u64; 4] = [0, 3, 77, 1_000_000_001];

/// The stationary people-indoor worlds, hashed by this file's `hash` at the
/// commit before the moving robot existed (effe2c1): standing still must
/// stay exactly what it was.
#[test]
fn a_robot_standing_still_is_bit_identical_to_before_the_moving_robot() {
    let cases = [
        (
            "people-indoor",
            SimConfig::people_indoor(PEOPLE_INDOOR_GRID),
            0xcf35_fb93_74ee_5a58,
        ),
        (
            "people-indoor, paper scanner, noise",
            SimConfig {
                scanner: ScannerConfig {
                    noise: 0.01,
                    ..ScannerConfig::default()
                },
                ..SimConfig::people_indoor(PEOPLE_INDOOR_GRID)
            },
            0xa534_6ae7_1972_620b,
        ),
    ];
    for (name, config, want) in cases {
        assert_eq!(config.robot, RobotMotion::Off);
        let got = hash(&config, &SEEDS, 400);
        assert_eq!(got, want, "{name}: {got:#018x}");
    }
    assert_eq!(SimConfig::default().robot, RobotMotion::Off);
}

#[test]
fn a_robot_standing_still_publishes_no_pose() {
    let mut sim = Simulator::new(SimConfig::people_indoor(PEOPLE_INDOOR_GRID), 5).unwrap();
    let mut msg = zeroed_scan();
    for _ in 0..20 {
        sim.step();
        sim.scan_into_msg(&mut msg);
        assert_eq!(msg.pose, ScanPose::NONE);
        assert_eq!(sim.odometry_pose(), None);
        assert_eq!(sim.true_pose(), RobotPose::default());
    }
}

fn people(config: &SimConfig) -> PeopleConfig {
    match &config.motion {
        Motion::People(p) => **p,
        Motion::Crossing => panic!("not a people world"),
    }
}

fn driving(drive: DriveConfig) -> SimConfig {
    SimConfig {
        robot: RobotMotion::Drive(drive),
        ..SimConfig::people_indoor(PEOPLE_INDOOR_GRID)
    }
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// The motion from `a` to `b` in `a`'s frame: (forward, left, turn).
fn increment(a: RobotPose, b: RobotPose) -> (f64, f64, f64) {
    let d = a.odom_from_robot().inverse() * b.odom_from_robot();
    (d.translation.x, d.translation.y, wrap(b.yaw - a.yaw))
}

/// True poses of `steps` steps of `seed`.
fn trajectory(config: &SimConfig, seed: u64, steps: usize) -> Vec<RobotPose> {
    let mut sim = Simulator::new(config.clone(), seed).unwrap();
    (0..steps)
        .map(|_| {
            sim.step();
            sim.true_pose()
        })
        .collect()
}

#[test]
fn the_pose_follows_the_profile_and_is_reproducible_from_the_seed() {
    let dt = 1.0 / f64::from(PeopleConfig::default().scan_hz);
    for (speed, rate) in [(1.0f32, 1.0f32), (0.4, 2.0)] {
        let config = driving(DriveConfig {
            max_speed_mps: speed,
            max_turn_rate: rate,
            ..DriveConfig::default()
        });
        let (mut straight, mut in_place, mut arcs, mut stopped) = (0, 0, 0, 0);
        let mut travelled = 0.0;
        for seed in 0..10 {
            let poses = trajectory(&config, seed, 600);
            assert_eq!(poses, trajectory(&config, seed, 600), "seed {seed}");
            assert_ne!(poses, trajectory(&config, seed + 100, 600));
            let mut last = RobotPose::default();
            for &pose in &poses {
                let (forward, left, turn) = increment(last, pose);
                let distance = forward.hypot(left);
                travelled += distance;
                // Never faster than the top speed and turn rate, never
                // backwards, and along the arc of the turn (the chord
                // leaves at half the turn).
                assert!(
                    distance <= f64::from(speed) * dt * (1.0 + 1e-6),
                    "{distance}"
                );
                assert!(turn.abs() <= f64::from(rate) * dt * (1.0 + 1e-6), "{turn}");
                assert!(forward >= -1e-9, "{forward}");
                assert!((left - forward * (turn / 2.0).tan()).abs() < 1e-6, "{left}");
                match (distance > 1e-9, turn != 0.0) {
                    (true, false) => straight += 1,
                    (false, true) => in_place += 1,
                    (true, true) => arcs += 1,
                    (false, false) => stopped += 1,
                }
                last = pose;
            }
        }
        // Every manoeuvre of the profile happens, and the robot gets about.
        let total = 6000;
        for (what, n) in [
            ("straight", straight),
            ("turning in place", in_place),
            ("on an arc", arcs),
            ("stopped", stopped),
        ] {
            assert!(n > total / 50, "{what}: {n} of {total} steps");
        }
        let mean_speed = travelled / (total as f64 * dt);
        assert!(
            mean_speed > 0.2 * f64::from(speed),
            "{mean_speed} m/s at a top speed of {speed}"
        );
    }
}

#[test]
fn the_robot_never_enters_structure_or_people_and_keeps_them_in_view() {
    let drive = DriveConfig::default();
    let moving = driving(drive);
    let p = people(&moving);
    let grid = PEOPLE_INDOOR_GRID;
    let steps = 600;
    let mut structure_seen = 0usize;
    let mut people_in_view = [0usize; 2];
    let mut kinds = std::collections::HashSet::new();
    for seed in 0..40u64 {
        for (k, config) in [SimConfig::people_indoor(grid), moving.clone()]
            .iter()
            .enumerate()
        {
            let mut sim = Simulator::new(config.clone(), seed).unwrap();
            let mut cells = vec![0u8; grid.cells()];
            for _ in 0..steps {
                sim.step();
                people_in_view[k] += sim
                    .objects()
                    .iter()
                    .filter(|o| grid.cell_from_robot(o.centre).is_some())
                    .count();
                if k == 0 {
                    continue;
                }
                let structure = sim.structure().unwrap();
                kinds.insert(format!("{:?}", structure.kind()));
                clearances(&sim, &p, seed);
                let pose = sim.true_pose();
                let from_start = pose.x.hypot(pose.y) as f32;
                assert!(from_start < drive.arena_radius_m + 1e-3, "{pose:?}");
                // Structure in view: its raster (no people: truth minus
                // the people's cells) is not empty.
                sim.truth_into(&mut cells).unwrap();
                let structure_cells = cells
                    .iter()
                    .enumerate()
                    .filter(|&(i, &c)| {
                        let at = grid.robot_from_cell(i / grid.width, i % grid.width);
                        c == 1 && !sim.objects().iter().any(|o| o.contains(at))
                    })
                    .count();
                structure_seen += usize::from(structure_cells > 0);
            }
        }
    }
    assert_eq!(kinds.len(), 3, "{kinds:?}");
    let total = 40 * steps;
    assert!(
        structure_seen as f64 > 0.98 * total as f64,
        "structure in view at {structure_seen} of {total} steps"
    );
    // People stay around the driving robot about as much as around one
    // standing still.
    let [still, driven] = people_in_view.map(|n| n as f64 / total as f64);
    assert!(
        driven > 0.7 * still,
        "{driven} people in view driving, {still} standing"
    );
}

/// Asserts that the robot's disc is clear of the structure and of every
/// person at the current step, and returns how close each came: the
/// distance to the nearest wall or box side, and the gap to the nearest
/// person's disc, metres.
fn clearances(sim: &Simulator, p: &PeopleConfig, seed: u64) -> (f32, f32) {
    // In the sensor frame the robot is the origin.
    let structure = sim.structure().unwrap();
    let mut wall = f32::INFINITY;
    for s in structure.edges() {
        let d = point_segment_distance(Vec2::ZERO, s);
        assert!(d > p.robot_radius_m, "seed {seed}: {d} m from {s:?}");
        wall = wall.min(d);
    }
    assert!(!structure.blocks().iter().any(|b| b.contains(Vec2::ZERO)));
    let mut person = f32::INFINITY;
    for o in sim.objects() {
        let gap = o.centre.length() - o.size;
        assert!(gap > p.robot_radius_m, "seed {seed}: a person {gap} m away");
        person = person.min(gap);
    }
    (wall, person)
}

#[test]
fn a_fast_robot_never_enters_anything_either_though_it_comes_close() {
    let config = driving(DriveConfig {
        max_speed_mps: 2.5,
        max_turn_rate: 3.0,
        ..DriveConfig::default()
    });
    let p = people(&config);
    let (mut wall, mut person) = (f32::INFINITY, f32::INFINITY);
    for seed in 0..30 {
        let mut sim = Simulator::new(config.clone(), 500 + seed).unwrap();
        for _ in 0..600 {
            sim.step();
            let (w, g) = clearances(&sim, &p, seed);
            (wall, person) = (wall.min(w), person.min(g));
        }
    }
    // It did drive up to walls and people, so the avoidance was needed.
    let reach = p.robot_radius_m + p.clearance_m;
    assert!(wall < reach + 0.3, "nearest wall {wall} m");
    assert!(person < reach + 0.3, "nearest person {person} m");
}

/// A world without people and a scanner without noise or quirks: truth and
/// scans are the structure only.
fn empty_driving(seed: u64) -> Simulator {
    let config = SimConfig {
        min_objects: 0,
        max_objects: 0,
        scanner: ScannerConfig {
            dropout: 0.0,
            error_rate: 0.0,
            ..ScannerConfig::legtracker()
        },
        ..driving(DriveConfig::default())
    };
    Simulator::new(config, seed).unwrap()
}

/// Of the occupied cells of `from` whose centres `moved` maps onto the
/// grid, the fraction landing on or beside an occupied cell of `to`.
fn agreement(grid: &GridSpec, from: &[u8], to: &[u8], moved: DAffine2) -> f64 {
    let (mut mapped, mut agree) = (0usize, 0usize);
    for row in 0..grid.height {
        for col in 0..grid.width {
            if from[grid.index(row, col)] == 0 {
                continue;
            }
            let p = moved.transform_point2(grid.robot_from_cell(row, col).as_dvec2());
            let Some((r, c)) = grid.cell_from_robot(p.as_vec2()) else {
                continue;
            };
            if r == 0 || c == 0 || r + 1 == grid.height || c + 1 == grid.width {
                continue;
            }
            mapped += 1;
            let near =
                (r - 1..=r + 1).any(|rr| (c - 1..=c + 1).any(|cc| to[grid.index(rr, cc)] == 1));
            agree += usize::from(near);
        }
    }
    assert!(mapped > 50, "{mapped} cells to compare");
    agree as f64 / mapped as f64
}

#[test]
fn scans_and_truth_are_in_the_current_sensor_frame() {
    let grid = PEOPLE_INDOOR_GRID;
    let (mut checked, mut beams_checked) = (0, 0);
    for seed in 0..12 {
        let mut sim = empty_driving(seed);
        let mut before = vec![0u8; grid.cells()];
        let mut after = vec![0u8; grid.cells()];
        let mut ranges = vec![0f32; MAX_BEAMS];
        let g = *sim.scan_geometry();
        let mut pose_before = sim.true_pose();
        sim.truth_into(&mut before).unwrap();
        for _ in 0..400 {
            sim.step();
            let pose = sim.true_pose();
            let motion = pose_before.odom_from_robot().inverse() * pose.odom_from_robot();
            let (forward, left, turn) = increment(pose_before, pose);
            // Compare frames a good way apart (≥ 1 m or ≥ 30°), where a
            // raster that did not move with the robot would disagree.
            if forward.hypot(left) < 1.0 && turn.abs() < 0.5 {
                continue;
            }
            sim.truth_into(&mut after).unwrap();
            // A world point at p in the earlier frame is at motion⁻¹·p now.
            let moved = agreement(&grid, &before, &after, motion.inverse());
            let unmoved = agreement(&grid, &before, &after, DAffine2::IDENTITY);
            assert!(
                moved > 0.97,
                "seed {seed}: {moved} moved, {unmoved} unmoved"
            );
            assert!(
                unmoved < moved - 0.1,
                "seed {seed}: {moved} moved, {unmoved} unmoved"
            );
            // The scan, cast from the current pose, ends on today's truth.
            sim.scan_into(&mut ranges).unwrap();
            let (mut ends, mut on_truth) = (0, 0);
            for (i, &r) in ranges[..g.beam_count].iter().enumerate() {
                let bearing = g.angle_min + i as f32 * g.angle_increment;
                let Some((row, col)) = grid.cell_from_robot(Vec2::from_angle(bearing) * r) else {
                    continue;
                };
                if r <= 0.0 || !r.is_finite() || row == 0 || col == 0 {
                    continue;
                }
                if row + 1 == grid.height || col + 1 == grid.width {
                    continue;
                }
                ends += 1;
                on_truth += usize::from(
                    (row - 1..=row + 1)
                        .any(|rr| (col - 1..=col + 1).any(|cc| after[grid.index(rr, cc)] == 1)),
                );
            }
            if ends > 0 {
                assert!(on_truth as f64 > 0.99 * ends as f64, "{on_truth} of {ends}");
                beams_checked += ends;
            }
            checked += 1;
            std::mem::swap(&mut before, &mut after);
            pose_before = pose;
        }
    }
    assert!(
        checked > 50 && beams_checked > 10_000,
        "{checked} {beams_checked}"
    );
}

#[test]
fn the_published_pose_is_the_true_one_unless_noise_or_drift_is_asked_for() {
    let dt = 1.0 / f64::from(PeopleConfig::default().scan_hz);
    let run = |drive: DriveConfig| {
        let mut sim = Simulator::new(driving(drive), 9).unwrap();
        let mut msg = zeroed_scan();
        let mut cells = vec![0u8; PEOPLE_INDOOR_GRID.cells()];
        let mut out = Vec::new();
        for _ in 0..500 {
            sim.step();
            sim.scan_into_msg(&mut msg);
            sim.truth_into(&mut cells).unwrap();
            let published = sim.odometry_pose().unwrap();
            assert_eq!(msg.pose, published.scan_pose());
            out.push((
                sim.true_pose(),
                published,
                msg.ranges().iter().map(|r| r.to_bits()).collect::<Vec<_>>(),
                cells.clone(),
            ));
        }
        out
    };
    let exact = run(DriveConfig::default());
    for (truth, published, ..) in &exact {
        assert_eq!(truth, published);
    }
    let noisy = run(DriveConfig {
        odometry_noise: 0.05,
        ..DriveConfig::default()
    });
    let drifting = run(DriveConfig {
        odometry_drift: 0.02,
        ..DriveConfig::default()
    });
    for other in [&noisy, &drifting] {
        // The odometry's errors change the published pose only: the robot
        // drives, scans and sees exactly as without them.
        for (a, b) in exact.iter().zip(other) {
            assert_eq!((&a.0, &a.2, &a.3), (&b.0, &b.2, &b.3));
        }
        let (truth, published, ..) = other.last().unwrap();
        let error = (truth.x - published.x).hypot(truth.y - published.y);
        assert!(error > 0.01, "{error} m");
    }
    // Noise: the per-step increments differ by about the configured
    // fraction.
    let mut ratios = Vec::new();
    for w in noisy.windows(2) {
        let (t, _, _) = increment(w[0].0, w[1].0);
        let (m, _, _) = increment(w[0].1, w[1].1);
        if t > 0.5 * dt {
            ratios.push(m / t - 1.0);
        }
    }
    let sd = (ratios.iter().map(|r| r * r).sum::<f64>() / ratios.len() as f64).sqrt();
    assert!(
        (0.03..0.07).contains(&sd),
        "{sd} over {} steps",
        ratios.len()
    );
    // Drift alone bends the heading by exactly drift × distance travelled.
    let mut travelled = 0.0;
    let mut last = RobotPose::default();
    for (truth, published, ..) in &drifting {
        let (forward, left, turn) = increment(last, *truth);
        // Along the arc: the chord is 2r·sin(θ/2) of an arc of r·θ.
        let half = turn / 2.0;
        let arc = if half == 0.0 { 1.0 } else { half / half.sin() };
        travelled += forward.hypot(left) * arc;
        last = *truth;
        let bend = wrap(published.yaw - truth.yaw).abs();
        let want = 0.02 * travelled;
        if want < 3.0 {
            assert!(
                (bend - want).abs() < 1e-6 * (1.0 + want),
                "{bend} vs {want}"
            );
        }
    }
    assert!(travelled > 5.0, "{travelled} m");
}

#[test]
fn driving_allocates_nothing_after_construction() {
    let noisy = |d: DriveConfig| DriveConfig {
        odometry_noise: 0.02,
        odometry_drift: 0.01,
        ..d
    };
    for config in [
        driving(noisy(DriveConfig::default())),
        paper_driving(ShapeMode::Mixed, noisy(DriveConfig::paper(1.0))),
    ] {
        let mut sim = Simulator::new(config.clone(), 2).unwrap();
        let mut msg = zeroed_scan();
        let mut cells = vec![0u8; config.grid.cells()];
        let (allocations, ()) = test_support::allocations_during(|| {
            for seed in 0..3 {
                sim.reset(seed);
                for _ in 0..200 {
                    sim.step();
                    sim.scan_into_msg(&mut msg);
                    sim.truth_into(&mut cells).unwrap();
                }
            }
        });
        assert_eq!(allocations, 0);
    }
}

// ------------------------------------------------------ the paper's world

fn paper_driving(shape: ShapeMode, drive: DriveConfig) -> SimConfig {
    SimConfig {
        shape,
        robot: RobotMotion::Drive(drive),
        ..SimConfig::default()
    }
}

/// Distance from `p` to the rectangle `grid` covers (0 inside).
fn outside_grid(grid: &GridSpec, p: Vec2) -> f32 {
    let res = grid.resolution;
    let hi = Vec2::new(
        (grid.robot_row as f32 + 0.5) * res,
        (grid.robot_col as f32 + 0.5) * res,
    );
    let lo = hi - Vec2::new(grid.height as f32 * res, grid.width as f32 * res);
    (lo - p).max(p - hi).max(Vec2::ZERO).length()
}

/// An object's straight line in the odometry frame: where and when it was
/// first seen, its velocity, and where it was last seen.
struct Track {
    first_step: u64,
    origin: Vec2,
    velocity: Vec2,
    last: Vec2,
}

#[test]
fn the_papers_objects_never_come_near_the_driving_robot_or_each_other() {
    let mut closest = f32::INFINITY;
    let mut departures = 0usize;
    for (shape, drive) in [
        (ShapeMode::Circle, DriveConfig::paper(1.0)),
        (ShapeMode::Mixed, DriveConfig::paper(1.0)),
        // A fast robot, to put the look-ahead to work.
        (
            ShapeMode::Circle,
            DriveConfig {
                max_speed_mps: 12.0,
                max_turn_rate: 2.0,
                ..DriveConfig::paper(1.0)
            },
        ),
    ] {
        let config = paper_driving(shape, drive);
        let grid = config.grid;
        let res = grid.resolution;
        let margin = config.departure_margin_cells * res;
        for seed in 0..24u64 {
            let mut sim = Simulator::new(config.clone(), seed).unwrap();
            let mut tracks = std::collections::HashMap::<u32, Track>::new();
            let mut cells = vec![0u8; grid.cells()];
            for _ in 0..600 {
                let step = sim.step_index();
                let n = sim.objects().len();
                assert!(
                    (config.min_objects..=config.max_objects).contains(&n),
                    "seed {seed} step {step}: {n} objects"
                );
                let odom = sim.true_pose().odom_from_robot();
                let to_odom = |p: Vec2| odom.transform_point2(p.as_dvec2()).as_vec2();
                let objects = sim.objects();
                for (i, a) in objects.iter().enumerate() {
                    // In the sensor frame the robot is the origin.
                    let gap = a.centre.length() - a.bounding_radius();
                    assert!(
                        gap > (config.robot_radius_cells + config.clearance_cells) * res - 1e-3,
                        "seed {seed} step {step}: object {} is {gap} m from the robot",
                        a.id
                    );
                    closest = closest.min(gap);
                    for b in &objects[i + 1..] {
                        let gap = (a.centre - b.centre).length();
                        assert!(
                            gap > a.bounding_radius() + b.bounding_radius(),
                            "seed {seed} step {step}: objects {} and {} overlap",
                            a.id,
                            b.id
                        );
                    }
                    // A straight line at a constant velocity in the odometry
                    // frame, arriving out of sight.
                    let at = to_odom(a.centre);
                    let velocity = odom.transform_vector2(a.velocity.as_dvec2()).as_vec2();
                    let track = tracks.entry(a.id).or_insert_with(|| {
                        if step > 0 {
                            let out = outside_grid(&grid, a.centre);
                            assert!(
                                out >= a.bounding_radius() - 1e-3,
                                "seed {seed}: object {} arrived {out} m from the grid",
                                a.id
                            );
                        }
                        Track {
                            first_step: step,
                            origin: at,
                            velocity,
                            last: at,
                        }
                    });
                    let expected = track.origin + track.velocity * (step - track.first_step) as f32;
                    assert!(
                        (at - expected).length() < 2e-3
                            && (velocity - track.velocity).length() < 1e-4,
                        "seed {seed} step {step}: object {} is at {at}, its line at {expected}",
                        a.id
                    );
                    track.last = at;
                }
                // The truth is the objects where they are now.
                sim.truth_into(&mut cells).unwrap();
                for (i, &c) in cells.iter().enumerate() {
                    let p = grid.robot_from_cell(i / grid.width, i % grid.width);
                    let inside = sim.objects().iter().any(|o| o.contains(p));
                    assert_eq!(c == 1, inside, "seed {seed} step {step}: cell {i}");
                }
                sim.step();
                // Whoever left was past the margin around the robot's new
                // pose, its whole shape out of sight.
                let robot = sim.true_pose().odom_from_robot().inverse();
                let alive: Vec<u32> = sim.objects().iter().map(|o| o.id).collect();
                tracks.retain(|id, track| {
                    if alive.contains(id) {
                        return true;
                    }
                    let next = track.last + track.velocity;
                    let seen = robot.transform_point2(next.as_dvec2()).as_vec2();
                    assert!(
                        outside_grid(&grid, seen) > margin - 1e-2,
                        "seed {seed}: object {id} left {} m from the grid",
                        outside_grid(&grid, seen)
                    );
                    departures += 1;
                    false
                });
            }
        }
    }
    assert!(departures > 3 * 24 * 20, "{departures} departures");
    // The objects did pass close by (the robot's path mattered).
    assert!(closest < 3.0, "closest approach {closest} m");
}

#[test]
fn the_robot_gets_about_the_papers_world_reproducibly() {
    let drive = DriveConfig::paper(1.0);
    let config = paper_driving(ShapeMode::Circle, drive);
    let dt = 1.0 / f64::from(simulator::robot::PAPER_STEP_HZ);
    let (mut travelled, mut turned, mut far) = (0.0, 0.0, 0.0f64);
    let seeds = 10;
    let steps = 600;
    for seed in 0..seeds {
        let poses = trajectory(&config, seed, steps);
        assert_eq!(poses, trajectory(&config, seed, steps), "seed {seed}");
        assert_ne!(poses, trajectory(&config, seed + 100, steps));
        let mut last = RobotPose::default();
        for &pose in &poses {
            let (forward, left, turn) = increment(last, pose);
            let distance = forward.hypot(left);
            // At most 0.5 cells and 5.7° per step.
            assert!(
                distance <= f64::from(drive.max_speed_mps) * dt + 1e-6,
                "{distance}"
            );
            assert!(
                turn.abs() <= f64::from(drive.max_turn_rate) * dt + 1e-6,
                "{turn}"
            );
            travelled += distance;
            turned += turn.abs();
            far = far.max(pose.x.hypot(pose.y));
            last = pose;
        }
    }
    let per_episode = travelled / seeds as f64;
    assert!(per_episode > 60.0, "{per_episode} cells per episode");
    let turns = turned / seeds as f64 / std::f64::consts::TAU;
    assert!(turns > 1.0, "{turns} full turns per episode");
    assert!(
        far > 20.0 && far < f64::from(drive.arena_radius_m) + 1.0,
        "{far}"
    );
    // The whole episode replays from the seed, after a reset too.
    let seeds = [0, 3, 77, 1_000_000_001];
    let a = hash(&config, &seeds, 300);
    assert_eq!(a, hash(&config, &seeds, 300));
    assert_ne!(a, hash(&config, &[1, 4, 78, 1_000_000_002], 300));
    // Every scan carries the pose the simulator reports.
    let mut sim = Simulator::new(config, 5).unwrap();
    let mut msg = zeroed_scan();
    for _ in 0..50 {
        sim.step();
        sim.scan_into_msg(&mut msg);
        assert_eq!(msg.pose, sim.odometry_pose().unwrap().scan_pose());
        assert_eq!(sim.true_pose(), sim.odometry_pose().unwrap());
    }
}

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    world: WorldArgs,
}

fn world(args: &[&str]) -> WorldArgs {
    Cli::try_parse_from(std::iter::once("sim").chain(args.iter().copied()))
        .unwrap()
        .world
}

const INDOOR: [&str; 2] = ["--world", "people-indoor"];

#[test]
fn the_flags_set_the_drive_and_its_recipe() {
    let w = world(
        &[
            &INDOOR[..],
            &[
                "--robot-motion",
                "drive",
                "--robot-speed",
                "0.8",
                "--robot-turn-rate",
                "1.5",
                "--odometry-noise",
                "0.02",
                "--odometry-drift",
                "0.01",
            ],
        ]
        .concat(),
    );
    let config = w
        .validated_config(PEOPLE_INDOOR_GRID, ScannerConfig::default())
        .unwrap();
    assert_eq!(
        config.robot,
        RobotMotion::Drive(DriveConfig {
            max_speed_mps: 0.8,
            max_turn_rate: 1.5,
            odometry_noise: 0.02,
            odometry_drift: 0.01,
            ..DriveConfig::default()
        })
    );
    let recipe: Vec<_> = w
        .recipe()
        .into_iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    assert_eq!(
        recipe[recipe.len() - 5..],
        [
            "robot-motion=drive",
            "robot-speed=0.8",
            "robot-turn-rate=1.5",
            "odometry-noise=0.02",
            "odometry-drift=0.01"
        ]
    );
    // Off by default, and then absent from the recipe (old recipes resume).
    let still = world(&INDOOR);
    let config = still
        .validated_config(PEOPLE_INDOOR_GRID, ScannerConfig::default())
        .unwrap();
    assert_eq!(config, SimConfig::people_indoor(PEOPLE_INDOOR_GRID));
    assert!(still.recipe().iter().all(|(k, _)| !k.contains("robot")));
}

#[test]
fn bad_robot_flags_give_one_line_errors_naming_the_flag() {
    let drive = [&INDOOR[..], &["--robot-motion", "drive"]].concat();
    for (extra, flag) in [
        (&["--robot-speed", "0"][..], "--robot-speed"),
        (&["--robot-speed", "-1"][..], "--robot-speed"),
        (&["--robot-speed", "inf"][..], "--robot-speed"),
        (&["--robot-turn-rate", "NaN"][..], "--robot-turn-rate"),
        (&["--robot-turn-rate", "0"][..], "--robot-turn-rate"),
        (&["--odometry-noise", "-0.1"][..], "--odometry-noise"),
        (&["--odometry-drift", "-0.01"][..], "--odometry-drift"),
    ] {
        let args = [&drive[..], extra].concat();
        let e = world(&args)
            .validated_config(PEOPLE_INDOOR_GRID, ScannerConfig::default())
            .unwrap_err();
        let WorldError::Config(config) = &e else {
            panic!("{args:?}: {e:?}")
        };
        assert_eq!(config_flag(config, "--beams"), flag, "{args:?}");
        let message = e.to_string();
        assert!(
            message.starts_with("Unable to ") && message.contains(" since "),
            "{message}"
        );
        assert!(!message.contains('\n'), "{message}");
    }
    // Flags of a robot that does not drive.
    for (args, flag, setting) in [
        (
            &["--robot-speed", "1"][..],
            "--robot-speed",
            "--robot-motion off",
        ),
        (
            &[&INDOOR[..], &["--odometry-noise", "0.1"]].concat()[..],
            "--odometry-noise",
            "--robot-motion off",
        ),
    ] {
        let e = world(args)
            .validated_config(PEOPLE_INDOOR_GRID, ScannerConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with(&format!("Unable to use {flag} with {setting} since ")),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");
    }
    assert!(Cli::try_parse_from(["sim", "--robot-motion", "fly"]).is_err());
}

#[test]
fn the_papers_world_drives_on_its_own_defaults_scaled_to_its_cells() {
    for resolution in ["1", "0.5"] {
        let config = world(&["--robot-motion", "drive"])
            .validated_config(
                GridSpec {
                    resolution: resolution.parse().unwrap(),
                    ..GridSpec::default()
                },
                ScannerConfig::default(),
            )
            .unwrap();
        let res: f32 = resolution.parse().unwrap();
        assert_eq!(config.robot, RobotMotion::Drive(DriveConfig::paper(res)));
        assert_eq!(config.motion, Motion::Crossing);
    }
    let fast = world(&["--robot-motion", "drive", "--robot-speed", "2"])
        .validated_config(GridSpec::default(), ScannerConfig::default())
        .unwrap();
    let RobotMotion::Drive(d) = fast.robot else {
        panic!("{:?}", fast.robot)
    };
    assert_eq!(d.max_speed_mps, 2.0);
    assert_eq!(d.max_turn_rate, DriveConfig::paper(1.0).max_turn_rate);
}
