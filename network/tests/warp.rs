//! The ego-motion warp of the belief: every kernel path against the `f64`
//! reference on random grids and motions, the exact cases (identity,
//! whole-cell shifts, quarter turns, cells entering the grid), the adjoint
//! (dot-product identity, finite differences, against the reference) and
//! the absence of allocations.

mod net_support;

use common::geometry::GridSpec;
use glam::{DAffine2, DVec2};
use ndarray::Array3;
use net_support::{TOLERANCE, max_abs_diff3, random_belief};
use network::kernels::{KernelPath, Kernels, PaddedHwc};
use network::warp::{OdometryPose, SensorMotion, WarpPlan, reference};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use test_support::allocations_during;

// Counts allocator calls for `allocations_during`.
test_support::count_allocations!();

fn grid(
    height: usize,
    width: usize,
    resolution: f32,
    robot_row: usize,
    robot_col: usize,
) -> GridSpec {
    let g = GridSpec {
        width,
        height,
        resolution,
        robot_row,
        robot_col,
    };
    g.validate().unwrap();
    g
}

/// Grids of several shapes: the paper's, the 80×80 of the people model, and
/// odd sizes whose widths are not a multiple of any vector width.
fn grids() -> Vec<GridSpec> {
    vec![
        grid(50, 50, 1.0, 45, 25),
        grid(80, 80, 0.25, 40, 40),
        grid(13, 7, 0.5, 6, 3),
        grid(9, 17, 0.2, 8, 0),
    ]
}

fn random_tensor(channels: usize, g: &GridSpec, seed: u64) -> Array3<f32> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    Array3::from_shape_simple_fn((channels, g.height, g.width), || rng.random_range(0.0..1.0))
}

fn buffer(chw: &Array3<f32>) -> PaddedHwc {
    PaddedHwc::from_chw(chw.view())
}

/// A random motion of up to a few cells and half a radian.
fn random_motion(g: &GridSpec, rng: &mut Pcg64Mcg) -> SensorMotion {
    let reach = 4.0 * f64::from(g.resolution);
    let prev = OdometryPose {
        x: rng.random_range(-20.0..20.0),
        y: rng.random_range(-20.0..20.0),
        yaw: rng.random_range(-3.0..3.0),
    };
    let now = OdometryPose {
        x: prev.x + rng.random_range(-reach..reach),
        y: prev.y + rng.random_range(-reach..reach),
        yaw: prev.yaw + rng.random_range(-0.5..0.5),
    };
    SensorMotion::from_poses(g, &prev, &now).unwrap()
}

fn plan_for(g: &GridSpec, motion: &SensorMotion) -> WarpPlan {
    let mut plan = WarpPlan::new(g.height, g.width);
    plan.set(motion);
    plan
}

/// The fast warp of `src` on `path`, as a `[C, H, W]` tensor.
fn fast_warp(
    path: KernelPath,
    plan: &WarpPlan,
    src: &Array3<f32>,
    initial: &Array3<f32>,
) -> Array3<f32> {
    let (c, h, w) = src.dim();
    let mut dst = PaddedHwc::zeros(h, w, c);
    plan.warp(
        Kernels::new(path).unwrap(),
        &buffer(src),
        &buffer(initial),
        &mut dst,
    );
    assert_border_zero(&dst);
    dst.to_chw()
}

/// The fast adjoint on `path`: `(grad_src, grad_initial)`.
fn fast_adjoint(
    path: KernelPath,
    plan: &WarpPlan,
    grad: &Array3<f32>,
) -> (Array3<f32>, Array3<f32>) {
    let (c, h, w) = grad.dim();
    // Garbage in `grad_src` must be overwritten; `grad_initial` accumulates.
    let mut grad_src = buffer(&Array3::from_elem((c, h, w), 7.0));
    let mut grad_initial = buffer(&Array3::from_elem((c, h, w), 0.5));
    plan.warp_adjoint(
        Kernels::new(path).unwrap(),
        &buffer(grad),
        &mut grad_src,
        Some(&mut grad_initial),
    );
    assert_border_zero(&grad_src);
    (grad_src.to_chw(), grad_initial.to_chw() - 0.5)
}

/// The border and slack of a buffer the kernels wrote are still zero.
fn assert_border_zero(buf: &PaddedHwc) {
    let (h, w, c) = buf.dim();
    let mut outside = buf.as_slice().to_vec();
    for y in 0..h {
        outside[buf.offset(y, 0)..][..w * c].fill(0.0);
    }
    assert!(
        outside.iter().all(|&v| v == 0.0),
        "a kernel wrote outside the grid's interior"
    );
}

