//! Ego-motion compensation through the filter's public step: a whole-cell
//! move shifts the belief by exactly those cells, no pose changes nothing,
//! a pose missing between posed scans is no motion, and a pose jump resets.

use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use common::msg::{ScanMsg, ScanPose};
use common::scan::{ScanDecoder, ScanGeometry};
use filter_process::ego::EgoConfig;
use filter_process::filter::Filter;
use network::forward::{Belief, Network, Workspace};
use network::kernels::KernelPath;
use network::model::Params;
use simulator::{SimConfig, Simulator};

fn zeroed_scan() -> Box<ScanMsg> {
    // SAFETY: all-zero bytes are a valid ScanMsg (integers and floats only).
    unsafe { Box::new_zeroed().assume_init() }
}

/// `n` consecutive simulated scans (seq 0..n, one episode).
fn sim_scans(n: usize) -> Vec<Box<ScanMsg>> {
    let mut sim = Simulator::new(SimConfig::default(), 11).unwrap();
    (0..n)
        .map(|i| {
            sim.step();
            let mut scan = zeroed_scan();
            sim.scan_into_msg(&mut scan);
            scan.seq = i as u64;
            scan.episode = 0;
            scan
        })
        .collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn belief_bits(f: &Filter) -> Vec<u32> {
    bits(f.belief().to_chw().as_slice().unwrap())
}

fn params(grid: &GridSpec) -> Params {
    // Learned-looking initial belief: every cell and channel distinct, so
    // a cell taking the wrong b_0 value shows.
    let mut p = Params::init(grid, 5);
    for (i, v) in p.initial_belief.iter_mut().enumerate() {
        *v = (i as f32 * 0.37).sin();
    }
    p
}

#[test]
fn a_whole_cell_move_shifts_the_belief_by_exactly_those_cells() {
    let grid = GridSpec::default();
    let params = params(&grid);
    let scans = sim_scans(8);
    let (last, warm) = scans.split_last().unwrap();
    // Forward by 3 cells and left by 2: a world point's row grows by 3
    // (forward is up the grid) and its column by 2 (left is column 0's side).
    let (dr, dc) = (3usize, 2usize);
    for path in KernelPath::available() {
        let mut filter = Filter::new(grid, &params, path, 0).unwrap();
        // Whole cells of the default grid are metres: beyond the default bound.
        filter.set_ego_motion(EgoConfig {
            max_jump_m: 10.0,
            ..EgoConfig::default()
        });
        for scan in warm {
            let mut scan = scan.clone();
            scan.pose = ScanPose::new(10.0, -4.0, 0.0);
            filter.step(&scan).unwrap();
        }
        let before = filter.belief().to_chw();
        let mut moved = last.clone();
        let res = f64::from(grid.resolution);
        moved.pose = ScanPose::new(10.0 + dr as f64 * res, -4.0 + dc as f64 * res, 0.0);
        let ev = filter.step(&moved).unwrap();
        assert!(!ev.reset && ev.pose_jump.is_none(), "{path}: {ev:?}");

        // By hand: shift the belief, b_0 where cells enter, and step.
        let mut shifted = before.clone();
        for ((ch, r, c), v) in shifted.indexed_iter_mut() {
            *v = if r >= dr && c >= dc {
                before[[ch, r - dr, c - dc]]
            } else {
                params.initial_belief[[ch, r, c]]
            };
        }
        let network = Network::new(&params, path).unwrap();
        let mut ws = Workspace::new(&network);
        let mut belief = Belief::from_chw(shifted.view()).unwrap();
        let mut decoder =
            ScanDecoder::new(&grid, &ScanGeometry::full_circle(720, 0.05, 10.0)).unwrap();
        let mut obs = Observation::empty(&grid);
        decoder.decode_msg(last, &mut obs).unwrap();
        let mut occ = Occupancy::zeros(&grid);
        network.step(&mut ws, &mut belief, &obs, &mut occ).unwrap();
        assert_eq!(
            belief_bits(&filter),
            bits(belief.to_chw().as_slice().unwrap()),
            "{path}: the warped step differs from the hand-shifted one"
        );
        assert_eq!(
            bits(filter.occupancy().as_slice()),
            bits(occ.as_slice()),
            "{path}"
        );
        assert_ne!(
            bits(before.as_slice().unwrap()),
            bits(shifted.as_slice().unwrap()),
            "the shift must change the belief for the test to mean anything"
        );
    }
}

#[test]
fn without_poses_the_output_is_bit_identical_to_ego_motion_off() {
    let grid = GridSpec::default();
    let params = params(&grid);
    let mut on = Filter::new(grid, &params, KernelPath::detect(), 2).unwrap();
    let mut off = Filter::new(grid, &params, KernelPath::detect(), 2).unwrap();
    off.set_ego_motion(EgoConfig {
        enabled: false,
        ..EgoConfig::default()
    });
    for (i, scan) in sim_scans(12).iter().enumerate() {
        let mut scan = scan.clone();
        // No pose at first, then a constant one: neither moves the scanner.
        if i >= 6 {
            scan.pose = ScanPose::new(3.0, 1.0, 0.4);
        }
        assert_eq!(on.step(&scan).unwrap(), off.step(&scan).unwrap());
        assert_eq!(belief_bits(&on), belief_bits(&off), "step {i}");
        assert_eq!(
            bits(on.occupancy().as_slice()),
            bits(off.occupancy().as_slice())
        );
    }
}

#[test]
fn a_scan_without_a_pose_between_posed_ones_is_not_moving() {
    let grid = GridSpec::default();
    let params = params(&grid);
    let pose = |i: usize| ScanPose::new(0.13 * i as f64, 0.02 * i as f64, 0.03 * i as f64);
    let scans = sim_scans(10);
    let run = |drop_pose: bool| {
        let mut f = Filter::new(grid, &params, KernelPath::detect(), 0).unwrap();
        for (i, scan) in scans.iter().enumerate() {
            let mut scan = scan.clone();
            // Scan 5 either has no pose or repeats scan 4's; scan 6 moves on.
            scan.pose = match i {
                5 if drop_pose => ScanPose::NONE,
                5 => pose(4),
                _ => pose(i.min(4) + i.saturating_sub(5)),
            };
            f.step(&scan).unwrap();
        }
        belief_bits(&f)
    };
    let still = run(false);
    assert_eq!(run(true), still);
    // And the poses did move the belief: ego-motion off gives another one.
    let mut off = Filter::new(grid, &params, KernelPath::detect(), 0).unwrap();
    off.set_ego_motion(EgoConfig {
        enabled: false,
        ..EgoConfig::default()
    });
    for scan in &scans {
        off.step(scan).unwrap();
    }
    assert_ne!(belief_bits(&off), still);
}

#[test]
fn a_pose_jump_beyond_the_bounds_resets_the_belief_and_is_reported() {
    let grid = GridSpec::default();
    let params = params(&grid);
    let scans = sim_scans(9);
    let config = EgoConfig {
        enabled: true,
        max_jump_m: 1.5,
        max_jump_yaw: 30f64.to_radians(),
    };
    // (pose of the jumping scan, expected distance, expected yaw)
    for (jumped, distance, yaw) in [
        (ScanPose::new(1.2, 1.6, 0.0), 2.0, 0.0),
        (ScanPose::new(0.0, 0.0, -1.0), 0.0, 1.0),
    ] {
        let mut f = Filter::new(grid, &params, KernelPath::detect(), 0).unwrap();
        f.set_ego_motion(config);
        for scan in &scans[..8] {
            let mut scan = scan.clone();
            scan.pose = ScanPose::new(0.0, 0.0, 0.0);
            assert!(!f.step(&scan).unwrap().reset);
        }
        let mut scan = scans[8].clone();
        scan.pose = jumped;
        let ev = f.step(&scan).unwrap();
        let jump = ev.pose_jump.expect("a jump beyond the bounds");
        assert!(ev.reset);
        assert!((jump.distance_m - distance).abs() < 1e-12, "{jump:?}");
        assert!((jump.yaw_rad - yaw).abs() < 1e-12, "{jump:?}");
        // Reset: the belief is what a fresh filter makes of this scan alone.
        let mut fresh = Filter::new(grid, &params, KernelPath::detect(), 0).unwrap();
        fresh.step(&scan).unwrap();
        assert_eq!(belief_bits(&f), belief_bits(&fresh));
        // The jumped-to pose is the new reference: staying there is no motion.
        let mut next = scans[8].clone();
        next.seq = 9;
        next.pose = jumped;
        assert_eq!(f.step(&next).unwrap().pose_jump, None);
    }
    // Within the bounds, the same scanner moves instead of resetting.
    let mut f = Filter::new(grid, &params, KernelPath::detect(), 0).unwrap();
    f.set_ego_motion(config);
    let mut scan = scans[0].clone();
    scan.pose = ScanPose::new(0.0, 0.0, 0.0);
    f.step(&scan).unwrap();
    let mut scan = scans[1].clone();
    scan.pose = ScanPose::new(1.4, 0.0, 0.5);
    let ev = f.step(&scan).unwrap();
    assert!(!ev.reset && ev.pose_jump.is_none());
}
