//! The step loop never allocates: a counting global allocator sees zero
//! allocations during 100 steps, a prediction and a weight swap on every
//! kernel path, after the network, workspace and belief were built.

mod net_support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use common::grid::Occupancy;
use common::net::forward::{Belief, Network, Workspace};
use common::net::kernels::KernelPath;
use net_support::*;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Only the test's own thread is counted: the test harness's main
    /// thread allocates too (e.g. its "running for over 60 seconds" notice
    /// in slow debug builds).
    static COUNTED: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTED.with(Cell::get) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator, only counting.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steps_predictions_and_weight_swaps_do_not_allocate() {
    COUNTED.with(|c| c.set(true));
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
        let counted = ALLOCATIONS.load(Ordering::SeqCst);
        drop(Workspace::new(&net));
        assert!(ALLOCATIONS.load(Ordering::SeqCst) > counted);
        // Warm-up: anything lazily initialised (feature detection caches).
        net.step(&mut ws, &mut belief, &observations[0], &mut occ)
            .unwrap();

        let before = ALLOCATIONS.load(Ordering::SeqCst);
        for t in 0..100 {
            net.step(&mut ws, &mut belief, &observations[t % 4], &mut occ)
                .unwrap();
        }
        net.predict(&mut ws, &belief, 10, &mut predicted).unwrap();
        net.set_params(&p1).unwrap();
        net.step(&mut ws, &mut belief, &observations[1], &mut occ)
            .unwrap();
        belief.reset_to_initial(&net).unwrap();
        let after = ALLOCATIONS.load(Ordering::SeqCst);
        assert_eq!(after - before, 0, "{path}: the step loop allocated");
        assert!(occ.as_slice().iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
