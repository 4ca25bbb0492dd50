//! The real filter against hostile scans: every header field at NaN, ±inf,
//! zero, negative, huge and tiny values, beam counts 0/1/max/max+1 and
//! changing between scans, stamps and seqs at the extremes. Each hostile
//! scan is followed by a valid one; the filter must answer every valid
//! scan, in order, within its budget, and count the rejected ones by reason
//! exactly — in its summary JSON, its `status` messages and its log.
//!
//! Once, a single scan with `beam_count 1, angle_increment 1e30` froze the
//! step thread for good (the beam lookup looped by steps that no longer
//! advanced): that case is here, among the others.

mod support;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use common::ipc::{IpcConfig, Topic};
use common::msg::{MAX_BEAMS, OccupancyMsg, Role, ScanMsg, ScanRejection, StatusMsg};
use common::summary::FilterSummary;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use runtime::clock::now_ns;
use support::{Child, Pipeline};

use std::f32::consts::{PI, TAU};

/// What the filter should do with a scan.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Expect {
    /// Answered, its stamp judged normally.
    Answered,
    /// Answered, its stamp flagged as outside the sane window.
    Flagged,
    /// Not answered, counted under this reason.
    Rejected(ScanRejection),
}

/// One scan to send: a change to the valid template, and what it should do.
struct Case {
    name: &'static str,
    edit: fn(&mut ScanMsg, u64),
    expect: Expect,
}

/// A valid 720-beam 360° scan with a hit in the first 100 beams.
fn valid(m: &mut ScanMsg, now: u64) {
    m.stamp_ns = now;
    m.episode = 1;
    m.flags = 0;
    m.beam_count = 720;
    m.angle_min = -PI;
    m.angle_increment = PI / 360.0;
    m.range_min = 0.05;
    m.range_max = 30.0;
    m.scan_time = 0.1;
    m.time_increment = 0.0;
    m.ranges.fill(f32::INFINITY);
    m.ranges[..100].fill(5.0);
}

