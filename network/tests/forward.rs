//! Every fast kernel path against the plain reference (`net::reference`):
//! each layer and the whole step on several grids, weights and inputs; long
//! sequences; prediction; weight swapping; the generic layer kernels on the
//! shapes a backward pass needs; and the shape errors.

mod net_support;

use common::grid::{Observation, Occupancy};
use ndarray::{Array1, Array2, Array3, Array4, Axis};
use net_support::*;
use network::forward::{Belief, Network, NetworkError, Workspace};
use network::kernels::{
    Activation, ConvWeights, KernelPath, Kernels, PaddedHwc, WinogradScratch, WinogradWeights,
};
use network::model::Params;
use network::model::ParamsError;
use network::reference::{self, conv2d_same, sigmoid};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

const GRIDS: [(usize, usize); 5] = [(50, 50), (7, 5), (13, 31), (1, 1), (64, 64)];

/// Runs `f(path, network, workspace)` for every path this CPU has.
fn for_each_path(params: &Params, mut f: impl FnMut(KernelPath, &Network, &mut Workspace)) {
    for path in KernelPath::available() {
        let net = Network::new(params, path).expect("valid params");
        let mut ws = Workspace::new(&net);
        f(path, &net, &mut ws);
    }
}

fn assert_close(what: &str, path: KernelPath, diff: f32) {
    assert!(
        diff <= TOLERANCE,
        "{path}: {what} differs from the reference by {diff}"
    );
}

#[test]
fn each_layer_and_the_whole_step_match_the_reference() {
    for (h, w) in GRIDS {
        let g = grid(h, w);
        for (seed, scale) in [(1, 1.0), (2, 1.0), (3, 4.0), (4, 16.0)] {
            let p = params(&g, seed, scale);
            let prev = random_belief(&g, seed + 100);
            let obs = random_observation(&g, seed + 200);
            let want = reference::step(&p, prev.view(), &obs);
            for_each_path(&p, |path, net, ws| {
                // Layer by layer, each fed the reference's input so errors
                // do not compound.
                let mut e = PaddedHwc::zeros(h, w, 8);
                net.encode(ws, &obs, &mut e).unwrap();
                assert_close(
                    "encoder",
                    path,
                    max_abs_diff3(e.to_chw().view(), want.encoded.view()),
                );
                let ref_e = PaddedHwc::from_chw(want.encoded.view());
                let prev_b = Belief::from_chw(prev.view()).unwrap();
                let mut next = Belief::zeros(h, w);
                net.track(ws, &ref_e, &prev_b, &mut next).unwrap();
                assert_close(
                    "tracker",
                    path,
                    max_abs_diff3(next.to_chw().view(), want.belief.view()),
                );
                let ref_b = Belief::from_chw(want.belief.view()).unwrap();
                let mut occ = Occupancy::zeros(&g);
                net.decode(&ref_b, &mut occ).unwrap();
                assert_close(
                    "decoder",
                    path,
                    max_abs_diff2(occ.data.view(), want.occupancy.view()),
                );

                // The whole step, both entry points.
                let mut e2 = PaddedHwc::zeros(h, w, 8);
                let mut next2 = Belief::zeros(h, w);
                let mut occ2 = Occupancy::zeros(&g);
                net.step_into(ws, &prev_b, &obs, &mut e2, &mut next2, &mut occ2)
                    .unwrap();
                assert_close(
                    "step e",
                    path,
                    max_abs_diff3(e2.to_chw().view(), want.encoded.view()),
                );
                assert_close(
                    "step b_t",
                    path,
                    max_abs_diff3(next2.to_chw().view(), want.belief.view()),
                );
                assert_close(
                    "step p_t",
                    path,
                    max_abs_diff2(occ2.data.view(), want.occupancy.view()),
                );
                let mut b = prev_b.clone();
                let mut occ3 = Occupancy::zeros(&g);
                net.step(ws, &mut b, &obs, &mut occ3).unwrap();
                assert_eq!(
                    b.to_chw(),
                    next2.to_chw(),
                    "{path}: step and step_into agree"
                );
                assert_eq!(occ3, occ2, "{path}: step and step_into agree");
            });
        }
    }
}

