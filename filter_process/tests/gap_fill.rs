//! Missed scans through the filter's public step (`filter_process::gaps`):
//! a stamp gap of 3 periods and a seq jump of 3 each run 2 empty steps
//! before the scan (the network's explicit empty steps, to its prediction
//! tolerance), an outage beyond `--max-gap-steps` resets to a fresh belief,
//! a jittery regular stream and `--gap-fill off` step exactly as without
//! gap filling, and missed posed scans are warped once, after the fill.

use common::geometry::GridSpec;
use common::grid::{Observation, Occupancy};
use common::msg::{ScanMsg, ScanPose};
use common::scan::{ScanDecoder, ScanGeometry};
use filter_process::ego::EgoConfig;
use filter_process::filter::{Filter, StreamEvents};
use filter_process::gaps::{GapConfig, WINDOW};
use network::forward::{Belief, Network, Workspace};
use network::kernels::KernelPath;
use network::model::Params;
use simulator::{SimConfig, Simulator};

/// Nominal period of the streams here: 10 Hz.
const PERIOD_NS: u64 = 100_000_000;

/// The network's prediction tolerance (`network::forward`, "Prediction
/// ahead"): filled steps split the tracker's sum, explicit ones do not.
const TOLERANCE: f32 = 1e-5;

fn zeroed_scan() -> Box<ScanMsg> {
    // SAFETY: all-zero bytes are a valid ScanMsg (integers and floats only).
    unsafe { Box::new_zeroed().assume_init() }
}

/// `n` consecutive simulated scans: seq 0..n, one episode, stamped every
/// [`PERIOD_NS`] plus `jitter(i)` ns.
fn sim_scans(n: usize, jitter: impl Fn(usize) -> i64) -> Vec<Box<ScanMsg>> {
    let mut sim = Simulator::new(SimConfig::default(), 17).unwrap();
    (0..n)
        .map(|i| {
            sim.step();
            let mut scan = zeroed_scan();
            sim.scan_into_msg(&mut scan);
            scan.seq = i as u64;
            scan.episode = 0;
            scan.stamp_ns = (10 * PERIOD_NS + i as u64 * PERIOD_NS).wrapping_add_signed(jitter(i));
            scan
        })
        .collect()
}