fn cases() -> Vec<Case> {
    use Expect::*;
    use ScanRejection as R;
    macro_rules! case {
        ($name:literal, |$m:ident, $now:ident| $body:expr, $expect:expr) => {
            Case {
                name: $name,
                edit: |$m: &mut ScanMsg, $now: u64| {
                    let _ = $now;
                    $body;
                },
                expect: $expect,
            }
        };
    }
    vec![
        // Beam counts.
        case!("beams 0", |m, n| m.beam_count = 0, Rejected(R::BeamCount)),
        case!(
            "beams max+1",
            |m, n| m.beam_count = MAX_BEAMS as u32 + 1,
            Rejected(R::BeamCount)
        ),
        case!(
            "beams u32::MAX",
            |m, n| m.beam_count = u32::MAX,
            Rejected(R::BeamCount)
        ),
        case!(
            "beams 1",
            |m, n| {
                m.beam_count = 1;
                m.angle_increment = 0.01;
            },
            Answered
        ),
        case!(
            "beams max",
            |m, n| {
                m.beam_count = MAX_BEAMS as u32;
                m.angle_increment = TAU / MAX_BEAMS as f32;
                m.ranges.fill(3.0);
            },
            Answered
        ),
        case!(
            "beams 360",
            |m, n| {
                m.beam_count = 360;
                m.angle_increment = TAU / 360.0;
            },
            Answered
        ),
        // angle_min.
        case!(
            "angle_min NaN",
            |m, n| m.angle_min = f32::NAN,
            Rejected(R::AngleMin)
        ),
        case!(
            "angle_min +inf",
            |m, n| m.angle_min = f32::INFINITY,
            Rejected(R::AngleMin)
        ),
        case!(
            "angle_min -inf",
            |m, n| m.angle_min = f32::NEG_INFINITY,
            Rejected(R::AngleMin)
        ),
        case!("angle_min huge", |m, n| m.angle_min = 1e30, Answered),
        case!("angle_min tiny", |m, n| m.angle_min = 1e-40, Answered),
        case!("angle_min negative", |m, n| m.angle_min = -100.0, Answered),
        // angle_increment.
        case!(
            "increment NaN",
            |m, n| m.angle_increment = f32::NAN,
            Rejected(R::AngleIncrement)
        ),
        case!(
            "increment +inf",
            |m, n| m.angle_increment = f32::INFINITY,
            Rejected(R::AngleIncrement)
        ),
        case!(
            "increment -inf",
            |m, n| m.angle_increment = f32::NEG_INFINITY,
            Rejected(R::AngleIncrement)
        ),
        case!(
            "increment 0",
            |m, n| m.angle_increment = 0.0,
            Rejected(R::AngleIncrement)
        ),
        case!(
            "one beam, increment 1e30 (froze the filter once)",
            |m, n| {
                m.beam_count = 1;
                m.angle_increment = 1e30;
            },
            Rejected(R::AngleIncrement)
        ),
        case!(
            "one beam, increment -1e5",
            |m, n| {
                m.beam_count = 1;
                m.angle_increment = -1e5;
            },
            Rejected(R::AngleIncrement)
        ),
        case!(
            "increment tiny (subnormal)",
            |m, n| m.angle_increment = 1e-40,
            Answered
        ),
        case!(
            "increment negative (clockwise)",
            |m, n| {
                m.angle_min = PI;
                m.angle_increment = -PI / 360.0;
            },
            Answered
        ),
        case!(
            "increment sweeping three turns",
            |m, n| m.angle_increment = 0.03,
            Rejected(R::ArcTooWide)
        ),
        // Range limits.
        case!(
            "range_min NaN",
            |m, n| m.range_min = f32::NAN,
            Rejected(R::RangeLimits)
        ),
        case!(
            "range_min negative",
            |m, n| m.range_min = -1.0,
            Rejected(R::RangeLimits)
        ),
        case!(
            "range_min +inf",
            |m, n| m.range_min = f32::INFINITY,
            Rejected(R::RangeLimits)
        ),
        case!(
            "range_max NaN",
            |m, n| m.range_max = f32::NAN,
            Rejected(R::RangeLimits)
        ),
        case!(
            "range_max +inf",
            |m, n| m.range_max = f32::INFINITY,
            Rejected(R::RangeLimits)
        ),
        case!(
            "range_max 0",
            |m, n| m.range_max = 0.0,
            Rejected(R::RangeLimits)
        ),
        case!(
            "range_max negative",
            |m, n| m.range_max = -5.0,
            Rejected(R::RangeLimits)
        ),
        case!(
            "range_min = range_max",
            |m, n| m.range_min = m.range_max,
            Rejected(R::RangeLimits)
        ),
        case!("range_max huge", |m, n| m.range_max = 1e30, Answered),
        case!("range_min 0", |m, n| m.range_min = 0.0, Answered),
        // Ranges and timing fields the decoder does not use.
        case!(
            "ranges NaN, -inf, negative, huge, subnormal",
            |m, n| {
                let specials = [f32::NAN, f32::NEG_INFINITY, -3.0, 1e30, 1e-40, 0.0];
                for (i, r) in m.ranges.iter_mut().enumerate() {
                    *r = specials[i % specials.len()];
                }
            },
            Answered
        ),
        case!(
            "scan_time and time_increment NaN",
            |m, n| {
                m.scan_time = f32::NAN;
                m.time_increment = f32::INFINITY;
            },
            Answered
        ),
        // Stamps.
        case!("stamp 0", |m, n| m.stamp_ns = 0, Flagged),
        case!("stamp u64::MAX", |m, n| m.stamp_ns = u64::MAX, Flagged),
        case!(
            "stamp 10 s in the future",
            |m, n| m.stamp_ns = n + 10_000_000_000,
            Flagged
        ),
        case!(
            "stamp 2 min old",
            |m, n| m.stamp_ns = n.saturating_sub(120_000_000_000),
            Flagged
        ),
        case!("every flag bit but reset", |m, n| m.flags = !1, Answered),
    ]
}

struct Ports {
    _node: Node<ipc::Service>,
    scans: Publisher<ipc::Service, ScanMsg, ()>,
    notifier: Notifier<ipc::Service>,
    answers: Subscriber<ipc::Service, OccupancyMsg, ()>,
    status: Subscriber<ipc::Service, StatusMsg, ()>,
}

impl Ports {
    fn open(ipc: &IpcConfig) -> Self {
        let node = ipc.node("hostile_test").unwrap();
        Self {
            scans: ipc.publisher::<ScanMsg>(&node).unwrap(),
            notifier: ipc.notifier(&node, Topic::Scan).unwrap(),
            answers: ipc.subscriber::<OccupancyMsg>(&node).unwrap(),
            status: ipc.subscriber::<StatusMsg>(&node).unwrap(),
            _node: node,
        }
    }

    /// Sends the valid template edited by `edit`, with `seq`.
    fn send(&self, seq: u64, edit: fn(&mut ScanMsg, u64)) {
        let mut sample = self.scans.loan_uninit().unwrap();
        // SAFETY: ScanMsg is plain integers and floats, so all-zero bytes
        // are a valid value; every field is then written.
        let msg = unsafe {
            std::ptr::write_bytes(sample.payload_mut().as_mut_ptr(), 0, 1);
            sample.payload_mut().assume_init_mut()
        };
        let now = now_ns();
        valid(msg, now);
        edit(msg, now);
        msg.seq = seq;
        // SAFETY: initialised above.
        unsafe { sample.assume_init() }.send().unwrap();
        self.notifier.notify().unwrap();
    }

