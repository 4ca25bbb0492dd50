//! The largest absolute difference between each kernel path and the plain
//! reference on `e`, `b_t` and `p_t` of one step on the 50×50 grid, over
//! several seeds and weight scales (the tests assert ≤ 1e-5; this shows
//! the margin).
//!
//! `cargo run --release -p common --example kernel_accuracy`

use common::geometry::GridSpec;
use common::grid::{OCCUPIED, Observation, Occupancy, VISIBLE};
use ndarray::{Array3, ArrayView3, Zip};
use network::forward::{Belief, Network, Workspace};
use network::kernels::{KernelPath, PaddedHwc};
use network::model::Params;
use network::reference;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

fn max_abs_diff(a: ArrayView3<f32>, b: ArrayView3<f32>) -> f32 {
    let mut worst = 0.0f32;
    Zip::from(a)
        .and(b)
        .for_each(|x, y| worst = worst.max((x - y).abs()));
    worst
}

fn main() {
    let grid = GridSpec::default();
    for scale in [1.0f32, 4.0, 16.0] {
        let mut worst = vec![[0.0f32; 3]; KernelPath::available().len()];
        for seed in 0..4 {
            let mut rng = Pcg64Mcg::seed_from_u64(seed);
            let mut params = Params::init(&grid, seed);
            for t in params.tensors_mut().into_iter().take(6) {
                t.iter_mut().for_each(|v| *v *= scale);
            }
            let prev = Array3::from_shape_simple_fn((16, 50, 50), || rng.random_range(0.0..1.0));
            let mut obs = Observation::empty(&grid);
            for y in 0..50 {
                for x in 0..50 {
                    if rng.random_bool(0.6) {
                        obs.data[[VISIBLE, y, x]] = 1.0;
                        obs.data[[OCCUPIED, y, x]] = f32::from(rng.random_bool(0.2));
                    }
                }
            }
            let want = reference::step(&params, prev.view(), &obs);
            for (w, path) in worst.iter_mut().zip(KernelPath::available()) {
                let net = Network::new(&params, path).expect("valid params");
                let mut ws = Workspace::new(&net);
                let prev_b = Belief::from_chw(prev.view()).expect("16 channels");
                let (mut e, mut next) = (PaddedHwc::zeros(50, 50, 8), Belief::zeros(50, 50));
                let mut occ = Occupancy::zeros(&grid);
                net.step_into(&mut ws, &prev_b, &obs, &mut e, &mut next, &mut occ)
                    .expect("shapes match");
                let p = occ.data.view().insert_axis(ndarray::Axis(0));
                let p_ref = want.occupancy.view().insert_axis(ndarray::Axis(0));
                let d = [
                    max_abs_diff(e.to_chw().view(), want.encoded.view()),
                    max_abs_diff(next.to_chw().view(), want.belief.view()),
                    max_abs_diff(p, p_ref),
                ];
                for (w, d) in w.iter_mut().zip(d) {
                    *w = w.max(d);
                }
            }
        }
        for (w, path) in worst.iter().zip(KernelPath::available()) {
            println!(
                "weights x{scale:<4} {path:>8}: max |Δe| {:.1e}  max |Δb_t| {:.1e}  max |Δp_t| {:.1e}",
                w[0], w[1], w[2]
            );
        }
    }
}
