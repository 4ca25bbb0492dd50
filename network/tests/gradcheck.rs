//! Gradient check of the reference back-propagation through time against
//! central finite differences of an independent, test-only `f64` forward pass
//! and loss.
//!
//! Why `f64` for the differences: in `f32` a central difference with step `h`
//! has a rounding error of about `ε_f32·|L|/h ≈ 1e-7·0.7/1e-3 ≈ 1e-4` — as
//! large as the gradients being checked (they carry the `1/(T·H·W)` scale).
//! In `f64` with `h = 1e-5` the rounding error is `≈ 1e-16·0.7/1e-5 ≈ 1e-11`
//! and the truncation error `≈ h²·|L'''|/6 ≈ 1e-11`, both negligible, so the
//! comparison measures only the error of the analytic `f32` gradient.

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, VISIBLE};
use glam::{DAffine2, DVec2};
use network::backward::BackwardOptions;
use network::backward::reference::{moving_sequence_gradient, sequence_gradient, sequence_loss};
use network::loss::StepTarget;
use network::model::{
    BELIEF_CHANNELS, DECODER_KERNEL, ENCODER_KERNEL, INPUT_CHANNELS, Params, TENSOR_NAMES,
    TRACKER_INPUT_CHANNELS, TRACKER_KERNEL,
};
use network::warp::{PoseJump, SensorMotion, StepMotion};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

const H: usize = 6;
const W: usize = 7;
const T: usize = 4;

/// `conv2d_same` in `f64` on flat CHW buffers (test-only, written
/// independently of `network::reference`).
fn conv64(input: &[f64], cin: usize, weight: &[f64], bias: &[f64], k: usize) -> Vec<f64> {
    let cout = bias.len();
    let pad = (k / 2) as isize;
    let mut out = vec![0.0; cout * H * W];
    for o in 0..cout {
        for y in 0..H {
            for x in 0..W {
                let mut acc = bias[o];
                for i in 0..cin {
                    for ky in 0..k {
                        for kx in 0..k {
                            let iy = y as isize + ky as isize - pad;
                            let ix = x as isize + kx as isize - pad;
                            if (0..H as isize).contains(&iy) && (0..W as isize).contains(&ix) {
                                acc += weight[((o * cin + i) * k + ky) * k + kx]
                                    * input[(i * H + iy as usize) * W + ix as usize];
                            }
                        }
                    }
                }
                out[(o * H + y) * W + x] = acc;
            }
        }
    }
    out
}

fn sigmoid64(v: f64) -> f64 {
    1.0 / (1.0 + (-v).exp())
}

/// The belief `prev` (`[C, H, W]`) resampled by `motion`: output cell
/// `(r, c)` is the bilinear interpolation at `cell_prev_from_cell_now ·
/// (r, c)`, a corner off the grid reading `b0` at `(r, c)` instead.
fn warp64(motion: &SensorMotion, prev: &[f64], b0: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; prev.len()];
    let t = motion.cell_prev_from_cell_now();
    for r in 0..H {
        for c in 0..W {
            let p = t.transform_point2(DVec2::new(r as f64, c as f64));
            let (r0, c0) = (p.x.floor(), p.y.floor());
            let (fr, fc) = (p.x - r0, p.y - c0);
            for (dr, dc, weight) in [
                (0.0, 0.0, (1.0 - fr) * (1.0 - fc)),
                (0.0, 1.0, (1.0 - fr) * fc),
                (1.0, 0.0, fr * (1.0 - fc)),
                (1.0, 1.0, fr * fc),
            ] {
                let (sr, sc) = (r0 + dr, c0 + dc);
                let on_grid = sr >= 0.0 && sc >= 0.0 && sr < H as f64 && sc < W as f64;
                for ch in 0..BELIEF_CHANNELS {
                    let v = if on_grid {
                        prev[(ch * H + sr as usize) * W + sc as usize]
                    } else {
                        b0[(ch * H + r) * W + c]
                    };
                    out[(ch * H + r) * W + c] += weight * v;
                }
            }
        }
    }
    out
}

/// The sequence loss `Σ_t Σ_cells w·BCE / (T·H·W)` in `f64`; `tensors` in
/// `TENSOR_NAMES` order, `targets[t] = (y, w)`; before step `t` the belief
/// undergoes `motions[t]` (none: a stationary scanner).
fn loss64(
    tensors: &[Vec<f64>],
    inputs: &[Vec<f64>],
    targets: &[(Vec<f64>, Vec<f64>)],
    motions: &[StepMotion],
) -> f64 {
    let [ew, eb, tw, tb, dw, db, b0] = tensors else {
        panic!("seven tensors")
    };
    let mut belief = b0.clone();
    let mut total = 0.0;
    for (t, (x, (y, wt))) in inputs.iter().zip(targets).enumerate() {
        match motions.get(t) {
            None | Some(StepMotion::Still) => {}
            Some(StepMotion::Moved(m)) => belief = warp64(m, &belief, b0),
            Some(StepMotion::Jumped(_)) => belief.clone_from(b0),
        }
        let mut tracker_input: Vec<f64> = conv64(x, INPUT_CHANNELS, ew, eb, ENCODER_KERNEL)
            .into_iter()
            .map(sigmoid64)
            .collect();
        tracker_input.extend_from_slice(&belief);
        belief = conv64(
            &tracker_input,
            TRACKER_INPUT_CHANNELS,
            tw,
            tb,
            TRACKER_KERNEL,
        )
        .into_iter()
        .map(sigmoid64)
        .collect();
        let z = conv64(&belief, BELIEF_CHANNELS, dw, db, DECODER_KERNEL);
        for c in 0..H * W {
            total += wt[c] * (z[c].max(0.0) - z[c] * y[c] + (-z[c].abs()).exp().ln_1p());
        }
    }
    total / (T * H * W) as f64
}

