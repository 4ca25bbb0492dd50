//! The fast back-propagation through time against the reference, on every
//! kernel path this CPU runs, several grid sizes, unsupervised and
//! supervised targets, with and without a learned initial belief, and for a
//! batch of two sequences.

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, Occupancy, VISIBLE};
use glam::{DAffine2, DVec2};
use network::backward::fast::SequenceWorkspace;
use network::backward::{BackwardOptions, reference};
use network::kernels::KernelPath;
use network::loss::{StepTarget, sequence_scale};
use network::model::{Params, TENSOR_NAMES};
use network::warp::{PoseJump, SensorMotion, StepMotion};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

struct Case {
    params: Params,
    raw: Vec<Observation>,
    inputs: Vec<Observation>,
    truth: Vec<Occupancy>,
}

fn case(h: usize, w: usize, steps: usize, seed: u64) -> Case {
    let grid = GridSpec {
        width: w,
        height: h,
        robot_row: h - 1,
        robot_col: w / 2,
        ..GridSpec::default()
    };
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut params = Params::init(&grid, seed);
    // Larger than PyTorch's init so that the sigmoids leave their linear
    // range and the recurrence carries real signal.
    for t in params.tensors_mut().into_iter().take(6) {
        t.iter_mut().for_each(|v| *v *= 3.0);
    }
    params
        .initial_belief
        .mapv_inplace(|_| rng.random_range(0.0..1.0));
    let cells = h * w;
    let (mut raw, mut inputs, mut truth) = (Vec::new(), Vec::new(), Vec::new());
    for t in 0..steps {
        let mut x = Observation::empty(&grid);
        let mut y = Occupancy::zeros(&grid);
        for c in 0..cells {
            let occupied = rng.random_bool(0.2);
            y.as_slice_mut()[c] = f32::from(u8::from(occupied));
            if rng.random_bool(0.6) {
                x.as_slice_mut()[VISIBLE * cells + c] = 1.0;
                x.as_slice_mut()[OCCUPIED * cells + c] = f32::from(u8::from(occupied));
            }
        }
        let mut input = x.clone();
        for c in 0..cells {
            if t % 4 == 2 || rng.random_bool(0.2) {
                input.as_slice_mut()[VISIBLE * cells + c] = 0.0;
                input.as_slice_mut()[OCCUPIED * cells + c] = 0.0;
            }
        }
        raw.push(x);
        inputs.push(input);
        truth.push(y);
    }
    Case {
        params,
        raw,
        inputs,
        truth,
    }
}

/// Per group, `max |a − b| / max |b|`.
fn group_errors(a: &Params, b: &Params) -> [f64; 7] {
    let mut out = [0.0; 7];
    for (i, (x, y)) in a.tensors().iter().zip(b.tensors().iter()).enumerate() {
        let diff = x
            .iter()
            .zip(y.iter())
            .fold(0.0f64, |m, (p, q)| m.max(f64::from((p - q).abs())));
        let mag = y.iter().fold(0.0f64, |m, q| m.max(f64::from(q.abs())));
        out[i] = if mag == 0.0 && diff == 0.0 {
            0.0
        } else {
            diff / mag
        };
    }
    out
}

/// Tolerance on every group: the fast path sums in another order (and with
/// fused multiply-adds) than the reference, both in f32, and computes the
/// tracker's convolutions and weight gradient by Winograd transforms, which
/// amplify rounding a little. Measured: ≤ 3.4e-6 of a group's scale (the
/// tracker weights at 50×50); 3e-5 leaves a ~10× margin and still catches
/// any wrong term (a wrong tap, flip or recurrence path is an O(1e-2) error
/// or more).
const TOLERANCE: f64 = 3e-5;

fn check(c: &Case, supervised: bool, options: BackwardOptions, label: &str) {
    check_moving(c, &[], supervised, options, label);
}

