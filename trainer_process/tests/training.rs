//! End-to-end training: the trainer's gradient equals the reference
//! back-propagation of the dropped-out sequence, and a short run on a tiny
//! synthetic tracking task lowers the loss clearly.

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, VISIBLE};
use network::backward::{BackwardOptions, reference};
use network::kernels::KernelPath;
use network::loss::StepTarget;
use network::model::{Params, TENSOR_NAMES};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use trainer_process::bench::random_sequence;
use trainer_process::dropout::DropoutSchedule;
use trainer_process::optim::OptimizerConfig;
use trainer_process::schedule::{Decay, LrSchedule};
use trainer_process::train::{Sequence, Supervision, Trainer, TrainerConfig, TrainerError};

fn grid(h: usize, w: usize) -> GridSpec {
    GridSpec {
        width: w,
        height: h,
        robot_row: h - 1,
        robot_col: w / 2,
        ..GridSpec::default()
    }
}

/// A 2×2 blob bouncing around an `h × w` grid at one cell per step in each
/// axis; the left third of the grid is never visible (an occluder), so the
/// blob must be carried through it as well as through blanked frames.
fn blob_sequence(grid: &GridSpec, steps: usize, rng: &mut Pcg64Mcg) -> Sequence {
    let (h, w) = (grid.height as i32, grid.width as i32);
    let (mut y, mut x) = (rng.random_range(0..h - 1), rng.random_range(0..w - 1));
    let (mut vy, mut vx) = (
        if rng.random_bool(0.5) { 1 } else { -1 },
        if rng.random_bool(0.5) { 1 } else { -1 },
    );
    let cells = grid.cells();
    let observations = (0..steps)
        .map(|_| {
            let mut obs = Observation::empty(grid);
            let d = obs.as_slice_mut();
            for r in 0..h {
                for c in w / 3..w {
                    d[VISIBLE * cells + (r * w + c) as usize] = 1.0;
                }
            }
            for r in y..y + 2 {
                for c in x..x + 2 {
                    if c >= w / 3 {
                        d[OCCUPIED * cells + (r * w + c) as usize] = 1.0;
                    }
                }
            }
            if !(0..h - 2).contains(&(y + vy)) {
                vy = -vy;
            }
            if !(0..w - 2).contains(&(x + vx)) {
                vx = -vx;
            }
            y += vy;
            x += vx;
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
fn trainer_gradient_is_the_reference_gradient_of_the_dropped_sequence() {
    let g = grid(9, 11);
    let mut rng = Pcg64Mcg::seed_from_u64(2);
    let sequence = random_sequence(&g, 7, &mut rng);
    let mut params = Params::init(&g, 2);
    params.initial_belief.fill(0.3);
    let schedule = DropoutSchedule::Periodic {
        shown: 2,
        blanked: 3,
        phase: 1,
    };
    // Every kernel path with the paper's loss; then occupied targets weighted
    // three times as much, and blanked frames' loss 2.5 times as much.
    let cases = KernelPath::available()
        .into_iter()
        .map(|path| (path, 1.0, 1.0))
        .chain([
            (KernelPath::Portable, 3.0, 1.0),
            (KernelPath::detect(), 3.0, 2.5),
        ]);
    for (path, positive_weight, blind_weight) in cases {
        let config = TrainerConfig {
            dropout: schedule,
            max_sequence_len: 7,
            path,
            positive_weight,
            blind_weight,
            ..TrainerConfig::official(0)
        };
        let mut trainer = Trainer::new(params.clone(), config).unwrap();
        let loss = trainer
            .batch_gradient(std::slice::from_ref(&sequence))
            .unwrap();
        // The same dropout by hand: cycle position (t + 1) mod 5 < 2 is shown.
        let shown = |t: usize| (t + 1) % 5 < 2;
        let inputs: Vec<Observation> = sequence
            .observations
            .iter()
            .enumerate()
            .map(|(t, x)| {
                if shown(t) {
                    x.clone()
                } else {
                    Observation::empty(&g)
                }
            })
            .collect();
        let targets: Vec<StepTarget> = sequence
            .observations
            .iter()
            .enumerate()
            .map(|(t, x)| {
                let gain = if shown(t) { 1.0 } else { blind_weight };
                StepTarget::unsupervised(x)
                    .with_positive_weight(positive_weight)
                    .with_gain(gain)
            })
            .collect();
        let expected =
            reference::sequence_gradient(&params, &inputs, &targets, &BackwardOptions::default());
        assert!((loss - expected.loss).abs() < 1e-5 * expected.loss);
        assert_gradients_close(
            &format!("{path}, positive weight {positive_weight}, blind weight {blind_weight}"),
            trainer.gradient(),
            &expected.gradient,
            1e-4,
        );
    }
}

/// Asserts every tensor of `got` is within `tolerance` × the largest
/// magnitude of the same tensor of `expected`.
fn assert_gradients_close(what: &str, got: &Params, expected: &Params, tolerance: f32) {
    for (i, (a, b)) in got.tensors().iter().zip(expected.tensors()).enumerate() {
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let diff = a
            .iter()
            .zip(b.iter())
            .fold(0.0f32, |m, (p, q)| m.max((p - q).abs()));
        assert!(
            diff <= tolerance * scale,
            "{what} {}: {diff} vs scale {scale}",
            TENSOR_NAMES[i]
        );
    }
}

#[test]
fn a_short_run_on_a_moving_blob_lowers_the_loss_clearly() {
    let g = grid(12, 12);
    let steps = 16;
    let config = TrainerConfig {
        optimizer: OptimizerConfig::adam(0.01),
        dropout: DropoutSchedule::Periodic {
            shown: 4,
            blanked: 4,
            phase: 0,
        },
        max_sequence_len: steps,
        ..TrainerConfig::official(3)
    };
    let mut trainer = Trainer::new(Params::init(&g, 3), config).unwrap();
    let mut data_rng = Pcg64Mcg::seed_from_u64(4);
    let held_out: Vec<Sequence> = (0..8)
        .map(|_| blob_sequence(&g, steps, &mut data_rng))
        .collect();
    let evaluate = |trainer: &mut Trainer| trainer.batch_gradient(&held_out).unwrap();
    let initial = evaluate(&mut trainer);
    let mut last = Vec::new();
    for i in 0..150 {
        let batch: Vec<Sequence> = (0..4)
            .map(|_| blob_sequence(&g, steps, &mut data_rng))
            .collect();
        let stats = trainer.train_iteration(&batch).unwrap();
        assert!(stats.loss.is_finite() && stats.grad_norm.is_finite());
        if i >= 140 {
            last.push(stats.loss);
        }
    }
    let trained = evaluate(&mut trainer);
    // From the untrained start (p ≈ 0.5 everywhere, BCE ≈ ln 2 on the
    // visible cells; measured ≈ 0.36) the loss must fall by 4×: predicting
    // the blob's mean occupancy alone is about 0.09, and the run reaches
    // ≈ 0.08, so a broken gradient or update (no learning, divergence)
    // fails while the bound leaves room for other seeds.
    println!("held-out loss {initial:.4} -> {trained:.4}; last iterations {last:?}");
    assert!(trained < 0.25 * initial, "loss {initial} -> {trained}");
    assert!(trainer.params().all_finite());
    assert_eq!(trainer.iterations(), 150);
}

/// A trainer rebuilt from what a checkpoint holds of `trainer`: parameters,
/// optimiser state, iteration count.
fn resumed_from(trainer: &Trainer, config: TrainerConfig) -> Trainer {
    Trainer::resume(
        trainer.params().clone(),
        trainer.optimizer().clone(),
        trainer.iterations(),
        config,
    )
    .unwrap()
}

#[test]
fn a_resumed_trainer_continues_exactly() {
    let g = grid(6, 9);
    let mut rng = Pcg64Mcg::seed_from_u64(8);
    let batch = vec![random_sequence(&g, 5, &mut rng)];
    let config = TrainerConfig {
        optimizer: OptimizerConfig::adam(1e-2),
        max_sequence_len: 5,
        ..TrainerConfig::official(1)
    };
    let mut straight = Trainer::new(Params::init(&g, 4), config).unwrap();
    let mut first = straight.clone();
    for _ in 0..2 {
        straight.train_iteration(&batch).unwrap();
    }
    first.train_iteration(&batch).unwrap();
    let mut resumed = resumed_from(&first, config);
    resumed.train_iteration(&batch).unwrap();
    assert_eq!(resumed.params(), straight.params());
    assert_eq!(resumed.iterations(), 2);
    assert_eq!(resumed.optimizer().steps(), 2);
}

#[test]
fn threads_share_a_batch_and_give_the_one_thread_gradient() {
    let g = grid(8, 10);
    let mut rng = Pcg64Mcg::seed_from_u64(11);
    // Three sequences on two threads: a full round, then one on its own.
    let batch: Vec<Sequence> = (0..3).map(|_| random_sequence(&g, 6, &mut rng)).collect();
    // Blanked frames weighted 2×: each thread must weigh its own sequence's.
    let config = |threads| TrainerConfig {
        dropout: DropoutSchedule::Random(Default::default()),
        max_sequence_len: 6,
        threads,
        blind_weight: 2.0,
        ..TrainerConfig::official(4)
    };
    let gradient = |threads| {
        let mut t = Trainer::new(Params::init(&g, 6), config(threads)).unwrap();
        let loss = t.batch_gradient(&batch).unwrap();
        (loss, t.gradient().clone())
    };
    let (loss1, grad1) = gradient(1);
    let (loss2, grad2) = gradient(2);
    // The same masks (drawn in sequence order), so the same losses; the
    // gradients differ only by the order the threads' parts are summed in.
    assert!(
        (loss1 - loss2).abs() <= 1e-6 * loss1.abs(),
        "{loss1} vs {loss2}"
    );
    assert_gradients_close("2 threads vs 1", &grad2, &grad1, 1e-5);
    // Deterministic for a thread count.
    assert_eq!(gradient(2), (loss2, grad2.clone()));

    // A bad sequence anywhere in the batch is refused before anything runs,
    // so the next batch's gradient holds nothing of it.
    let mut t = Trainer::new(Params::init(&g, 6), config(2)).unwrap();
    let mut bad = batch.clone();
    bad[2].observations[3] = Observation::empty(&grid(8, 9));
    assert!(matches!(
        t.batch_gradient(&bad),
        Err(TrainerError::Sequence(_))
    ));
    t.batch_gradient(&batch).unwrap();
    assert_eq!(t.gradient(), &grad2);
    assert_eq!(
        Trainer::new(Params::init(&g, 6), config(0)).err(),
        Some(TrainerError::NoThreads)
    );
}

#[test]
fn a_loss_weight_that_is_not_positive_and_finite_is_refused() {
    let g = grid(6, 7);
    for (positive_weight, blind_weight, what) in [
        (0.0, 1.0, "positive weight"),
        (f32::NAN, 1.0, "positive weight"),
        (1.0, -2.0, "blind weight"),
        (1.0, f32::INFINITY, "blind weight"),
    ] {
        let config = TrainerConfig {
            positive_weight,
            blind_weight,
            max_sequence_len: 4,
            ..TrainerConfig::official(0)
        };
        match Trainer::new(Params::init(&g, 1), config) {
            Err(TrainerError::BadLossWeight { what: w, .. }) => assert_eq!(w, what),
            other => panic!("{what}: expected BadLossWeight, got {other:?}"),
        }
    }
}

#[test]
fn a_learning_rate_schedule_sets_each_update_and_resumes_on_the_same_rates() {
    let g = grid(6, 9);
    let mut rng = Pcg64Mcg::seed_from_u64(8);
    let batch = vec![random_sequence(&g, 5, &mut rng)];
    let constant = TrainerConfig {
        optimizer: OptimizerConfig::Sgd {
            learning_rate: 0.5,
            momentum: 0.0,
        },
        max_sequence_len: 5,
        ..TrainerConfig::official(1)
    };
    // Updates 0 and 1 at the base rate, then down to 0.05 at update 6.
    let schedule = LrSchedule::new(Decay::Cosine, 0.5, 0.05, 1, 6).unwrap();
    let scheduled = TrainerConfig {
        lr_schedule: Some(schedule),
        ..constant
    };
    let params = Params::init(&g, 4);
    let mut fixed = Trainer::new(params.clone(), constant).unwrap();
    let mut decaying = Trainer::new(params.clone(), scheduled).unwrap();
    for i in 0..8u64 {
        assert_eq!(decaying.learning_rate(), schedule.at(i));
        fixed.train_iteration(&batch).unwrap();
        decaying.train_iteration(&batch).unwrap();
        assert_eq!(
            decaying.optimizer().config().learning_rate(),
            schedule.at(i),
            "update {i}"
        );
        // Same rate, same parameters; once the rate falls, they part.
        assert_eq!(fixed.params() == decaying.params(), i <= 1, "update {i}");
    }
    assert_eq!(decaying.learning_rate(), 0.05);

    // Resumed after 3 updates, it lands on the uninterrupted run's parameters.
    let mut straight = Trainer::new(params.clone(), scheduled).unwrap();
    let mut first = straight.clone();
    for _ in 0..3 {
        first.train_iteration(&batch).unwrap();
    }
    let mut resumed = resumed_from(&first, scheduled);
    for _ in 0..7 {
        straight.train_iteration(&batch).unwrap();
    }
    for _ in 3..7 {
        resumed.train_iteration(&batch).unwrap();
    }
    assert_eq!(resumed.params(), straight.params());
}

#[test]
fn same_seed_same_training_and_bad_batches_are_refused() {
    let g = grid(7, 8);
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let batch: Vec<Sequence> = (0..2).map(|_| random_sequence(&g, 6, &mut rng)).collect();
    let config = TrainerConfig {
        dropout: DropoutSchedule::Random(Default::default()),
        max_sequence_len: 6,
        ..TrainerConfig::official(9)
    };
    let run = || {
        let mut t = Trainer::new(Params::init(&g, 1), config).unwrap();
        for _ in 0..3 {
            t.train_iteration(&batch).unwrap();
        }
        t.params().clone()
    };
    assert_eq!(run(), run());
    let mut t = Trainer::new(Params::init(&g, 1), config).unwrap();
    assert_eq!(t.train_iteration(&[]), Err(TrainerError::EmptyBatch));
    let long = random_sequence(&g, 7, &mut rng);
    assert!(matches!(
        t.train_iteration(&[long]),
        Err(TrainerError::Sequence(_))
    ));
    // A corrupt observation: the iteration is refused, nothing changes.
    let mut t = Trainer::new(Params::init(&g, 1), config).unwrap();
    let mut corrupt = batch.clone();
    corrupt[1].observations[2].as_slice_mut()[5] = f32::NAN;
    let before = t.params().clone();
    assert!(matches!(
        t.train_iteration(&corrupt),
        Err(TrainerError::NonFinite { .. })
    ));
    assert_eq!(t.params(), &before);
    assert_eq!((t.iterations(), t.optimizer().steps()), (0, 0));
    let supervised = TrainerConfig {
        supervision: Supervision::Supervised,
        ..config
    };
    let mut t = Trainer::new(Params::init(&g, 1), supervised).unwrap();
    assert_eq!(
        t.train_iteration(&batch),
        Err(TrainerError::MissingTruth {
            index: 0,
            steps: 6,
            found: 0
        })
    );
}

#[test]
fn separate_targets_are_what_the_loss_compares_with() {
    let g = grid(8, 9);
    let mut rng = Pcg64Mcg::seed_from_u64(13);
    let mut sequence = random_sequence(&g, 5, &mut rng);
    let other = random_sequence(&g, 5, &mut rng).observations;
    let params = Params::init(&g, 3);
    let config = TrainerConfig {
        dropout: DropoutSchedule::None,
        max_sequence_len: 5,
        ..TrainerConfig::official(0)
    };
    let gradient_of = |sequence: &Sequence| {
        let mut trainer = Trainer::new(params.clone(), config).unwrap();
        let loss = trainer
            .batch_gradient(std::slice::from_ref(sequence))
            .unwrap();
        (loss, trainer.gradient().clone())
    };
    let (plain_loss, _) = gradient_of(&sequence);
    sequence.targets = Some(other.clone());
    let (loss, gradient) = gradient_of(&sequence);
    // The input is the observations, the target the other grids.
    let targets: Vec<StepTarget> = other.iter().map(StepTarget::unsupervised).collect();
    let expected = reference::sequence_gradient(
        &params,
        &sequence.observations,
        &targets,
        &BackwardOptions::default(),
    );
    assert!((loss - expected.loss).abs() < 1e-5 * expected.loss);
    assert!(
        (loss - plain_loss).abs() > 1e-3 * plain_loss,
        "targets changed nothing"
    );
    assert_gradients_close("separate targets", &gradient, &expected.gradient, 1e-4);
    // Too few targets are refused before anything runs.
    sequence.targets = Some(other[..3].to_vec());
    let mut trainer = Trainer::new(params.clone(), config).unwrap();
    assert_eq!(
        trainer
            .batch_gradient(std::slice::from_ref(&sequence))
            .err(),
        Some(TrainerError::MissingTargets {
            index: 0,
            steps: 5,
            found: 3
        })
    );
}
