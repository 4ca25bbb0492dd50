//! The people-indoor world: structure drawn per episode and hiding what is
//! behind it, people never inside walls, boxes, the robot or each other,
//! walking at the configured speeds with stops and pairs, and every episode
//! reproducible from its seed.

use common::geometry::GridSpec;
use common::msg::MAX_BEAMS;
use glam::Vec2;
use simulator::structure::{SceneKind, point_segment_distance};
use simulator::{Motion, PEOPLE_INDOOR_GRID, PeopleConfig, SimConfig, Simulator};

fn people_indoor() -> SimConfig {
    SimConfig::people_indoor(PEOPLE_INDOOR_GRID)
}

fn people(config: &SimConfig) -> PeopleConfig {
    match &config.motion {
        Motion::People(p) => **p,
        Motion::Crossing => panic!("not a people world"),
    }
}

#[test]
fn people_never_enter_structure_the_robot_or_each_other() {
    let config = people_indoor();
    let p = people(&config);
    let mut kinds = [0usize; 3];
    let mut bodies = 0usize;
    for seed in 0..100u64 {
        let mut sim = Simulator::new(config.clone(), seed).unwrap();
        let structure = sim.structure().unwrap().clone();
        kinds[match structure.kind() {
            SceneKind::Room => 0,
            SceneKind::Corridor => 1,
            SceneKind::Open => 2,
        }] += 1;
        for _ in 0..500 {
            let objects = sim.objects();
            assert!(objects.len() <= config.max_objects);
            for (i, a) in objects.iter().enumerate() {
                bodies += 1;
                let at = format!("seed {seed} step {} person {}", sim.step_index(), a.id);
                assert!(
                    a.centre.length() > a.size + p.robot_radius_m,
                    "{at} touches the robot"
                );
                for s in structure.edges() {
                    let d = point_segment_distance(a.centre, s);
                    assert!(d > a.size, "{at} is {d} m from a wall of radius {}", a.size);
                }
                for b in structure.blocks() {
                    assert!(!b.contains(a.centre), "{at} is inside a box");
                }
                for o in &objects[i + 1..] {
                    let gap = (a.centre - o.centre).length();
                    assert!(
                        gap > a.size + o.size,
                        "{at} overlaps person {} ({gap} m)",
                        o.id
                    );
                }
            }
            sim.step();
        }
    }
    // Every scene kind occurs, and people were there to check.
    assert!(kinds.iter().all(|&k| k > 10), "scene kinds {kinds:?}");
    assert!(bodies > 100 * 500, "only {bodies} person-steps");
}

#[test]
fn people_walk_at_the_configured_speeds_stop_and_come_in_pairs() {
    let config = people_indoor();
    let p = people(&config);
    let (lo, hi): (f32, f32) = (p.speed_mps.0 / p.scan_hz, p.speed_mps.1 / p.scan_hz);
    let (mut moving, mut standing, mut turns) = (0usize, 0usize, 0usize);
    let mut pairs = 0usize;
    let mut short = 0usize;
    let mut ids = std::collections::HashSet::new();
    for seed in 0..20u64 {
        let mut sim = Simulator::new(config.clone(), seed).unwrap();
        let mut previous: Vec<(u32, Vec2)> = Vec::new();
        for _ in 0..600 {
            for o in sim.objects() {
                ids.insert((seed, o.id));
                let speed = o.velocity.length();
                assert!(speed <= hi + 1e-5, "{speed} m per step");
                if speed == 0.0 {
                    standing += 1;
                } else {
                    moving += 1;
                    if speed < lo - 1e-5 {
                        // Only the last, partial step of a leg is slower.
                        short += 1;
                    }
                    if let Some((_, v)) = previous.iter().find(|(id, _)| *id == o.id)
                        && *v != Vec2::ZERO
                        && v.angle_to(o.velocity).abs() > 0.3
                    {
                        turns += 1;
                    }
                }
                // Pairs: consecutive ids moving with the same velocity, side by side.
                if let Some(partner) = sim.objects().iter().find(|b| b.id == o.id + 1)
                    && partner.velocity == o.velocity
                    && (partner.centre - o.centre).length() < 1.2
                {
                    pairs += 1;
                }
            }
            previous = sim.objects().iter().map(|o| (o.id, o.velocity)).collect();
            sim.step();
        }
    }
    // Mostly walking, but stops happen; partial last steps are rare.
    assert!(
        moving > 2 * standing && standing > moving / 50,
        "moving {moving}, standing {standing}"
    );
    assert!(
        short < moving / 10,
        "{short} of {moving} steps below the slowest speed"
    );
    assert!(turns > 100, "only {turns} turns");
    assert!(pairs > 1000, "only {pairs} pair-steps");
    assert!(ids.len() > 200, "only {} people", ids.len());
}

#[test]
fn same_seed_same_scene_scans_and_truth() {
    let config = people_indoor();
    let run = |seed| {
        let mut sim = Simulator::new(config.clone(), seed).unwrap();
        let mut ranges = vec![0.0f32; MAX_BEAMS];
        let mut cells = vec![0u8; config.grid.cells()];
        let mut out = (Vec::new(), Vec::new());
        for _ in 0..200 {
            sim.scan_into(&mut ranges).unwrap();
            sim.truth_into(&mut cells).unwrap();
            out.0.extend(ranges.iter().map(|r| r.to_bits()));
            out.1.extend_from_slice(&cells);
            sim.step();
        }
        out
    };
    assert!(run(3) == run(3));
    assert!(run(3) != run(4));
    // reset replays too.
    let mut sim = Simulator::new(config.clone(), 9).unwrap();
    for _ in 0..50 {
        sim.step();
    }
    sim.reset(3);
    let fresh = Simulator::new(config.clone(), 3).unwrap();
    assert_eq!(sim.objects(), fresh.objects());
    assert_eq!(
        sim.structure().unwrap().edges(),
        fresh.structure().unwrap().edges()
    );
}

#[test]
fn the_world_does_not_depend_on_scanning() {
    let config = people_indoor();
    let mut scanned = Simulator::new(config.clone(), 12).unwrap();
    let mut unscanned = Simulator::new(config, 12).unwrap();
    let mut ranges = vec![0.0f32; MAX_BEAMS];
    for k in 0..500 {
        if k % 3 != 0 {
            scanned.scan_into(&mut ranges).unwrap();
        }
        assert_eq!(scanned.objects(), unscanned.objects());
        scanned.step();
        unscanned.step();
    }
}

#[test]
fn people_are_refused_on_coarse_cells() {
    let e = SimConfig::people_indoor(GridSpec::default())
        .validate()
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("Unable to simulate people") && e.contains(" since "),
        "{e}"
    );
    assert!(e.contains("0.2 m"), "{e}");
    let fine = GridSpec {
        resolution: 0.25,
        ..PEOPLE_INDOOR_GRID
    };
    assert!(SimConfig::people_indoor(fine).validate().is_err());
    people_indoor().validate().unwrap();
}
