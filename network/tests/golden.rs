//! An independent numerical check: fixtures computed by NumPy in float64
//! (`tests/golden/gen_golden.py`, its own convolution) must match both the
//! reference and every fast kernel path to ≤ 1e-5 on e, b_t and p_t.

mod net_support;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use common::grid::{Observation, Occupancy};
use ndarray::{Array1, Array3, Array4, ArrayD, Axis, IxDyn};
use net_support::{TOLERANCE, max_abs_diff2, max_abs_diff3};
use network::forward::{Belief, Network, Workspace};
use network::kernels::{KernelPath, PaddedHwc};
use network::model::Params;
use network::reference;

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Every tensor listed in `manifest.txt` ("name file dims...").
fn load_fixtures() -> HashMap<String, ArrayD<f32>> {
    let dir = golden_dir();
    let manifest = std::fs::read_to_string(dir.join("manifest.txt")).expect("manifest.txt");
    manifest
        .lines()
        .map(|line| {
            let mut fields = line.split_whitespace();
            let name = fields.next().expect("name").to_owned();
            let file = fields.next().expect("file");
            let shape: Vec<usize> = fields.map(|d| d.parse().expect("dimension")).collect();
            let bytes = std::fs::read(dir.join(file)).expect("fixture file");
            let values: Vec<f32> = bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect();
            let array = ArrayD::from_shape_vec(IxDyn(&shape), values).expect("size matches shape");
            (name, array)
        })
        .collect()
}

fn dim4(a: &ArrayD<f32>) -> Array4<f32> {
    a.clone().into_dimensionality().unwrap()
}
fn dim3(a: &ArrayD<f32>) -> Array3<f32> {
    a.clone().into_dimensionality().unwrap()
}
fn dim1(a: &ArrayD<f32>) -> Array1<f32> {
    a.clone().into_dimensionality().unwrap()
}

struct Golden {
    params: Params,
    observations: Vec<Observation>,
    encoded: ArrayD<f32>,
    belief: ArrayD<f32>,
    occupancy: ArrayD<f32>,
}

fn golden() -> Golden {
    let f = load_fixtures();
    let params = Params {
        encoder_weight: dim4(&f["encoder.weight"]),
        encoder_bias: dim1(&f["encoder.bias"]),
        tracker_weight: dim4(&f["tracker.weight"]),
        tracker_bias: dim1(&f["tracker.bias"]),
        decoder_weight: dim4(&f["decoder.weight"]),
        decoder_bias: dim1(&f["decoder.bias"]),
        initial_belief: dim3(&f["initial_belief"]),
    };
    let observations = f["observations"]
        .axis_iter(Axis(0))
        .map(|x| Observation {
            data: x.to_owned().into_dimensionality().unwrap(),
        })
        .collect();
    Golden {
        params,
        observations,
        encoded: f["encoded"].clone(),
        belief: f["belief"].clone(),
        occupancy: f["occupancy"].clone(),
    }
}

#[test]
fn the_fixtures_are_what_the_manifest_says() {
    let g = golden();
    assert_eq!(g.params.grid_size(), (12, 9));
    assert_eq!(g.observations.len(), 3);
    assert_eq!(g.belief.shape(), &[3, 16, 12, 9]);
    // Not degenerate: outputs span the sigmoid, and the last frame is blank.
    let (lo, hi) = g
        .belief
        .iter()
        .fold((1.0f32, 0.0f32), |(l, h), &v| (l.min(v), h.max(v)));
    assert!(lo < 0.1 && hi > 0.9, "belief range {lo}..{hi}");
    assert!(g.observations[2].data.iter().all(|&v| v == 0.0));
}

#[test]
fn the_reference_matches_numpy() {
    let g = golden();
    let mut belief = g.params.initial_belief.clone();
    for (t, x) in g.observations.iter().enumerate() {
        let a = reference::step(&g.params, belief.view(), x);
        let want_e = g
            .encoded
            .index_axis(Axis(0), t)
            .into_dimensionality()
            .unwrap();
        let want_b = g
            .belief
            .index_axis(Axis(0), t)
            .into_dimensionality()
            .unwrap();
        let want_p = g
            .occupancy
            .index_axis(Axis(0), t)
            .into_dimensionality()
            .unwrap();
        assert!(
            max_abs_diff3(a.encoded.view(), want_e) <= TOLERANCE,
            "e at {t}"
        );
        assert!(
            max_abs_diff3(a.belief.view(), want_b) <= TOLERANCE,
            "b at {t}"
        );
        assert!(
            max_abs_diff2(a.occupancy.view(), want_p) <= TOLERANCE,
            "p at {t}"
        );
        belief = a.belief;
    }
}

#[test]
fn every_kernel_path_matches_numpy() {
    let g = golden();
    for path in KernelPath::available() {
        let net = Network::new(&g.params, path).unwrap();
        let mut ws = Workspace::new(&net);
        let mut prev = Belief::new(&net);
        let mut next = Belief::zeros(12, 9);
        let mut e = PaddedHwc::zeros(12, 9, 8);
        let mut occ = Occupancy {
            data: ndarray::Array2::zeros((12, 9)),
        };
        for (t, x) in g.observations.iter().enumerate() {
            net.step_into(&mut ws, &prev, x, &mut e, &mut next, &mut occ)
                .unwrap();
            let want_e = g
                .encoded
                .index_axis(Axis(0), t)
                .into_dimensionality()
                .unwrap();
            let want_b = g
                .belief
                .index_axis(Axis(0), t)
                .into_dimensionality()
                .unwrap();
            let want_p = g
                .occupancy
                .index_axis(Axis(0), t)
                .into_dimensionality()
                .unwrap();
            let de = max_abs_diff3(e.to_chw().view(), want_e);
            let db = max_abs_diff3(next.to_chw().view(), want_b);
            let dp = max_abs_diff2(occ.data.view(), want_p);
            assert!(
                de <= TOLERANCE && db <= TOLERANCE && dp <= TOLERANCE,
                "{path} step {t}: e {de}, b {db}, p {dp}"
            );
            std::mem::swap(&mut prev, &mut next);
        }
    }
}