#[test]
fn every_row_width_matches_the_reference() {
    // Each width selects a different register-blocking plan (strip width
    // and partial last strip); two rows keep the reference cheap.
    for w in 1..=70 {
        let g = grid(2, w);
        let p = params(&g, w as u64, 2.0);
        let prev = random_belief(&g, 7);
        let obs = random_observation(&g, 8);
        let want = reference::step(&p, prev.view(), &obs);
        for_each_path(&p, |path, net, ws| {
            let mut e = PaddedHwc::zeros(2, w, 8);
            let mut next = Belief::zeros(2, w);
            let mut occ = Occupancy::zeros(&g);
            let prev_b = Belief::from_chw(prev.view()).unwrap();
            net.step_into(ws, &prev_b, &obs, &mut e, &mut next, &mut occ)
                .unwrap();
            assert_close(
                &format!("width {w} e"),
                path,
                max_abs_diff3(e.to_chw().view(), want.encoded.view()),
            );
            assert_close(
                &format!("width {w} b_t"),
                path,
                max_abs_diff3(next.to_chw().view(), want.belief.view()),
            );
            assert_close(
                &format!("width {w} p_t"),
                path,
                max_abs_diff2(occ.data.view(), want.occupancy.view()),
            );
        });
    }
}

#[test]
fn a_twenty_step_sequence_matches_reference_run_sequence() {
    for (h, w) in [(50, 50), (13, 31)] {
        let g = grid(h, w);
        let p = params(&g, 11, 2.0);
        // Shown, then blanked frames, as in training.
        let observations: Vec<Observation> = (0..20)
            .map(|t| {
                if t % 10 < 6 {
                    random_observation(&g, 300 + t)
                } else {
                    Observation::empty(&g)
                }
            })
            .collect();
        let want = reference::run_sequence(&p, &observations);
        for_each_path(&p, |path, net, ws| {
            let mut belief = Belief::new(net);
            let mut occ = Occupancy::zeros(&g);
            for (t, (x, p_ref)) in observations.iter().zip(&want).enumerate() {
                net.step(ws, &mut belief, x, &mut occ).unwrap();
                assert_close(
                    &format!("p at step {t}"),
                    path,
                    max_abs_diff2(occ.data.view(), p_ref.data.view()),
                );
            }
        });
    }
}

/// A prediction splits the tracker into the belief's share and the empty
/// frame's constant share (`network::forward`'s "Prediction ahead"), so it
/// matches explicit empty steps and the reference to rounding: ≤ 1e-5 after
/// up to 10 steps, on every path, grid shape and weight scale here.
#[test]
fn predict_matches_explicit_empty_steps_and_the_reference_and_leaves_the_belief_alone() {
    const SHOWN: u64 = 3;
    for ((h, w), scale) in [((50, 50), 1.0), ((13, 31), 4.0), ((7, 5), 16.0)] {
        let g = grid(h, w);
        let p = params(&g, 21, scale);
        let shown: Vec<Observation> = (0..SHOWN)
            .map(|t| random_observation(&g, 400 + t))
            .collect();
        for_each_path(&p, |path, net, ws| {
            let mut belief = Belief::new(net);
            let mut occ = Occupancy::zeros(&g);
            for x in &shown {
                net.step(ws, &mut belief, x, &mut occ).unwrap();
            }
            let before = belief.to_chw();
            for n in [0, 1, 2, 5, 10] {
                let mut predicted = Occupancy::zeros(&g);
                net.predict(ws, &belief, n, &mut predicted).unwrap();
                assert_eq!(
                    belief.to_chw(),
                    before,
                    "{path}: predict({n}) changed the belief"
                );
                let mut explicit = belief.clone();
                let mut occ_explicit = Occupancy::zeros(&g);
                net.decode(&explicit, &mut occ_explicit).unwrap();
                for _ in 0..n {
                    net.step(
                        ws,
                        &mut explicit,
                        &Observation::empty(&g),
                        &mut occ_explicit,
                    )
                    .unwrap();
                }
                assert_close(
                    &format!("{h}x{w} ×{scale}: predict({n}) against explicit empty steps"),
                    path,
                    max_abs_diff2(predicted.data.view(), occ_explicit.data.view()),
                );
                let mut sequence = shown.clone();
                sequence.extend((0..n).map(|_| Observation::empty(&g)));
                let want = reference::run_sequence(&p, &sequence);
                assert_close(
                    &format!("{h}x{w} ×{scale}: predict({n}) against the reference"),
                    path,
                    max_abs_diff2(predicted.data.view(), want.last().unwrap().data.view()),
                );
                // Advancing in place is the belief the prediction decodes.
                let mut advanced = belief.clone();
                net.advance_empty(ws, &mut advanced, n).unwrap();
                let mut occ_advanced = Occupancy::zeros(&g);
                net.decode(&advanced, &mut occ_advanced).unwrap();
                assert_eq!(
                    occ_advanced, predicted,
                    "{path}: advance_empty({n}) then decode differs from predict({n})"
                );
                assert_close(
                    &format!("{h}x{w} ×{scale}: advance_empty({n}) against explicit empty steps"),
                    path,
                    max_abs_diff3(advanced.to_chw().view(), explicit.to_chw().view()),
                );
            }
        });
    }
}

