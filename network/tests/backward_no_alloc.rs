//! After warm-up, a sequence's forward and backward pass, taking the
//! gradient and swapping in new parameters call the allocator not once
//! (neither allocating nor freeing; counted on the test's thread) — for a
//! stationary scanner and for a moving one, whose belief is warped before
//! each step.

use common::geometry::GridSpec;
use common::grid::{Observation, VISIBLE};
use network::backward::BackwardOptions;
use network::backward::fast::SequenceWorkspace;
use network::kernels::KernelPath;
use network::loss::StepTarget;
use network::model::Params;
use network::warp::{OdometryPose, PoseJump, SensorMotion, StepMotion};
use test_support::allocations_during;

// Counts allocator calls for `allocations_during`.
test_support::count_allocations!();

#[test]
fn backward_allocates_nothing_after_warm_up() {
    let grid = GridSpec::default();
    let params = Params::init(&grid, 3);
    let mut inputs = vec![Observation::empty(&grid); 6];
    for (t, x) in inputs.iter_mut().enumerate() {
        x.visible_mut().fill(1.0);
        x.occupied_mut()[[10 + t, 20]] = 1.0;
        x.data[[VISIBLE, 0, 0]] = 0.0;
    }
    // Driving and turning by fractions of a cell, one still step and a jump.
    let moved = |i: f64| {
        let pose = |i: f64| OdometryPose {
            x: 0.3 * i,
            y: 0.1 * i,
            yaw: 0.05 * i,
        };
        StepMotion::Moved(SensorMotion::from_poses(&grid, &pose(i - 1.0), &pose(i)).unwrap())
    };
    let jump = StepMotion::Jumped(PoseJump {
        distance_m: 5.0,
        yaw_rad: 0.0,
    });
    let motions = [
        StepMotion::Still,
        moved(1.0),
        moved(2.0),
        StepMotion::Still,
        jump,
        moved(3.0),
    ];
    let mut gradient = params.clone();
    let mut next = params.clone();
    next.tracker_bias.fill(0.1);
    for path in KernelPath::available() {
        let mut ws = SequenceWorkspace::new(&params, path, 6, BackwardOptions::default()).unwrap();
        let run = |ws: &mut SequenceWorkspace, gradient: &mut Params| {
            ws.accumulate(&inputs, |t| StepTarget::unsupervised(&inputs[t]), 1e-4)
                .unwrap();
            ws.take_gradient(gradient);
            ws.accumulate_moving(
                &inputs,
                &motions,
                |t| StepTarget::unsupervised(&inputs[t]),
                1e-4,
            )
            .unwrap();
            ws.take_gradient(gradient);
        };
        run(&mut ws, &mut gradient);
        let (allocations, ()) = allocations_during(|| {
            run(&mut ws, &mut gradient);
            ws.set_params(&next).unwrap();
            run(&mut ws, &mut gradient);
        });
        assert_eq!(allocations, 0, "{path}: allocator calls after warm-up");
    }
}
