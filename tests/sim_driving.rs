//! sim_process with the robot driving (`--robot-motion drive`), through
//! the people-indoor world and the paper's: every scan carries a valid
//! odometry pose, the one the simulator run in-process from the same seed
//! reports, and the robot gets somewhere.

mod support;

use std::time::{Duration, Instant};

use common::ipc::Topic;
use common::msg::{ScanMsg, ScanPose};
use simulator::{DriveConfig, PEOPLE_INDOOR_GRID, RobotMotion, SimConfig, Simulator};
use support::{Child, Pipeline};

const STEPS: usize = 120;
const SEED: u64 = 4;

#[test]
fn a_driving_robot_publishes_its_odometry_pose_with_every_scan() {
    let config = SimConfig {
        robot: RobotMotion::Drive(DriveConfig::default()),
        ..SimConfig::people_indoor(PEOPLE_INDOOR_GRID)
    };
    publishes_the_poses_of(
        "sim_driving",
        &[
            "--world",
            "people-indoor",
            "--resolution",
            "0.2",
            "--grid-width",
            "80",
            "--grid-height",
            "80",
            "--robot-row",
            "40",
            "--robot-col",
            "40",
        ],
        config,
    );
}

#[test]
fn a_robot_driving_through_the_papers_world_publishes_its_pose_too() {
    let config = SimConfig {
        robot: RobotMotion::Drive(DriveConfig::paper(1.0)),
        ..SimConfig::default()
    };
    publishes_the_poses_of("sim_driving_paper", &[], config);
}

/// Runs sim_process with `world` flags and `--robot-motion drive`, and
/// checks its scans and poses against `config` simulated in-process.
fn publishes_the_poses_of(name: &str, world: &[&str], config: SimConfig) {
    let pipeline = Pipeline::new(name);
    let mut got: Vec<(ScanPose, Vec<u32>)> = Vec::new();
    {
        // Subscribe before the publisher exists, so nothing is missed.
        let node = pipeline.ipc.node("sim_driving_test").unwrap();
        let scan_sub = pipeline.ipc.subscriber::<ScanMsg>(&node).unwrap();
        let listener = pipeline.ipc.listener(&node, Topic::Scan).unwrap();
        let mut args = pipeline.args();
        args.extend(world.iter().map(|s| s.to_string()));
        args.extend(
            [
                "--robot-motion",
                "drive",
                "--rate-hz",
                "500",
                "--steps",
                &STEPS.to_string(),
                "--seed",
                &SEED.to_string(),
            ]
            .map(String::from),
        );
        let mut sim = Child::spawn("sim_process", &args);
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let exited = sim.process.try_exit().unwrap().is_some();
            while let Some(s) = scan_sub.receive().unwrap() {
                got.push((s.pose, s.ranges().iter().map(|r| r.to_bits()).collect()));
            }
            if got.len() >= STEPS || exited {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "timed out with {} scans",
                got.len()
            );
            listener
                .timed_wait(|_| {}, Duration::from_millis(10))
                .unwrap();
        }
        let status = sim
            .process
            .wait_timeout(Duration::from_secs(30))
            .unwrap()
            .expect("sim_process exits after --steps");
        assert!(status.success(), "{status:?}");
    }
    assert_eq!(got.len(), STEPS, "scans received");

    let mut reference = Simulator::new(config, SEED).unwrap();
    let mut ranges = vec![0.0f32; reference.scan_geometry().beam_count];
    for (k, (pose, bits)) in got.iter().enumerate() {
        reference.scan_into(&mut ranges).unwrap();
        let want = reference.odometry_pose().unwrap().scan_pose();
        assert_eq!(*pose, want, "pose of scan {k}");
        let want_bits: Vec<u32> = ranges.iter().map(|r| r.to_bits()).collect();
        assert!(
            *bits == want_bits,
            "scan {k} differs from the in-process simulator"
        );
        reference.step();
    }
    let (first, last) = (got[0].0, got[STEPS - 1].0);
    assert!(first.valid == 1 && last.valid == 1);
    let moved = (last.x - first.x).hypot(last.y - first.y) + (last.yaw - first.yaw).abs();
    assert!(moved > 0.1, "{first:?} -> {last:?}");
    assert_eq!(
        pipeline.leftover_shm(),
        Vec::<String>::new(),
        "shared memory left behind"
    );
}
