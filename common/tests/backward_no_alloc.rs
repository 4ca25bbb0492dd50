//! After warm-up, a sequence's forward and backward pass, taking the
//! gradient and swapping in new parameters allocate nothing (counted by a
//! global allocator wrapper; this test binary has only this test so that no
//! other thread allocates meanwhile).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use common::geometry::GridSpec;
use common::grid::{Observation, VISIBLE};
use common::net::backward::BackwardOptions;
use common::net::backward::fast::SequenceWorkspace;
use common::net::kernels::KernelPath;
use common::net::loss::StepTarget;
use common::net::model::Params;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator, only counting calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    let mut gradient = params.clone();
    let mut next = params.clone();
    next.tracker_bias.fill(0.1);
    for path in KernelPath::available() {
        let mut ws = SequenceWorkspace::new(&params, path, 6, BackwardOptions::default()).unwrap();
        let run = |ws: &mut SequenceWorkspace, gradient: &mut Params| {
            ws.accumulate(&inputs, |t| StepTarget::unsupervised(&inputs[t]), 1e-4)
                .unwrap();
            ws.take_gradient(gradient);
        };
        run(&mut ws, &mut gradient);
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        run(&mut ws, &mut gradient);
        ws.set_params(&next).unwrap();
        run(&mut ws, &mut gradient);
        let after = ALLOCATIONS.load(Ordering::Relaxed);
        assert_eq!(after - before, 0, "{path}: allocations after warm-up");
    }
}
