//! One training iteration (dropout, forward, BPTT, optimiser step) at the
//! official N = 100 on the paper's 50×50 grid, batch 1, on the fastest
//! kernel path: `cargo bench -p trainer_process --bench train`.

use common::geometry::GridSpec;
use criterion::{Criterion, criterion_group, criterion_main};
use network::model::Params;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use trainer_process::bench::random_sequence;
use trainer_process::train::{Trainer, TrainerConfig};

fn iteration(c: &mut Criterion) {
    let grid = GridSpec::default();
    let mut rng = Pcg64Mcg::seed_from_u64(1);
    let batch = [random_sequence(&grid, 100, &mut rng)];
    let mut trainer = Trainer::new(Params::init(&grid, 1), TrainerConfig::official(1)).unwrap();
    let name = format!("train_iteration/N100_batch1_50x50/{}", trainer.path());
    c.bench_function(&name, |b| {
        b.iter(|| trainer.train_iteration(&batch).unwrap())
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(20)
        .measurement_time(std::time::Duration::from_secs(12));
    targets = iteration
}
criterion_main!(benches);
