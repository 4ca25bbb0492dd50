//! After the first iteration, a training iteration calls the allocator not
//! once (neither allocating nor freeing; counted on the test's thread by
//! `test_support::allocations_during`).

use common::geometry::GridSpec;
use network::model::Params;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use test_support::allocations_during;
use trainer_process::bench::random_sequence;
use trainer_process::dropout::{DropoutSchedule, RandomDropout};
use trainer_process::optim::OptimizerConfig;
use trainer_process::train::{Trainer, TrainerConfig};

// Counts allocator calls for `allocations_during`.
test_support::count_allocations!();

#[test]
fn train_iteration_allocates_nothing_after_the_first() {
    let grid = GridSpec::default();
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let batch: Vec<_> = (0..2)
        .map(|_| random_sequence(&grid, 12, &mut rng))
        .collect();
    let config = TrainerConfig {
        optimizer: OptimizerConfig::adam(1e-3),
        clip_norm: Some(1.0),
        dropout: DropoutSchedule::Random(RandomDropout::default()),
        max_sequence_len: 12,
        ..TrainerConfig::official(2)
    };
    let mut trainer = Trainer::new(Params::init(&grid, 1), config).unwrap();
    trainer.train_iteration(&batch).unwrap();
    let (allocations, ()) = allocations_during(|| {
        for _ in 0..3 {
            trainer.train_iteration(&batch).unwrap();
        }
    });
    assert_eq!(allocations, 0, "allocator calls after the first iteration");
}