fn bits(a: &Array3<f32>) -> Vec<u32> {
    a.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn every_path_matches_the_reference_on_random_motions() {
    let mut rng = Pcg64Mcg::seed_from_u64(11);
    for g in grids() {
        // 16: the belief; 8 and 24: other vector blocks; 3: the portable fallback.
        for channels in [16, 8, 24, 3] {
            for trial in 0..4 {
                let motion = random_motion(&g, &mut rng);
                let plan = plan_for(&g, &motion);
                assert!(!plan.is_identity());
                let src = random_tensor(channels, &g, 100 + trial);
                let initial = random_tensor(channels, &g, 200 + trial);
                let expected = reference::warp(&motion, src.view(), initial.view());
                let portable = fast_warp(KernelPath::Portable, &plan, &src, &initial);
                for path in KernelPath::available() {
                    let got = fast_warp(path, &plan, &src, &initial);
                    let err = max_abs_diff3(got.view(), expected.view());
                    assert!(
                        err <= TOLERANCE,
                        "{path} {channels}ch {g:?}: {err} from the reference"
                    );
                    let err = max_abs_diff3(got.view(), portable.view());
                    assert!(
                        err <= 1e-6,
                        "{path} {channels}ch {g:?}: {err} from portable"
                    );
                }
            }
        }
    }
}

#[test]
fn a_stationary_scanner_keeps_its_belief_bit_for_bit() {
    for g in grids() {
        let pose = OdometryPose {
            x: 3.2,
            y: -1.1,
            yaw: 0.7,
        };
        let motion = SensorMotion::from_poses(&g, &pose, &pose).unwrap();
        let plan = plan_for(&g, &motion);
        assert!(plan.is_identity());
        let src = random_belief(&g, 1);
        let initial = random_belief(&g, 2);
        for path in KernelPath::available() {
            assert_eq!(
                bits(&fast_warp(path, &plan, &src, &initial)),
                bits(&src),
                "{path}"
            );
            let (grad_src, grad_initial) = fast_adjoint(path, &plan, &src);
            assert_eq!(bits(&grad_src), bits(&src), "{path}");
            assert!(grad_initial.iter().all(|&v| v == 0.0), "{path}");
        }
    }
}

/// Runs `motion` on every path and checks every output cell bit for bit
/// against `expected(row, col)`: `Some((r, c))` for a copy of `src[r, c]`,
/// `None` for the initial belief.
fn assert_exact(
    g: &GridSpec,
    motion: &SensorMotion,
    expected: impl Fn(usize, usize) -> Option<(usize, usize)>,
) {
    let plan = plan_for(g, motion);
    let src = random_belief(g, 3);
    let initial = random_belief(g, 4);
    for path in KernelPath::available() {
        let got = fast_warp(path, &plan, &src, &initial);
        for ((ch, row, col), &v) in got.indexed_iter() {
            let want = match expected(row, col) {
                Some((r, c)) => src[[ch, r, c]],
                None => initial[[ch, row, col]],
            };
            assert_eq!(
                v.to_bits(),
                want.to_bits(),
                "{path} cell ({row}, {col}) channel {ch}"
            );
        }
    }
}

#[test]
fn whole_cell_translations_shift_exactly() {
    // 2 m forward on 1 m cells, driven along the odometry frame's +y with a
    // yaw of 90°: the world moves two rows down the grid, rows 0 and 1 enter.
    let g = grid(50, 50, 1.0, 45, 25);
    let prev = OdometryPose {
        x: 4.0,
        y: 1.0,
        yaw: std::f64::consts::FRAC_PI_2,
    };
    let now = OdometryPose { y: 3.0, ..prev };
    let motion = SensorMotion::from_poses(&g, &prev, &now).unwrap();
    assert_exact(&g, &motion, |r, c| (r >= 2).then(|| (r - 2, c)));

    // 1.5 m to the left on 0.5 m cells: three columns to the right, columns
    // 0–2 enter.
    let g = grid(13, 7, 0.5, 6, 3);
    let prev = OdometryPose {
        x: -2.0,
        y: 0.5,
        yaw: 0.0,
    };
    let now = OdometryPose { y: 2.0, ..prev };
    let motion = SensorMotion::from_poses(&g, &prev, &now).unwrap();
    assert_exact(&g, &motion, |r, c| (c >= 3).then(|| (r, c - 3)));
}

#[test]
fn quarter_turns_permute_exactly() {
    // On a square grid centred on the robot a quarter turn loses no cell.
    // Turning left by 90°: what was ahead is now on the right, so now-cell
    // (r, c) was prev-cell (8 − c, r).
    let g = grid(9, 9, 0.3, 4, 4);
    let prev = OdometryPose {
        x: 1.0,
        y: 2.0,
        yaw: -0.4,
    };
    let left = OdometryPose {
        yaw: prev.yaw + std::f64::consts::FRAC_PI_2,
        ..prev
    };
    let motion = SensorMotion::from_poses(&g, &prev, &left).unwrap();
    assert_exact(&g, &motion, |r, c| Some((8 - c, r)));
    let right = OdometryPose {
        yaw: prev.yaw - std::f64::consts::FRAC_PI_2,
        ..prev
    };
    let motion = SensorMotion::from_poses(&g, &prev, &right).unwrap();
    assert_exact(&g, &motion, |r, c| Some((c, 8 - r)));
}

#[test]
fn cells_entering_the_grid_take_the_initial_belief() {
    let g = grid(13, 7, 0.5, 6, 3);
    let src = random_belief(&g, 5);
    let initial = random_belief(&g, 6);
    // Far away: every cell enters.
    let far = SensorMotion::from_poses(
        &g,
        &OdometryPose::default(),
        &OdometryPose {
            x: 1e3,
            y: -3e4,
            yaw: 1.0,
        },
    )
    .unwrap();
    let plan = plan_for(&g, &far);
    for path in KernelPath::available() {
        assert_eq!(
            bits(&fast_warp(path, &plan, &src, &initial)),
            bits(&initial),
            "{path}"
        );
    }
    // Half a cell forward: row 0's source straddles the top edge and blends
    // half of the previous row 0 with half of b_0; the rest blends two rows.
    let half = SensorMotion::from_poses(
        &g,
        &OdometryPose::default(),
        &OdometryPose {
            x: 0.25,
            ..OdometryPose::default()
        },
    )
    .unwrap();
    let plan = plan_for(&g, &half);
    for path in KernelPath::available() {
        let got = fast_warp(path, &plan, &src, &initial);
        for ((ch, row, col), &v) in got.indexed_iter() {
            let above = if row == 0 {
                initial[[ch, 0, col]]
            } else {
                src[[ch, row - 1, col]]
            };
            let want = 0.5 * above + 0.5 * src[[ch, row, col]];
            assert!(
                (v - want).abs() <= 1e-6,
                "{path} ({row}, {col}, {ch}): {v} vs {want}"
            );
        }
    }
}

fn dot(a: &Array3<f32>, b: &Array3<f32>) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&a, &b)| f64::from(a) * f64::from(b))
        .sum()
}

