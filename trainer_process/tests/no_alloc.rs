//! After the first iteration, a training iteration allocates nothing
//! (counted by a global allocator wrapper; the only test of this binary).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use common::geometry::GridSpec;
use common::net::model::Params;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use trainer_process::bench::random_sequence;
use trainer_process::dropout::{DropoutSchedule, RandomDropout};
use trainer_process::optim::OptimiserConfig;
use trainer_process::train::{Trainer, TrainerConfig};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator, only counting calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn train_iteration_allocates_nothing_after_the_first() {
    let grid = GridSpec::default();
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let batch: Vec<_> = (0..2)
        .map(|_| random_sequence(&grid, 12, &mut rng))
        .collect();
    let config = TrainerConfig {
        optimiser: OptimiserConfig::adam(1e-3),
        clip_norm: Some(1.0),
        dropout: DropoutSchedule::Random(RandomDropout::default()),
        max_sequence_len: 12,
        ..TrainerConfig::official(2)
    };
    let mut trainer = Trainer::new(Params::init(&grid, 1), config).unwrap();
    trainer.train_iteration(&batch).unwrap();
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for _ in 0..3 {
        trainer.train_iteration(&batch).unwrap();
    }
    assert_eq!(ALLOCATIONS.load(Ordering::Relaxed) - before, 0);
}