/// [`check`] with the belief moved by `motions` before each step.
fn check_moving(
    c: &Case,
    motions: &[StepMotion],
    supervised: bool,
    options: BackwardOptions,
    label: &str,
) {
    let targets: Vec<StepTarget> = if supervised {
        c.truth.iter().map(StepTarget::supervised).collect()
    } else {
        c.raw.iter().map(StepTarget::unsupervised).collect()
    };
    let expected =
        reference::moving_sequence_gradient(&c.params, &c.inputs, motions, &targets, &options);
    let (h, w) = c.params.grid_size();
    let scale = sequence_scale(c.inputs.len(), h * w);
    for path in KernelPath::available() {
        let mut ws = SequenceWorkspace::new(&c.params, path, c.inputs.len() + 2, options).unwrap();
        let mut g = c.params.clone();
        // Twice through the same workspace: the second result must not
        // depend on what the first left behind.
        for round in 0..2 {
            let loss = ws
                .accumulate_moving(&c.inputs, motions, |t| targets[t], scale)
                .unwrap();
            ws.take_gradient(&mut g);
            assert!(
                (loss - expected.loss).abs() <= 1e-5 * expected.loss,
                "{label} {path} round {round}: loss {loss} vs {}",
                expected.loss
            );
            let errors = group_errors(&g, &expected.gradient);
            if round == 0 {
                let list: Vec<String> = TENSOR_NAMES
                    .iter()
                    .zip(&errors)
                    .map(|(n, e)| format!("{n} {e:.1e}"))
                    .collect();
                println!("{label} {path}: {}", list.join(", "));
            }
            for (name, e) in TENSOR_NAMES.iter().zip(&errors) {
                assert!(*e <= TOLERANCE, "{label} {path}: {name} error {e:.2e}");
            }
        }
        if !options.learn_initial_belief {
            assert!(g.initial_belief.iter().all(|&v| v == 0.0));
        }
    }
}

#[test]
fn fast_matches_reference_on_small_grids() {
    for (h, w, steps, seed) in [(6, 7, 5, 1), (1, 1, 3, 2), (13, 29, 4, 3), (9, 5, 6, 4)] {
        let c = case(h, w, steps, seed);
        check(
            &c,
            false,
            BackwardOptions::default(),
            &format!("{h}x{w} T={steps}"),
        );
    }
}

#[test]
fn fast_matches_reference_supervised_and_with_fixed_initial_belief() {
    let c = case(11, 12, 5, 5);
    check(&c, true, BackwardOptions::default(), "supervised 11x12");
    let fixed = BackwardOptions {
        learn_initial_belief: false,
    };
    check(&c, false, fixed, "fixed b0 11x12");
}

#[test]
fn fast_matches_reference_on_the_papers_grid() {
    let c = case(50, 50, 3, 6);
    check(&c, false, BackwardOptions::default(), "50x50 T=3");
}

#[test]
fn a_batch_accumulates_the_mean_gradient() {
    let a = case(8, 10, 4, 7);
    let mut b = case(8, 10, 3, 8);
    b.params = a.params.clone();
    let options = BackwardOptions::default();
    let ta: Vec<StepTarget> = a.raw.iter().map(StepTarget::unsupervised).collect();
    let tb: Vec<StepTarget> = b.raw.iter().map(StepTarget::unsupervised).collect();
    let ra = reference::sequence_gradient(&a.params, &a.inputs, &ta, &options);
    let rb = reference::sequence_gradient(&a.params, &b.inputs, &tb, &options);
    let mut mean = ra.gradient.clone();
    for (m, g) in mean.tensors_mut().into_iter().zip(rb.gradient.tensors()) {
        for (m, &g) in m.iter_mut().zip(g) {
            *m = (*m + g) / 2.0;
        }
    }
    for path in KernelPath::available() {
        let mut ws = SequenceWorkspace::new(&a.params, path, 4, options).unwrap();
        let la = ws
            .accumulate(&a.inputs, |t| ta[t], sequence_scale(4, 80) / 2.0)
            .unwrap();
        let lb = ws
            .accumulate(&b.inputs, |t| tb[t], sequence_scale(3, 80) / 2.0)
            .unwrap();
        assert!(((la + lb) - (ra.loss + rb.loss) / 2.0).abs() < 1e-5);
        let mut g = a.params.clone();
        ws.take_gradient(&mut g);
        for (name, e) in TENSOR_NAMES.iter().zip(group_errors(&g, &mean)) {
            assert!(e <= TOLERANCE, "{path}: {name} error {e:.2e}");
        }
    }
}

#[test]
fn bad_sequences_are_refused() {
    use network::backward::fast::SequenceError;
    let c = case(6, 7, 3, 9);
    let targets: Vec<StepTarget> = c.raw.iter().map(StepTarget::unsupervised).collect();
    let mut ws = SequenceWorkspace::new(
        &c.params,
        KernelPath::Portable,
        2,
        BackwardOptions::default(),
    )
    .unwrap();
    assert_eq!(
        ws.accumulate(&c.inputs, |t| targets[t], 1.0),
        Err(SequenceError::TooLong {
            steps: 3,
            capacity: 2
        })
    );
    assert_eq!(
        ws.accumulate(&[], |t| targets[t], 1.0),
        Err(SequenceError::Empty)
    );
    let other = case(7, 7, 1, 9);
    assert!(matches!(
        ws.accumulate(&other.inputs, |t| targets[t], 1.0),
        Err(SequenceError::Grid {
            step: 0,
            what: "observation",
            ..
        })
    ));
    let short = [0.0f32; 5];
    assert!(matches!(
        ws.accumulate(
            &c.inputs[..1],
            |_| StepTarget {
                target: &short,
                weight: None,
                positive_weight: 1.0,
                gain: 1.0,
            },
            1.0
        ),
        Err(SequenceError::Grid { what: "target", .. })
    ));
}