#[test]
fn the_adjoint_is_the_transpose() {
    // ⟨warp(x, z), y⟩ = ⟨x, adjointₓ(y)⟩ + ⟨z, adjoint_z(y)⟩ for random x, z, y.
    let mut rng = Pcg64Mcg::seed_from_u64(12);
    for g in grids() {
        for channels in [16, 3] {
            let motion = random_motion(&g, &mut rng);
            let plan = plan_for(&g, &motion);
            let (x, z, y) = (
                random_tensor(channels, &g, 1),
                random_tensor(channels, &g, 2),
                random_tensor(channels, &g, 3) - 0.5,
            );
            let (ref_src, ref_initial) = reference::warp_adjoint(&motion, y.view());
            for path in KernelPath::available() {
                let lhs = dot(&fast_warp(path, &plan, &x, &z), &y);
                let (gx, gz) = fast_adjoint(path, &plan, &y);
                let rhs = dot(&x, &gx) + dot(&z, &gz);
                assert!(
                    (lhs - rhs).abs() <= 1e-5 * lhs.abs().max(rhs.abs()),
                    "{path} {g:?}: {lhs} vs {rhs}"
                );
                for (got, want) in [(&gx, &ref_src), (&gz, &ref_initial)] {
                    let err = max_abs_diff3(got.view(), want.view());
                    assert!(
                        err <= TOLERANCE,
                        "{path} {channels}ch {g:?}: {err} from the reference"
                    );
                }
            }
        }
    }
}

