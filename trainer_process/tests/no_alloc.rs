//! After the first iteration, a training iteration calls the allocator not
//! once (neither allocating nor freeing; counted on the test's thread by
//! `assert_no_alloc`'s allocator in warn mode).

use assert_no_alloc::{AllocDisabler, assert_no_alloc, violation_count};
use common::geometry::GridSpec;
use network::model::Params;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use trainer_process::bench::random_sequence;
use trainer_process::dropout::{DropoutSchedule, RandomDropout};
use trainer_process::optim::OptimizerConfig;
use trainer_process::train::{Trainer, TrainerConfig};

#[global_allocator]
static GLOBAL: AllocDisabler = AllocDisabler;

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
    let before = violation_count();
    assert_no_alloc(|| {
        for _ in 0..3 {
            trainer.train_iteration(&batch).unwrap();
        }
    });
    assert_eq!(
        violation_count() - before,
        0,
        "allocator calls after the first iteration"
    );
}