struct Problem {
    params: Params,
    /// Raw (un-dropped) observations: the targets.
    raw: Vec<Observation>,
    /// Dropped-out observations: the network's inputs.
    inputs: Vec<Observation>,
}

/// Random weights (PyTorch's init), a random initial belief, random binary
/// observations (occupied ⇒ visible) and a dropout pattern with a fully
/// blanked frame and randomly dropped cells in the others.
fn problem(seed: u64) -> Problem {
    let grid = GridSpec {
        width: W,
        height: H,
        robot_row: H - 1,
        robot_col: W / 2,
        ..GridSpec::default()
    };
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut params = Params::init(&grid, seed);
    params
        .initial_belief
        .mapv_inplace(|_| rng.random_range(0.0..1.0));
    let mut raw = Vec::new();
    let mut inputs = Vec::new();
    for t in 0..T {
        let mut obs = Observation::empty(&grid);
        for c in 0..H * W {
            if rng.random_bool(0.7) {
                obs.as_slice_mut()[VISIBLE * H * W + c] = 1.0;
                if rng.random_bool(0.35) {
                    obs.as_slice_mut()[OCCUPIED * H * W + c] = 1.0;
                }
            }
        }
        let mut input = obs.clone();
        for c in 0..H * W {
            if t == 2 || rng.random_bool(0.3) {
                input.as_slice_mut()[VISIBLE * H * W + c] = 0.0;
                input.as_slice_mut()[OCCUPIED * H * W + c] = 0.0;
            }
        }
        raw.push(obs);
        inputs.push(input);
    }
    Problem {
        params,
        raw,
        inputs,
    }
}

fn to64(s: &[f32]) -> Vec<f64> {
    s.iter().map(|&v| f64::from(v)).collect()
}

/// Per group: `max |g − g_fd| / max(max |g|, max |g_fd|)` over the checked
/// entries, and the number of entries checked.
fn check(
    problem: &Problem,
    motions: &[StepMotion],
    options: &BackwardOptions,
    samples_per_group: usize,
) -> Vec<(f64, usize)> {
    let targets: Vec<StepTarget> = problem.raw.iter().map(StepTarget::unsupervised).collect();
    let analytic = if motions.is_empty() {
        sequence_gradient(&problem.params, &problem.inputs, &targets, options)
    } else {
        moving_sequence_gradient(&problem.params, &problem.inputs, motions, &targets, options)
    };
    let inputs64: Vec<Vec<f64>> = problem.inputs.iter().map(|x| to64(x.as_slice())).collect();
    let targets64: Vec<(Vec<f64>, Vec<f64>)> = targets
        .iter()
        .map(|t| (to64(t.target), to64(t.weight.expect("unsupervised"))))
        .collect();
    let mut tensors: Vec<Vec<f64>> = problem.params.tensors().iter().map(|t| to64(t)).collect();
    let loss = loss64(&tensors, &inputs64, &targets64, motions);
    assert!(
        (loss - f64::from(analytic.loss)).abs() < 1e-5 * loss,
        "f32 loss {} vs f64 loss {loss}",
        analytic.loss
    );
    // The loss through the plain forward step (from probabilities) agrees.
    if motions.is_empty() {
        let from_probabilities = sequence_loss(&problem.params, &problem.inputs, &targets);
        assert!((from_probabilities - loss).abs() < 1e-5 * loss);
    }
    let mut rng = Pcg64Mcg::seed_from_u64(99);
    let h = 1e-5;
    let mut out = Vec::new();
    for (group, g) in analytic.gradient.tensors().iter().enumerate() {
        let n = g.len();
        let indices: Vec<usize> = if n <= samples_per_group {
            (0..n).collect()
        } else {
            rand::seq::index::sample(&mut rng, n, samples_per_group).into_vec()
        };
        let (mut max_diff, mut max_mag) = (0.0f64, 0.0f64);
        for &i in &indices {
            let original = tensors[group][i];
            tensors[group][i] = original + h;
            let plus = loss64(&tensors, &inputs64, &targets64, motions);
            tensors[group][i] = original - h;
            let minus = loss64(&tensors, &inputs64, &targets64, motions);
            tensors[group][i] = original;
            let fd = if group == 6 && !options.learn_initial_belief {
                0.0 // b_0 is then a constant, not a parameter.
            } else {
                (plus - minus) / (2.0 * h)
            };
            let a = f64::from(g[i]);
            max_diff = max_diff.max((a - fd).abs());
            max_mag = max_mag.max(a.abs()).max(fd.abs());
        }
        let expect_nonzero = group != 6 || options.learn_initial_belief;
        assert!(
            !expect_nonzero || max_mag > 1e-9,
            "{}: the check is vacuous, all gradients are zero",
            TENSOR_NAMES[group]
        );
        out.push((max_diff / max_mag.max(1e-12), indices.len()));
    }
    out
}

