//! The filter's per-scan work — decode, network step, forecast, writing the
//! answer, and a weight swap between steps — allocates nothing once built,
//! the ego-motion warp of a moving scanner and the empty steps run for
//! missed scans (and the reset on a long outage) included.

use common::geometry::GridSpec;
use common::msg::{OccupancyMsg, ScanMsg, ScanPose};
use filter_process::filter::{Filter, Snapshot};
use network::kernels::KernelPath;
use network::model::Params;
use simulator::{SimConfig, Simulator};
use test_support::allocations_during;

// Counts allocator calls for `allocations_during`.
test_support::count_allocations!();

#[test]
fn the_step_loop_body_allocates_nothing() {
    let grid = GridSpec::default();
    for path in KernelPath::available() {
        let mut filter = Filter::new(grid, &Params::init(&grid, 1), path, 5).unwrap();
        let snapshot = Snapshot {
            params: Params::init(&grid, 2),
            version: 3,
            run_id: 7,
        };
        let mut sim = Simulator::new(SimConfig::default(), 4).unwrap();
        // SAFETY: all-zero bytes are valid messages (integers and floats only).
        let mut scan: Box<ScanMsg> = unsafe { Box::new_zeroed().assume_init() };
        // SAFETY: `OccupancyMsg` too holds only integers, floats (its geometry
        // included) and float arrays, for which all-zero bytes are valid values.
        let mut answer: Box<OccupancyMsg> = unsafe { Box::new_zeroed().assume_init() };
        let (mut filled, mut gap_resets) = (0u64, 0u64);
        let mut run = |steps: u64, swap: bool| {
            for i in 0..steps {
                sim.step();
                sim.scan_into_msg(&mut scan);
                // The second half of each episode misses two scans of every
                // three (filled), after an outage (a reset); stamped at
                // 10 Hz, so the stamps say it too once the period is learned.
                scan.seq = if i % 10 < 5 { i } else { i * 3 };
                scan.stamp_ns = scan.seq * 100_000_000;
                scan.episode = i / 10; // new episodes reset the belief too
                // A scanner moving by fractions of a cell and turning, so that
                // ego-motion plans and resamples the belief every step.
                let t = i as f64;
                scan.pose = ScanPose::new(0.11 * t, 0.03 * t, 0.05 * t);
                if swap && i == steps / 2 {
                    filter.swap_weights(&snapshot).unwrap();
                }
                let ev = filter.step(&scan).unwrap();
                filled += ev.filled;
                gap_resets += u64::from(ev.gap_reset.is_some());
                // SAFETY: `answer` is a valid, writable OccupancyMsg.
                unsafe { filter.write_answer(&scan, 1, &mut *answer) };
            }
        };
        run(5, true); // warm-up
        let (allocations, ()) = allocations_during(|| run(30, true));
        assert_eq!(
            allocations, 0,
            "{path}: the step loop called the allocator {allocations} times"
        );
        assert_eq!(filter.weights_version(), 3);
        assert!(
            filled > 0 && gap_resets > 0,
            "{path}: the gaps must be filled ({filled}) and reset ({gap_resets}) for this to mean anything"
        );
    }
}
