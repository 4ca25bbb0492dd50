//! After the first iteration, a training iteration calls the allocator not
//! once (neither allocating nor freeing; counted on the test's thread by
//! `test_support::allocations_during`) — for a stationary scanner and for a
//! moving one, whose belief is warped by its poses.

use common::geometry::GridSpec;
use network::model::Params;
use network::warp::OdometryPose;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use test_support::allocations_during;
use trainer_process::bench::random_sequence;
use trainer_process::dropout::{DropoutSchedule, RandomDropout};
use trainer_process::optim::OptimizerConfig;
use trainer_process::train::{Trainer, TrainerConfig};

// Counts allocator calls for `allocations_during`.
test_support::count_allocations!();

/// Counts the allocator calls of three iterations after a first one, with
/// each step posed by `pose(t)` (`None` for the whole sequence: no poses).
fn allocations_of_iterations(pose: Option<fn(usize) -> Option<OdometryPose>>) -> u32 {
    let grid = GridSpec::default();
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let batch: Vec<_> = (0..2)
        .map(|_| {
            let mut sequence = random_sequence(&grid, 12, &mut rng);
            if let Some(pose) = pose {
                sequence.poses = (0..12).map(pose).collect();
            }
            sequence
        })
        .collect();
    let config = TrainerConfig {
        optimizer: OptimizerConfig::adam(1e-3),
        clip_norm: Some(1.0),
        dropout: DropoutSchedule::Random(RandomDropout::default()),
        max_sequence_len: 12,
        grid: Some(grid),
        ..TrainerConfig::official(2)
    };
    let mut trainer = Trainer::new(Params::init(&grid, 1), config).unwrap();
    trainer.train_iteration(&batch).unwrap();
    let (allocations, ()) = allocations_during(|| {
        for _ in 0..3 {
            trainer.train_iteration(&batch).unwrap();
        }
    });
    allocations
}

#[test]
fn train_iteration_allocates_nothing_after_the_first() {
    assert_eq!(
        allocations_of_iterations(None),
        0,
        "allocator calls after the first iteration"
    );
}

#[test]
fn a_moving_scanners_iteration_allocates_nothing_after_the_first() {
    // Turning and driving by fractions of a cell, with a step without a
    // pose and a jump (a restart from b_0) on the way.
    let allocations = allocations_of_iterations(Some(|t| {
        let t = t as f64;
        match t as usize {
            4 => None,
            8 => Some(OdometryPose {
                x: 50.0,
                y: 0.0,
                yaw: 0.0,
            }),
            _ => Some(OdometryPose {
                x: 0.07 * t,
                y: 0.02 * t,
                yaw: 0.05 * t,
            }),
        }
    }));
    assert_eq!(allocations, 0, "allocator calls after the first iteration");
}