/// A turn of `yaw` about the robot cell of a `h × w` case, then a shift of
/// `(dr, dc)` cells, as `cell_prev_from_cell_now`.
fn motion(h: usize, w: usize, yaw: f64, dr: f64, dc: f64) -> StepMotion {
    let robot = DVec2::new((h - 1) as f64, (w / 2) as f64);
    let t = DAffine2::from_translation(robot + DVec2::new(dr, dc))
        * DAffine2::from_angle(yaw)
        * DAffine2::from_translation(-robot);
    StepMotion::Moved(SensorMotion::from_cell_transform(t).unwrap())
}

#[test]
fn fast_matches_reference_on_a_moving_sequence() {
    for (h, w, seed) in [(13, 29, 10), (50, 50, 11)] {
        let c = case(h, w, 6, seed);
        let motions = [
            motion(h, w, 0.0, 0.0, 0.0),
            motion(h, w, 0.17, 0.4, -0.3),
            // A whole-cell shift: the plan's copies.
            motion(h, w, 0.0, 2.0, -1.0),
            StepMotion::Jumped(PoseJump {
                distance_m: 5.0,
                yaw_rad: 0.1,
            }),
            StepMotion::Still,
            motion(h, w, -0.26, -0.7, 1.6),
        ];
        for (supervised, options) in [
            (false, BackwardOptions::default()),
            (
                true,
                BackwardOptions {
                    learn_initial_belief: false,
                },
            ),
        ] {
            check_moving(
                &c,
                &motions,
                supervised,
                options,
                &format!("moving {h}x{w} supervised {supervised}"),
            );
        }
    }
}

#[test]
fn a_still_scanner_gives_exactly_the_stationary_gradient() {
    let c = case(11, 12, 5, 12);
    let targets: Vec<StepTarget> = c.raw.iter().map(StepTarget::unsupervised).collect();
    let scale = sequence_scale(5, 11 * 12);
    let identity = StepMotion::Moved(SensorMotion::IDENTITY);
    let still = [
        StepMotion::Still,
        identity,
        StepMotion::Still,
        identity,
        identity,
    ];
    let moving = [
        StepMotion::Still,
        motion(11, 12, 0.2, 0.3, 0.1),
        identity,
        identity,
        identity,
    ];
    for path in KernelPath::available() {
        let mut ws =
            SequenceWorkspace::new(&c.params, path, 5, BackwardOptions::default()).unwrap();
        let mut run = |motions: &[StepMotion]| {
            let loss = ws
                .accumulate_moving(&c.inputs, motions, |t| targets[t], scale)
                .unwrap();
            let mut g = c.params.clone();
            ws.take_gradient(&mut g);
            (loss, g)
        };
        let (loss, plain) = run(&[]);
        let (still_loss, still_gradient) = run(&still);
        assert_eq!(loss.to_bits(), still_loss.to_bits(), "{path}");
        for (name, (a, b)) in TENSOR_NAMES
            .iter()
            .zip(plain.tensors().iter().zip(still_gradient.tensors()))
        {
            assert!(
                a.iter()
                    .zip(b.iter())
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "{path}: {name} differs for a still scanner"
            );
        }
        // And a motion does change it (the comparison above is not vacuous).
        let (moving_loss, _) = run(&moving);
        assert_ne!(loss, moving_loss, "{path}");
    }
}

#[test]
fn motions_must_be_one_per_step() {
    use network::backward::fast::SequenceError;
    let c = case(6, 7, 3, 13);
    let targets: Vec<StepTarget> = c.raw.iter().map(StepTarget::unsupervised).collect();
    let mut ws = SequenceWorkspace::new(
        &c.params,
        KernelPath::Portable,
        3,
        BackwardOptions::default(),
    )
    .unwrap();
    assert_eq!(
        ws.accumulate_moving(&c.inputs, &[StepMotion::Still; 2], |t| targets[t], 1.0),
        Err(SequenceError::Motions {
            steps: 3,
            motions: 2
        })
    );
}