    /// The next answer; `None` if none comes within `timeout`.
    fn next_answer(&self, timeout: Duration) -> Option<u64> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(a) = self.answers.receive().unwrap() {
                return Some(a.seq);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::yield_now();
        }
    }
}

#[test]
fn the_filter_answers_every_valid_scan_and_counts_every_rejection_by_reason() {
    let pipeline = Pipeline::new("hostile");
    let mut args = pipeline.args();
    args.extend(test_support::untrained_filter_args(100));
    let mut filter = Child::spawn("filter_process", &args);
    filter.wait_for_line(filter_process::READY_LINE, Duration::from_secs(30));
    let ports = Ports::open(&pipeline.ipc);

    let cases = cases();
    let mut seq = 0u64;
    let mut answered = 0u64;
    let mut expected_rejections = BTreeMap::<&str, u64>::new();
    let (mut expected_flagged, mut expected_gaps) = (0u64, 0u64);
    let send_valid_and_expect_its_answer = |seq: u64, after: &str| {
        ports.send(seq, |_, _| {});
        let got = ports.next_answer(Duration::from_secs(10));
        assert_eq!(
            got,
            Some(seq),
            "the valid scan after {after:?} was not answered in order"
        );
    };
    seq += 1;
    send_valid_and_expect_its_answer(seq, "the start");
    answered += 1;
    for case in &cases {
        seq += 1;
        ports.send(seq, case.edit);
        match case.expect {
            Expect::Answered | Expect::Flagged => {
                let got = ports.next_answer(Duration::from_secs(10));
                assert_eq!(got, Some(seq), "{:?} was not answered", case.name);
                answered += 1;
                expected_flagged += u64::from(case.expect == Expect::Flagged);
            }
            Expect::Rejected(reason) => {
                *expected_rejections.entry(reason.name()).or_default() += 1;
                // The scan after it counts its seq as missing.
                expected_gaps += 1;
            }
        }
        seq += 1;
        send_valid_and_expect_its_answer(seq, case.name);
        answered += 1;
    }
    // Seqs at the extremes: a jump to u64::MAX is a restarted stream (a
    // reset, not 1.8e19 lost scans), and so is going back to 1 after it.
    for extreme in [u64::MAX, 1, 2] {
        send_valid_and_expect_its_answer(extreme, "a seq jump");
        answered += 1;
    }
    let expected_resets = 2;

    // The status topic says the same as the counts above.
    let deadline = Instant::now() + Duration::from_secs(15);
    let status = loop {
        if let Some(s) = ports.status.receive().unwrap()
            && s.role() == Some(Role::Filter)
            && s.total == answered
        {
            break *s;
        }
        assert!(
            Instant::now() < deadline,
            "no filter status with {answered} answers within 15 s"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    for reason in ScanRejection::ALL {
        let want = expected_rejections.get(reason.name()).copied().unwrap_or(0);
        assert_eq!(
            status.rejections[reason.index()],
            want,
            "status rejections for {}",
            reason.name()
        );
    }
    assert_eq!(status.stamps_flagged, expected_flagged);
    assert_eq!(status.pid, filter.process.pid());
    assert_ne!(status.run_id, 0);

    // Every reason seen is logged with its first scan, not just the first one ever.
    for reason in expected_rejections.keys() {
        filter.wait_for_line(
            &format!("scans for {reason} so far; first:"),
            Duration::from_secs(10),
        );
    }
    filter.wait_for_line(
        "answered, but its age cannot be judged",
        Duration::from_secs(10),
    );

    drop(ports);
    let exit = filter.process.stop(Duration::from_secs(10)).unwrap();
    assert!(exit.success(), "the filter exits cleanly: {exit:?}");
    let stdout = filter.process.stdout();
    let summary: FilterSummary = serde_json::from_str(
        stdout
            .lines()
            .rev()
            .find(|l| l.starts_with('{'))
            .unwrap_or_else(|| panic!("no summary JSON in {stdout:?}")),
    )
    .unwrap();
    assert_eq!(summary.steps, answered, "{summary:?}");
    assert_eq!(
        summary.misses, 0,
        "valid scans answered within the budget: {summary:?}"
    );
    assert_eq!(summary.gaps, expected_gaps, "{summary:?}");
    assert_eq!(summary.resets, expected_resets, "{summary:?}");
    assert_eq!(summary.stamps_flagged, expected_flagged, "{summary:?}");
    let total_rejected: u64 = expected_rejections.values().sum();
    assert_eq!(summary.bad_scans, total_rejected, "{summary:?}");
    for reason in ScanRejection::ALL {
        let want = expected_rejections.get(reason.name()).copied().unwrap_or(0);
        assert_eq!(
            summary.rejections.get(reason),
            want,
            "summary rejections for {}: {summary:?}",
            reason.name()
        );
    }
    // Each hostile header family is covered.
    assert!(expected_rejections.len() >= 5, "{expected_rejections:?}");
}