#[test]
fn reference_gradient_matches_finite_differences() {
    let options = BackwardOptions::default();
    for seed in [1, 2] {
        let errors = check(&problem(seed), &[], &options, 120);
        for (name, (err, n)) in TENSOR_NAMES.iter().zip(&errors) {
            println!("seed {seed} {name:16} checked {n:4}  max |g - g_fd| / max |g| = {err:.2e}");
        }
        for (name, (err, _)) in TENSOR_NAMES.iter().zip(&errors) {
            // The analytic gradient is f32: each entry is a sum of a few
            // thousand products accumulated in f32, whose rounding is a few
            // ε_f32 ≈ 6e-8 of the group's scale in practice (measured:
            // ≤ 7e-7). 1e-5 leaves a >10× margin, while any wrong term (an
            // off-by-one tap, a missing recurrence path, a wrong sigmoid
            // derivative) shows up as 1e-2 or more.
            assert!(*err < 1e-5, "seed {seed}: {name} relative error {err:.2e}");
        }
    }
}

#[test]
fn fixed_initial_belief_has_zero_gradient_and_the_rest_still_matches() {
    let options = BackwardOptions {
        learn_initial_belief: false,
    };
    let p = problem(3);
    let errors = check(&p, &[], &options, 40);
    for (name, (err, _)) in TENSOR_NAMES.iter().zip(&errors) {
        assert!(*err < 1e-5, "{name} relative error {err:.2e}");
    }
    let targets: Vec<StepTarget> = p.raw.iter().map(StepTarget::unsupervised).collect();
    let g = sequence_gradient(&p.params, &p.inputs, &targets, &options);
    assert!(g.gradient.initial_belief.iter().all(|&v| v == 0.0));
    assert!(g.gradient.tracker_weight.iter().any(|&v| v != 0.0));
}

/// A turn of `yaw` about the cell `(H − 1, W / 2)` (where the robot sits)
/// followed by a shift of `(dr, dc)` cells, as `cell_prev_from_cell_now`.
fn motion(yaw: f64, dr: f64, dc: f64) -> StepMotion {
    let robot = DVec2::new((H - 1) as f64, (W / 2) as f64);
    let t = DAffine2::from_translation(robot + DVec2::new(dr, dc))
        * DAffine2::from_angle(yaw)
        * DAffine2::from_translation(-robot);
    StepMotion::Moved(SensorMotion::from_cell_transform(t).unwrap())
}

#[test]
fn the_gradient_through_the_ego_motion_warp_matches_finite_differences() {
    // Rotations and sub-cell translations: every output cell blends four
    // source cells, and the cells turned in from beyond the grid's edges
    // read b_0. Step 0 warps b_0 itself (both paths into b_0 at once),
    // step 2 jumps (the belief restarts from b_0), step 3 turns the other
    // way. The moving steps must change the loss, or the check says nothing
    // about them.
    let motions = [
        motion(0.21, 0.37, -0.58),
        motion(-0.33, -0.45, 0.26),
        StepMotion::Jumped(PoseJump {
            distance_m: 9.0,
            yaw_rad: 0.0,
        }),
        motion(0.12, 1.3, 0.71),
    ];
    let options = BackwardOptions::default();
    for seed in [4, 5] {
        let mut p = problem(seed);
        // Larger than PyTorch's init (as in backward_fast.rs), so that the
        // sigmoids leave their linear range and the recurrence — what the
        // warp acts on — carries real signal.
        for t in p.params.tensors_mut().into_iter().take(6) {
            t.iter_mut().for_each(|v| *v *= 3.0);
        }
        let targets: Vec<StepTarget> = p.raw.iter().map(StepTarget::unsupervised).collect();
        let still = sequence_gradient(&p.params, &p.inputs, &targets, &options);
        let moving = moving_sequence_gradient(&p.params, &p.inputs, &motions, &targets, &options);
        assert!(
            (still.loss - moving.loss).abs() > 1e-4 * still.loss,
            "the motions leave the loss at {} ({})",
            still.loss,
            moving.loss
        );
        let errors = check(&p, &motions, &options, 120);
        for (name, (err, n)) in TENSOR_NAMES.iter().zip(&errors) {
            println!(
                "moving seed {seed} {name:16} checked {n:4}  max |g - g_fd| / max |g| = {err:.2e}"
            );
        }
        for (name, (err, _)) in TENSOR_NAMES.iter().zip(&errors) {
            // As for the stationary network: the warp adds a four-term f32
            // blend per cell, well inside the margin.
            assert!(
                *err < 1e-5,
                "moving seed {seed}: {name} relative error {err:.2e}"
            );
        }
    }
}