/// The empty frame's share follows swapped weights: a prediction after
/// `set_params` is a fresh network's.
#[test]
fn predict_after_set_params_equals_a_fresh_network() {
    let g = grid(13, 31);
    let (old, new) = (params(&g, 41, 1.0), params(&g, 42, 3.0));
    for path in KernelPath::available() {
        let mut swapped = Network::new(&old, path).unwrap();
        swapped.set_params(&new).unwrap();
        let fresh = Network::new(&new, path).unwrap();
        let belief = Belief::new(&fresh);
        let (mut a, mut b) = (Occupancy::zeros(&g), Occupancy::zeros(&g));
        swapped
            .predict(&mut Workspace::new(&swapped), &belief, 4, &mut a)
            .unwrap();
        fresh
            .predict(&mut Workspace::new(&fresh), &belief, 4, &mut b)
            .unwrap();
        assert_eq!(a, b, "{path}");
    }
}

#[test]
fn set_params_then_step_equals_a_fresh_network() {
    let g = grid(13, 31);
    let (old, new) = (params(&g, 31, 1.0), params(&g, 32, 3.0));
    let obs = random_observation(&g, 33);
    for path in KernelPath::available() {
        let mut swapped = Network::new(&old, path).unwrap();
        let mut ws = Workspace::new(&swapped);
        let mut belief = Belief::new(&swapped);
        let mut occ = Occupancy::zeros(&g);
        swapped.step(&mut ws, &mut belief, &obs, &mut occ).unwrap();
        swapped.set_params(&new).unwrap();
        belief.reset_to_initial(&swapped).unwrap();
        swapped.step(&mut ws, &mut belief, &obs, &mut occ).unwrap();

        let fresh = Network::new(&new, path).unwrap();
        let mut ws2 = Workspace::new(&fresh);
        let mut belief2 = Belief::new(&fresh);
        let mut occ2 = Occupancy::zeros(&g);
        fresh.step(&mut ws2, &mut belief2, &obs, &mut occ2).unwrap();
        assert_eq!(occ, occ2, "{path}");
        assert_eq!(belief.to_chw(), belief2.to_chw(), "{path}");
    }
}