#[test]
fn the_adjoint_matches_finite_differences() {
    // L(x, z) = Σ y ⊙ warp(x, z)², so dL/dx = adjointₓ(2 y ⊙ warp) and
    // likewise for z. Every entry of x and z is checked on a small grid whose
    // motion moves some cells out and lets others enter. The warp is linear,
    // so the central difference has no truncation error; its rounding error
    // (f32 outputs, f64 sums) is ≈ 1e-7 / h ≈ 1e-5.
    let g = grid(6, 5, 0.5, 4, 2);
    let motion = SensorMotion::from_poses(
        &g,
        &OdometryPose::default(),
        &OdometryPose {
            x: 0.7,
            y: -0.4,
            yaw: 0.3,
        },
    )
    .unwrap();
    let plan = plan_for(&g, &motion);
    let (x, z, y) = (
        random_tensor(16, &g, 7),
        random_tensor(16, &g, 8),
        random_tensor(16, &g, 9) - 0.5,
    );
    let h = 1e-2f32;
    for path in KernelPath::available() {
        let loss = |x: &Array3<f32>, z: &Array3<f32>| -> f64 {
            let out = fast_warp(path, &plan, x, z);
            out.iter()
                .zip(&y)
                .map(|(&o, &y)| f64::from(y) * f64::from(o) * f64::from(o))
                .sum()
        };
        let upstream = fast_warp(path, &plan, &x, &z) * &y * 2.0;
        let (gx, gz) = fast_adjoint(path, &plan, &upstream);
        let mut entering = 0;
        for (which, analytic) in [(0, &gx), (1, &gz)] {
            for (index, &want) in analytic.indexed_iter() {
                let (mut plus, mut minus) = ((x.clone(), z.clone()), (x.clone(), z.clone()));
                if which == 0 {
                    plus.0[index] += h;
                    minus.0[index] -= h;
                } else {
                    plus.1[index] += h;
                    minus.1[index] -= h;
                    entering += usize::from(want != 0.0);
                }
                let numeric =
                    (loss(&plus.0, &plus.1) - loss(&minus.0, &minus.1)) / (2.0 * f64::from(h));
                assert!(
                    (numeric - f64::from(want)).abs() <= 1e-4 + 1e-3 * numeric.abs(),
                    "{path} {} {index:?}: numeric {numeric} vs adjoint {want}",
                    ["x", "z"][which]
                );
            }
        }
        assert!(entering > 0, "the motion lets no cell enter");
    }
}

#[test]
fn planning_and_warping_do_not_allocate() {
    let g = grid(50, 50, 1.0, 45, 25);
    let mut rng = Pcg64Mcg::seed_from_u64(13);
    let motions: Vec<_> = (0..4).map(|_| random_motion(&g, &mut rng)).collect();
    let (src, initial) = (buffer(&random_belief(&g, 1)), buffer(&random_belief(&g, 2)));
    for path in KernelPath::available() {
        let kernels = Kernels::new(path).unwrap();
        let mut plan = WarpPlan::new(g.height, g.width);
        let mut dst = PaddedHwc::zeros(g.height, g.width, 16);
        let mut grad_src = PaddedHwc::zeros(g.height, g.width, 16);
        let mut grad_initial = PaddedHwc::zeros(g.height, g.width, 16);
        // The counter works: building a plan allocates.
        let (counted, _) = allocations_during(|| WarpPlan::new(g.height, g.width));
        assert!(counted > 0);
        let (allocations, ()) = allocations_during(|| {
            for motion in motions.iter().chain([&SensorMotion::IDENTITY]) {
                plan.set(motion);
                plan.warp(kernels, &src, &initial, &mut dst);
                plan.warp_adjoint(kernels, &dst, &mut grad_src, Some(&mut grad_initial));
            }
        });
        assert_eq!(allocations, 0, "{path}: the warp called the allocator");
        assert!(plan.is_identity());
    }
}

#[test]
fn a_given_cell_transform_is_used_as_is() {
    // A shift by (1.5, −2) cells, given directly, equals the reference; a
    // whole-cell one copies.
    let g = grid(13, 7, 0.5, 6, 3);
    let src = random_belief(&g, 5);
    let initial = random_belief(&g, 6);
    let shift =
        SensorMotion::from_cell_transform(DAffine2::from_translation(DVec2::new(1.5, -2.0)))
            .unwrap();
    let expected = reference::warp(&shift, src.view(), initial.view());
    let plan = plan_for(&g, &shift);
    for path in KernelPath::available() {
        let err = max_abs_diff3(
            fast_warp(path, &plan, &src, &initial).view(),
            expected.view(),
        );
        assert!(err <= TOLERANCE, "{path}: {err}");
    }
    let whole =
        SensorMotion::from_cell_transform(DAffine2::from_translation(DVec2::new(-1.0, 2.0)))
            .unwrap();
    assert_exact(&g, &whole, |r, c| {
        (r >= 1 && c + 2 < 7).then(|| (r - 1, c + 2))
    });
}
