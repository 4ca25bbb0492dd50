//! The step loop never calls the allocator: a counting global allocator
//! sees no allocation or free during 100 steps, a prediction, advancing by
//! empty frames and a weight swap (its empty-frame maps included) on every
//! kernel path, after the network, workspace and belief were built.

mod net_support;

use common::grid::Occupancy;
use net_support::*;
use network::forward::{Belief, Network, Workspace};
use network::kernels::KernelPath;
use test_support::allocations_during;

// Counts allocator calls for `allocations_during`.
test_support::count_allocations!();

#[test]
fn steps_predictions_and_weight_swaps_do_not_allocate() {
    let g = grid(50, 50);
    let observations: Vec<_> = (0..4).map(|s| random_observation(&g, s)).collect();
    let (p0, p1) = (params(&g, 1, 1.0), params(&g, 2, 1.0));
    for path in KernelPath::available() {
        let mut net = Network::new(&p0, path).unwrap();
        let mut ws = Workspace::new(&net);
        let mut belief = Belief::new(&net);
        let mut occ = Occupancy::zeros(&g);
        let mut predicted = Occupancy::zeros(&g);
        // The counter works: building a workspace allocates.
        let (counted, ()) = allocations_during(|| drop(Workspace::new(&net)));
        assert!(counted > 0);
        // Warm-up: anything lazily initialised (feature detection caches).
        net.step(&mut ws, &mut belief, &observations[0], &mut occ)
            .unwrap();

        let (allocations, ()) = allocations_during(|| {
            for t in 0..100 {
                net.step(&mut ws, &mut belief, &observations[t % 4], &mut occ)
                    .unwrap();
            }
            net.predict(&mut ws, &belief, 10, &mut predicted).unwrap();
            net.advance_empty(&mut ws, &mut belief, 3).unwrap();
            net.set_params(&p1).unwrap();
            net.step(&mut ws, &mut belief, &observations[1], &mut occ)
                .unwrap();
            belief.reset_to_initial(&net).unwrap();
        });
        assert_eq!(allocations, 0, "{path}: the step loop called the allocator");
        assert!(occ.as_slice().iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