#[test]
fn saturated_pre_activations_stay_finite_and_exact() {
    // Biases of ±(150..300) push every pre-activation into the hundreds: σ
    // must clamp instead of producing inf/NaN and still equal the
    // reference's 0 or 1. (Huge *weights* would not test this: their f32
    // sums are so ill-conditioned that the reference itself is off by more
    // than the tolerance.)
    let g = grid(9, 11);
    let mut p = params(&g, 41, 1.0);
    let mut rng = Pcg64Mcg::seed_from_u64(41);
    for bias in [
        &mut p.encoder_bias,
        &mut p.tracker_bias,
        &mut p.decoder_bias,
    ] {
        bias.mapv_inplace(|_| {
            let m = rng.random_range(150.0..300.0);
            if rng.random_bool(0.5) { m } else { -m }
        });
    }
    let prev = random_belief(&g, 42);
    let obs = random_observation(&g, 43);
    let want = reference::step(&p, prev.view(), &obs);
    for_each_path(&p, |path, net, ws| {
        let mut e = PaddedHwc::zeros(9, 11, 8);
        let mut next = Belief::zeros(9, 11);
        let mut occ = Occupancy::zeros(&g);
        let prev_b = Belief::from_chw(prev.view()).unwrap();
        net.step_into(ws, &prev_b, &obs, &mut e, &mut next, &mut occ)
            .unwrap();
        assert!(next.to_chw().iter().all(|v| v.is_finite()), "{path}");
        assert_close(
            "saturated e",
            path,
            max_abs_diff3(e.to_chw().view(), want.encoded.view()),
        );
        assert_close(
            "saturated b_t",
            path,
            max_abs_diff3(next.to_chw().view(), want.belief.view()),
        );
        assert_close(
            "saturated p",
            path,
            max_abs_diff2(occ.data.view(), want.occupancy.view()),
        );
    });
}

/// True if every value outside the interior (border and slack) is zero.
fn border_is_zero(buf: &PaddedHwc) -> bool {
    let (h, w, c) = buf.dim();
    let data = buf.as_slice();
    (0..data.len()).all(|i| {
        let (py, px) = ((i / c) / buf.padded_width(), (i / c) % buf.padded_width());
        let interior = (3..h + 3).contains(&py) && (3..w + 3).contains(&px);
        interior || data[i] == 0.0
    })
}

fn random_conv(oc: usize, ic: usize, k: usize, seed: u64) -> (Array4<f32>, Array1<f32>) {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let bound = 1.0 / ((ic * k * k) as f32).sqrt();
    (
        Array4::from_shape_simple_fn((oc, ic, k, k), || rng.random_range(-bound..bound)),
        Array1::from_shape_simple_fn(oc, || rng.random_range(-bound..bound)),
    )
}

fn random_input(c: usize, h: usize, w: usize, seed: u64) -> Array3<f32> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    Array3::from_shape_simple_fn((c, h, w), || rng.random_range(-1.0..1.0))
}

#[test]
fn the_generic_conv_handles_the_shapes_a_backward_pass_needs() {
    // (segments, out channels, kernel, activation): the transposed tracker
    // (16 → 24, 5×5, linear), odd channel counts (run-time channel loop),
    // mixed 16/8 output blocks, small kernels.
    let cases: [(&[usize], usize, usize, Activation); 6] = [
        (&[16], 24, 5, Activation::Identity),
        (&[3, 5], 16, 7, Activation::Sigmoid),
        (&[1], 16, 7, Activation::Identity),
        (&[8, 16], 40, 3, Activation::Sigmoid),
        (&[24], 8, 1, Activation::Identity),
        (&[2], 8, 7, Activation::Sigmoid),
    ];
    for (h, w) in [(11, 27), (1, 1), (4, 50)] {
        for (i, &(segments, oc, k, act)) in cases.iter().enumerate() {
            let ic: usize = segments.iter().sum();
            let (wt, b) = random_conv(oc, ic, k, i as u64);
            let x = random_input(ic, h, w, 50 + i as u64);
            let mut want = conv2d_same(x.view(), wt.view(), b.view());
            if act == Activation::Sigmoid {
                want.mapv_inplace(sigmoid);
            }
            let packed = ConvWeights::new(wt.view(), Some(b.view()), segments);
            let mut first = 0;
            let bufs: Vec<PaddedHwc> = segments
                .iter()
                .map(|&c| {
                    let part = x.slice_axis(Axis(0), (first..first + c).into());
                    first += c;
                    PaddedHwc::from_chw(part)
                })
                .collect();
            let inputs: Vec<&PaddedHwc> = bufs.iter().collect();
            for path in KernelPath::available() {
                let mut out = PaddedHwc::zeros(h, w, oc);
                Kernels::new(path)
                    .unwrap()
                    .conv(&packed, &inputs, &mut out, act);
                assert_close(
                    &format!("conv {segments:?}→{oc} k{k} on {h}x{w}"),
                    path,
                    max_abs_diff3(out.to_chw().view(), want.view()),
                );
                assert!(border_is_zero(&out), "{path}: the border was written");
            }
        }
    }
}

