//! A short unsupervised run on simulator data (a small grid so it takes
//! seconds) lowers the loss on held-out simulator seeds clearly below its
//! starting value: the whole data path — simulator, scanner, scan decoding,
//! dropout, BPTT, optimiser — learns.

use common::geometry::GridSpec;
use common::grid::Observation;
use common::scan::ScanDecoder;
use network::model::Params;
use simulator::{EVAL_SEED_BASE, SimConfig, Simulator};
use trainer_process::dropout::DropoutSchedule;
use trainer_process::optim::OptimizerConfig;
use trainer_process::train::{Sequence, Trainer, TrainerConfig};

const STEPS: usize = 20;

fn sim_config() -> SimConfig {
    let grid = GridSpec {
        width: 20,
        height: 20,
        robot_row: 17,
        robot_col: 10,
        ..GridSpec::default()
    };
    SimConfig {
        grid,
        min_objects: 1,
        max_objects: 4,
        ..SimConfig::default()
    }
}

/// `STEPS` decoded scans of the simulator run from `seed` (raw observations:
/// the trainer applies the dropout).
fn sequence(config: &SimConfig, seed: u64) -> Sequence {
    let mut sim = Simulator::new(config.clone(), seed).unwrap();
    let decoder = ScanDecoder::new(&config.grid, sim.scan_geometry()).unwrap();
    let mut ranges = vec![0.0; sim.scan_geometry().beam_count];
    let observations = (0..STEPS)
        .map(|_| {
            sim.step();
            sim.scan_into(&mut ranges).unwrap();
            let mut obs = Observation::empty(&config.grid);
            decoder.decode(&ranges, &mut obs).unwrap();
            obs
        })
        .collect();
    Sequence {
        observations,
        truth: None,
        targets: None,
        poses: Vec::new(),
    }
}

#[test]
fn a_short_sim_run_lowers_the_held_out_loss_clearly() {
    let config = sim_config();
    let trainer_config = TrainerConfig {
        optimizer: OptimizerConfig::adam(0.01),
        dropout: DropoutSchedule::Periodic {
            shown: 5,
            blanked: 5,
            phase: 0,
        },
        max_sequence_len: STEPS,
        ..TrainerConfig::official(5)
    };
    let mut trainer = Trainer::new(Params::init(&config.grid, 5), trainer_config).unwrap();
    let held_out: Vec<Sequence> = (0..8)
        .map(|i| sequence(&config, EVAL_SEED_BASE + i))
        .collect();
    let evaluate = |trainer: &mut Trainer| {
        trainer.reseed(99); // the same dropout draw for both evaluations
        trainer.batch_gradient(&held_out).unwrap()
    };
    let initial = evaluate(&mut trainer);
    for i in 0..200u64 {
        let batch = [sequence(&config, 2 * i), sequence(&config, 2 * i + 1)];
        let stats = trainer.train_iteration(&batch).unwrap();
        assert!(stats.loss.is_finite(), "iteration {i}: loss {}", stats.loss);
    }
    let trained = evaluate(&mut trainer);
    // Untrained, p ≈ 0.5 on every observed cell (BCE ≈ ln 2 there); the
    // occupied channel is sparse, so even learning the mean occupancy takes
    // the loss far below half of that. A broken data path or gradient stays
    // near the start or diverges.
    println!("held-out loss on simulator seeds: {initial:.4} -> {trained:.4}");
    assert!(
        trained < 0.4 * initial,
        "held-out loss {initial} -> {trained}"
    );
    assert!(trainer.params().all_finite());
}