fn params(grid: &GridSpec) -> Params {
    let mut p = Params::init(grid, 9);
    for (i, v) in p.initial_belief.iter_mut().enumerate() {
        *v = (i as f32 * 0.29).cos();
    }
    p
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// The network run by hand: decode and step each scan, with `empty[i]`
/// explicit empty steps before scan `i`; the last occupancy and belief.
fn by_hand(
    params: &Params,
    path: KernelPath,
    scans: &[Box<ScanMsg>],
    empty: impl Fn(usize) -> usize,
) -> (Occupancy, Belief) {
    let grid = GridSpec::default();
    let net = Network::new(params, path).unwrap();
    let mut ws = Workspace::new(&net);
    let mut belief = Belief::new(&net);
    let mut decoder = ScanDecoder::new(&grid, &ScanGeometry::full_circle(720, 0.05, 10.0)).unwrap();
    let mut obs = Observation::empty(&grid);
    let mut occ = Occupancy::zeros(&grid);
    for (i, scan) in scans.iter().enumerate() {
        for _ in 0..empty(i) {
            net.step(&mut ws, &mut belief, &Observation::empty(&grid), &mut occ)
                .unwrap();
        }
        decoder.decode_msg(scan, &mut obs).unwrap();
        net.step(&mut ws, &mut belief, &obs, &mut occ).unwrap();
    }
    (occ, belief)
}

fn filter(params: &Params, path: KernelPath, gaps: GapConfig) -> Filter {
    let mut f = Filter::new(GridSpec::default(), params, path, 0).unwrap();
    f.set_gap_fill(gaps);
    f
}

/// Steps `f` through `scans`; the events of each.
fn run(f: &mut Filter, scans: &[Box<ScanMsg>]) -> Vec<StreamEvents> {
    scans.iter().map(|s| f.step(s).unwrap()).collect()
}

#[test]
fn a_stamp_gap_of_three_periods_runs_two_empty_steps_first() {
    let grid = GridSpec::default();
    let params = params(&grid);
    // A regular stream long enough to learn the period, then a scan 3
    // periods after the previous one (seq continuous: the driver did not
    // count the two it dropped).
    let mut scans = sim_scans(WINDOW + 4, |_| 0);
    let last = scans.len() - 1;
    scans[last].stamp_ns += 2 * PERIOD_NS;
    for path in KernelPath::available() {
        let mut f = filter(&params, path, GapConfig::default());
        let ev = run(&mut f, &scans);
        assert!(
            ev[..last].iter().all(|e| e.filled == 0 && !e.reset),
            "{path}"
        );
        assert_eq!(
            (ev[last].filled, ev[last].gap, ev[last].reset),
            (2, 0, false),
            "{path}"
        );
        let (want, want_belief) = by_hand(&params, path, &scans, |i| 2 * usize::from(i == last));
        let d = max_diff(f.occupancy().as_slice(), want.as_slice());
        assert!(d <= TOLERANCE, "{path}: occupancy differs by {d}");
        let d = max_diff(
            f.belief().to_chw().as_slice().unwrap(),
            want_belief.to_chw().as_slice().unwrap(),
        );
        assert!(d <= TOLERANCE, "{path}: belief differs by {d}");
        // Without the fill the answer is another one: the test can fail.
        let (unfilled, _) = by_hand(&params, path, &scans, |_| 0);
        assert!(
            max_diff(f.occupancy().as_slice(), unfilled.as_slice()) > 10.0 * TOLERANCE,
            "{path}: two empty steps must change the answer for the test to mean anything: {}",
            max_diff(f.occupancy().as_slice(), unfilled.as_slice())
        );
    }
}

#[test]
fn a_seq_jump_runs_the_missed_steps_without_stamps_or_a_period() {
    let grid = GridSpec::default();
    let params = params(&grid);
    let mut scans = sim_scans(6, |_| 0);
    for s in &mut scans {
        s.stamp_ns = 0; // no stamps at all: only the seq says it
    }
    // seq 0, 1, 2, 5, 6, 7: scans 3 and 4 missed.
    for s in &mut scans[3..] {
        s.seq += 2;
    }
    for path in KernelPath::available() {
        let mut f = filter(&params, path, GapConfig::default());
        let ev = run(&mut f, &scans);
        let filled: Vec<u64> = ev.iter().map(|e| e.filled).collect();
        assert_eq!(filled, [0, 0, 0, 2, 0, 0], "{path}");
        assert_eq!(ev[3].gap, 2, "{path}: the gap is counted as before");
        let (want, _) = by_hand(&params, path, &scans, |i| 2 * usize::from(i == 3));
        let d = max_diff(f.occupancy().as_slice(), want.as_slice());
        assert!(d <= TOLERANCE, "{path}: occupancy differs by {d}");
    }
}

#[test]
fn an_outage_beyond_max_gap_steps_resets_to_a_fresh_belief() {
    let grid = GridSpec::default();
    let params = params(&grid);
    let config = GapConfig {
        max_steps: 4,
        ..GapConfig::default()
    };
    for (what, missed, jump) in [("seq", 5u64, true), ("stamp", 7, false)] {
        let mut scans = sim_scans(WINDOW + 4, |_| 0);
        let last = scans.len() - 1;
        if jump {
            scans[last].seq += missed;
        }
        scans[last].stamp_ns += missed * PERIOD_NS;
        for path in KernelPath::available() {
            let mut f = filter(&params, path, config);
            let ev = run(&mut f, &scans);
            assert_eq!(
                (ev[last].reset, ev[last].gap_reset, ev[last].filled),
                (true, Some(missed), 0),
                "{path}: {what}"
            );
            // A fresh filter given only the last scan.
            let mut fresh = filter(&params, path, config);
            fresh.step(&scans[last]).unwrap();
            assert_eq!(
                bits(f.occupancy().as_slice()),
                bits(fresh.occupancy().as_slice()),
                "{path}: {what}"
            );
            assert_eq!(
                bits(f.belief().to_chw().as_slice().unwrap()),
                bits(fresh.belief().to_chw().as_slice().unwrap()),
                "{path}: {what}"
            );
        }
    }
}

#[test]
fn a_jittery_regular_stream_and_gap_fill_off_step_exactly_as_without_it() {
    let grid = GridSpec::default();
    let params = params(&grid);
    // Each stamp up to ±22% of a period off its slot: intervals up to 1.44
    // periods, all below the 1.5 that would say a scan was missed.
    let jitter = |i: usize| ((i as f64 * 2.3).sin() * 0.22 * PERIOD_NS as f64) as i64;
    let scans = sim_scans(3 * WINDOW, jitter);
    let intervals: Vec<u64> = scans
        .windows(2)
        .map(|w| w[1].stamp_ns - w[0].stamp_ns)
        .collect();
    assert!(
        intervals.iter().any(|&dt| dt > PERIOD_NS * 13 / 10)
            && intervals.iter().all(|&dt| dt < PERIOD_NS * 3 / 2),
        "the jitter must be large but below 1.5 periods: {intervals:?}"
    );
    let mut gapped = sim_scans(8, |_| 0);
    for s in &mut gapped[4..] {
        s.seq += 3;
    }
    for path in KernelPath::available() {
        let mut on = filter(&params, path, GapConfig::default());
        let ev = run(&mut on, &scans);
        assert!(ev.iter().all(|e| e.filled == 0 && !e.reset), "{path}");
        let (want, _) = by_hand(&params, path, &scans, |_| 0);
        assert_eq!(
            bits(on.occupancy().as_slice()),
            bits(want.as_slice()),
            "{path}"
        );

        let mut off = filter(
            &params,
            path,
            GapConfig {
                enabled: false,
                ..GapConfig::default()
            },
        );
        let ev = run(&mut off, &gapped);
        assert!(ev.iter().all(|e| e.filled == 0), "{path}");
        assert_eq!(ev[4].gap, 3, "{path}: off still counts the gap");
        let (want, _) = by_hand(&params, path, &gapped, |_| 0);
        assert_eq!(
            bits(off.occupancy().as_slice()),
            bits(want.as_slice()),
            "{path}"
        );
    }
}

#[test]
fn missed_posed_scans_are_filled_in_the_last_frame_then_warped_once() {
    let grid = GridSpec::default();
    let params = params(&grid);
    let mut scans = sim_scans(6, |_| 0);
    // Still, then 3 scans missed, then a whole-cell move forward: the fill
    // runs in the old frame and the new scan's pose warps it once.
    for s in &mut scans {
        s.pose = ScanPose::new(1.0, 2.0, 0.0);
    }
    let last = scans.len() - 1;
    let res = f64::from(grid.resolution);
    scans[last].seq += 3;
    scans[last].pose = ScanPose::new(1.0 + 2.0 * res, 2.0, 0.0);
    let ego = EgoConfig {
        max_jump_m: 10.0,
        ..EgoConfig::default()
    };
    for path in KernelPath::available() {
        let mut f = filter(&params, path, GapConfig::default());
        f.set_ego_motion(ego);
        run(&mut f, &scans[..last]);
        // The filter's belief, filled by the network by hand.
        let net = Network::new(&params, path).unwrap();
        let mut ws = Workspace::new(&net);
        let mut belief = f.belief().clone();
        net.advance_empty(&mut ws, &mut belief, 3).unwrap();

        let ev = f.step(&scans[last]).unwrap();
        assert_eq!((ev.filled, ev.reset), (3, false), "{path}");
        // Forward 2 cells: row r of the warped belief is row r − 2 of the
        // filled one (b_0 where rows enter); then the scan's step.
        let filled = belief.to_chw();
        let mut shifted = filled.clone();
        for ((ch, r, c), v) in shifted.indexed_iter_mut() {
            *v = if r >= 2 {
                filled[[ch, r - 2, c]]
            } else {
                params.initial_belief[[ch, r, c]]
            };
        }
        let mut belief = Belief::from_chw(shifted.view()).unwrap();
        let mut decoder =
            ScanDecoder::new(&grid, &ScanGeometry::full_circle(720, 0.05, 10.0)).unwrap();
        let mut obs = Observation::empty(&grid);
        decoder.decode_msg(&scans[last], &mut obs).unwrap();
        let mut occ = Occupancy::zeros(&grid);
        net.step(&mut ws, &mut belief, &obs, &mut occ).unwrap();
        assert_eq!(
            bits(f.occupancy().as_slice()),
            bits(occ.as_slice()),
            "{path}: fill, then one warp, then the step"
        );
    }
}