/// Splits `[C, H, W]` into padded buffers of `segments[i]` channels.
fn split(x: &Array3<f32>, segments: &[usize]) -> Vec<PaddedHwc> {
    let mut first = 0;
    segments
        .iter()
        .map(|&c| {
            let part = x.slice_axis(Axis(0), (first..first + c).into());
            first += c;
            PaddedHwc::from_chw(part)
        })
        .collect()
}

#[test]
fn the_winograd_conv_matches_the_reference_for_every_width() {
    // The tracker's shape (8 + 16 → 16), the transposed tracker (16 → 24:
    // a 16- and an 8-channel block), and an odd channel count; weights up to
    // 16× init scale; every width from 1 to 70 (tile counts and partial
    // tiles and strips).
    let cases: [(&[usize], usize, f32, Activation); 4] = [
        (&[8, 16], 16, 1.0, Activation::Sigmoid),
        (&[8, 16], 16, 16.0, Activation::Identity),
        (&[16], 24, 4.0, Activation::Identity),
        (&[3], 8, 1.0, Activation::Sigmoid),
    ];
    for (i, &(segments, oc, scale, act)) in cases.iter().enumerate() {
        let ic: usize = segments.iter().sum();
        let (mut wt, mut b) = random_conv(oc, ic, 5, 70 + i as u64);
        wt *= scale;
        b *= scale;
        let packed = WinogradWeights::new(wt.view(), Some(b.view()), segments);
        for w in (1..=70).chain([128]) {
            let h = if w == 128 { 6 } else { 3 };
            let mut rng = Pcg64Mcg::seed_from_u64(w as u64);
            // Activation-like inputs in 0..1, as the tracker sees.
            let x = Array3::from_shape_simple_fn((ic, h, w), || rng.random_range(0.0..1.0));
            let mut want = conv2d_same(x.view(), wt.view(), b.view());
            if act == Activation::Sigmoid {
                want.mapv_inplace(sigmoid);
            }
            let bufs = split(&x, segments);
            let inputs: Vec<&PaddedHwc> = bufs.iter().collect();
            for path in KernelPath::available() {
                let mut out = PaddedHwc::zeros(h, w, oc);
                let mut scratch = WinogradScratch::new(&packed, w);
                Kernels::new(path).unwrap().conv5x5_winograd(
                    &packed,
                    &inputs,
                    &mut out,
                    act,
                    &mut scratch,
                );
                // Pre-activations (Identity) get the slope-free bound 4e-5;
                // sigmoid outputs the 1e-5 one.
                let tol = if act == Activation::Identity {
                    4.0 * TOLERANCE
                } else {
                    TOLERANCE
                };
                let diff = max_abs_diff3(out.to_chw().view(), want.view());
                assert!(
                    diff <= tol,
                    "{path}: winograd {segments:?}→{oc} ×{scale} width {w}: {diff}"
                );
                assert!(border_is_zero(&out), "{path}: the border was written");
            }
        }
    }
}

/// `conv5x5_winograd_add` adds its map to the pre-activation on every
/// path, for every width (tiles, partial tiles and strips), before the
/// activation.
#[test]
fn the_winograd_conv_with_an_addend_matches_the_reference() {
    let (wt, b) = random_conv(16, 16, 5, 90);
    let packed = WinogradWeights::new(wt.view(), Some(b.view()), &[16]);
    for w in (1..=70).chain([128]) {
        let h = 3;
        let mut rng = Pcg64Mcg::seed_from_u64(500 + w as u64);
        let x = Array3::from_shape_simple_fn((16, h, w), || rng.random_range(0.0..1.0));
        let add = Array3::from_shape_simple_fn((16, h, w), || rng.random_range(-3.0..3.0));
        let want = (conv2d_same(x.view(), wt.view(), b.view()) + &add).mapv(sigmoid);
        let (input, addend) = (
            PaddedHwc::from_chw(x.view()),
            PaddedHwc::from_chw(add.view()),
        );
        for path in KernelPath::available() {
            let mut out = PaddedHwc::zeros(h, w, 16);
            let mut scratch = WinogradScratch::new(&packed, w);
            Kernels::new(path).unwrap().conv5x5_winograd_add(
                &packed,
                &[&input],
                &addend,
                &mut out,
                Activation::Sigmoid,
                &mut scratch,
            );
            let diff = max_abs_diff3(out.to_chw().view(), want.view());
            assert!(
                diff <= TOLERANCE,
                "{path}: winograd + addend width {w}: {diff}"
            );
            assert!(border_is_zero(&out), "{path}: the border was written");
        }
    }
}

#[test]
fn conv_to_plane_handles_any_input_channel_count() {
    for (c, k) in [(16, 7), (16, 5), (5, 7), (1, 3)] {
        let (wt, b) = random_conv(1, c, k, c as u64);
        let x = random_input(c, 9, 37, 60);
        let want = conv2d_same(x.view(), wt.view(), b.view()).index_axis_move(Axis(0), 0);
        let packed = ConvWeights::new(wt.view(), Some(b.view()), &[c]);
        let input = PaddedHwc::from_chw(x.view());
        for path in KernelPath::available() {
            let mut out = Array2::<f32>::zeros((9, 37));
            Kernels::new(path).unwrap().conv_to_plane(
                &packed,
                &input,
                out.as_slice_mut().unwrap(),
                Activation::Identity,
            );
            assert_close(
                &format!("plane c{c} k{k}"),
                path,
                max_abs_diff2(out.view(), want.view()),
            );
        }
    }
}

#[test]
fn mismatched_shapes_are_errors_not_panics() {
    let g = grid(10, 12);
    let p = params(&g, 1, 1.0);
    let net = Network::with_best_path(&p).unwrap();
    let mut ws = Workspace::new(&net);
    let mut belief = Belief::new(&net);
    let mut occ = Occupancy::zeros(&g);
    let wrong = grid(12, 10);
    let err = net
        .step(&mut ws, &mut belief, &Observation::empty(&wrong), &mut occ)
        .unwrap_err();
    assert_eq!(err.what, "observation");
    assert!(
        err.to_string()
            .starts_with("Unable to run the network since the observation")
    );
    let err = net
        .step(
            &mut ws,
            &mut belief,
            &Observation::empty(&g),
            &mut Occupancy::zeros(&wrong),
        )
        .unwrap_err();
    assert_eq!(err.what, "occupancy");
    let mut other = Belief::zeros(3, 3);
    assert_eq!(
        net.predict(&mut ws, &other, 2, &mut occ).unwrap_err().what,
        "belief"
    );
    assert_eq!(
        net.advance_empty(&mut ws, &mut other, 2).unwrap_err().what,
        "belief"
    );
    assert_eq!(other.reset_to_initial(&net).unwrap_err().what, "belief");
    assert!(Belief::from_chw(Array3::zeros((15, 10, 12)).view()).is_err());

    let mut swapped = Network::with_best_path(&p).unwrap();
    let before = {
        let mut o = Occupancy::zeros(&g);
        swapped
            .step(
                &mut ws,
                &mut Belief::new(&swapped),
                &Observation::empty(&g),
                &mut o,
            )
            .unwrap();
        o
    };
    assert!(matches!(
        swapped.set_params(&params(&wrong, 1, 1.0)),
        Err(NetworkError::GridChanged { .. })
    ));
    let mut bad = p.clone();
    bad.tracker_bias = Array1::zeros(15);
    assert!(matches!(
        swapped.set_params(&bad),
        Err(NetworkError::Params(ParamsError::WrongShape {
            name: "tracker.bias",
            ..
        }))
    ));
    let mut after = Occupancy::zeros(&g);
    swapped
        .step(
            &mut ws,
            &mut Belief::new(&swapped),
            &Observation::empty(&g),
            &mut after,
        )
        .unwrap();
    assert_eq!(before, after, "a refused set_params keeps the old weights");
}
