//! `deeptrack view --plain` against live pipelines: the real simulator and
//! filter (truth present: a live occluded-cell F1), and a scan/occupancy
//! publisher in this test standing in for a real scanner (no truth).

mod support;

use std::io::Read;
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use common::geometry::GridSpec;
use common::ipc::Topic;
use common::msg::{GridGeometry, OccupancyMsg, ScanMsg};
use runtime::clock::now_ns;
use simulator::{SimConfig, Simulator};
use support::{Child, Pipeline};

/// A running `deeptrack view`; killed if the test fails before it exits.
struct View {
    child: std::process::Child,
}

impl View {
    fn start(pipeline: &Pipeline, extra: &[&str]) -> Self {
        let child = Command::new(env!("CARGO_BIN_EXE_deeptrack"))
            .arg("view")
            .args(pipeline.args())
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("deeptrack view starts");
        Self { child }
    }

    /// Whether it has exited.
    fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().expect("the view can be polled")
    }

    /// Its exit status and (unless taken) stdout, once it exits by itself (panics after
    /// `timeout`: a bound against hanging).
    fn finish(mut self, timeout: Duration) -> (ExitStatus, String) {
        let deadline = Instant::now() + timeout;
        let status = loop {
            if let Some(s) = self.exited() {
                break s;
            }
            assert!(
                Instant::now() < deadline,
                "the view did not exit within {timeout:?}"
            );
            std::thread::sleep(Duration::from_millis(10));
        };
        let mut out = String::new();
        if let Some(mut stdout) = self.child.stdout.take() {
            stdout.read_to_string(&mut out).unwrap();
        }
        (status, out)
    }
}

impl Drop for View {
    fn drop(&mut self) {
        if self.exited().is_none() {
            self.child.kill().ok();
            self.child.wait().ok();
        }
    }
}

/// The value of `key=` in a status line.
fn field<'a>(line: &'a str, key: &str) -> &'a str {
    line.split_whitespace()
        .find_map(|kv| kv.strip_prefix(key)?.strip_prefix('='))
        .unwrap_or_else(|| panic!("no {key}= in {line:?}"))
}

#[test]
fn view_reports_live_occluded_f1_from_the_real_simulator_and_filter() {
    let pipeline = Pipeline::new("view_live");
    let mut args = pipeline.args();
    args.extend(["--untrained", "--fifo-priority", "0", "--budget-ms", "1000"].map(String::from));
    let filter = Child::spawn("filter_process", &args);
    filter.wait_for_line(filter_process::READY_LINE, Duration::from_secs(30));
    let view = View::start(&pipeline, &["--plain", "--frames", "30"]);
    let mut args = pipeline.args();
    args.extend(["--rate-hz", "100", "--steps", "0"].map(String::from));
    let _sim = Child::spawn("sim_process", &args);

    let (status, out) = view.finish(Duration::from_secs(60));
    assert!(status.success(), "{status:?}\n{out}");
    let last = out.lines().last().expect("a final status line");
    assert!(last.starts_with("view: "), "{last}");
    assert_eq!(field(last, "frames"), "30", "{last}");
    assert_eq!(field(last, "truth"), "yes", "{last}");
    let f1: f64 = field(last, "occluded_f1").parse().expect("an F1 value");
    assert!((0.0..=1.0).contains(&f1), "{last}");
    let window: usize = field(last, "window").parse().unwrap();
    assert!((1..=30).contains(&window), "{last}");
    assert_eq!(field(last, "weights"), "v0", "{last}");
    assert_eq!(field(last, "bad_scans"), "0", "{last}");
}

#[test]
fn view_without_truth_shows_the_stream_and_says_there_is_no_truth() {
    let pipeline = Pipeline::new("view_notruth");
    let grid = GridSpec::default();
    let node = pipeline.ipc.node("view_test_publisher").unwrap();
    let scans = pipeline.ipc.publisher::<ScanMsg>(&node).unwrap();
    let occupancies = pipeline.ipc.publisher::<OccupancyMsg>(&node).unwrap();
    let wake = pipeline.ipc.notifier(&node, Topic::Occupancy).unwrap();
    let mut sim = Simulator::new(SimConfig::default(), 11).unwrap();
    let g = *sim.scan_geometry();

    let mut view = View::start(&pipeline, &["--plain", "--frames", "10"]);
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut seq = 0u64;
    // Publish like a scanner and a filter at ~200 Hz until the view has
    // seen its frames and exits.
    while view.exited().is_none() {
        assert!(Instant::now() < deadline, "the view did not exit");
        let stamp = now_ns();
        let mut sample = scans.loan_uninit().unwrap();
        // SAFETY: all-zero bytes are a valid ScanMsg (integers and floats).
        let scan = unsafe {
            sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
            sample.payload_mut().assume_init_mut()
        };
        scan.seq = seq;
        scan.stamp_ns = stamp;
        scan.beam_count = g.beam_count as u32;
        scan.angle_min = g.angle_min;
        scan.angle_increment = g.angle_increment;
        scan.range_min = g.range_min;
        scan.range_max = g.range_max;
        sim.scan_into(&mut scan.ranges).unwrap();
        // SAFETY: initialised above.
        unsafe { sample.assume_init() }.send().unwrap();

        let mut sample = occupancies.loan_uninit().unwrap();
        // SAFETY: all-zero bytes are a valid OccupancyMsg.
        let occ = unsafe {
            sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
            sample.payload_mut().assume_init_mut()
        };
        occ.seq = seq;
        occ.scan_stamp_ns = stamp;
        occ.geometry = GridGeometry::from(&grid);
        occ.weights_version = 4;
        occ.compute_ns = 250_000;
        occ.publish_stamp_ns = now_ns();
        // SAFETY: initialised above.
        unsafe { sample.assume_init() }.send().unwrap();
        wake.notify().unwrap();
        sim.step();
        seq += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
    let (status, out) = view.finish(Duration::from_secs(5));
    assert!(status.success(), "{status:?}\n{out}");
    let last = out.lines().last().expect("a final status line");
    assert_eq!(field(last, "frames"), "10", "{last}");
    assert_eq!(field(last, "truth"), "none", "{last}");
    assert_eq!(field(last, "occluded_f1"), "-", "{last}");
    assert_eq!(field(last, "weights"), "v4", "{last}");
    assert_eq!(field(last, "compute_ms"), "0.25", "{last}");
    assert_eq!(field(last, "bad_scans"), "0", "{last}");
}

#[test]
fn ctrl_c_restores_the_terminal() {
    use deeptrack::view::term::{ENTER, LEAVE};
    let pipeline = Pipeline::new("view_sigint");
    let mut view = View::start(&pipeline, &[]);
    // Wait (bounded) until it has taken over the screen, then interrupt it.
    let mut stdout = view.child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut head = vec![0u8; ENTER.len()];
        let ok = stdout.read_exact(&mut head).is_ok();
        tx.send((ok, head, stdout)).ok();
    });
    let (ok, head, mut stdout) = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("the view writes to the terminal");
    assert!(ok);
    assert_eq!(head, ENTER.as_bytes());
    // SAFETY: signalling our own child.
    unsafe { libc::kill(view.child.id() as i32, libc::SIGINT) };
    let mut rest = String::new();
    stdout.read_to_string(&mut rest).unwrap();
    let (status, _) = view.finish(Duration::from_secs(10));
    assert!(status.success(), "{status:?}");
    let (_, last) = rest.rsplit_once(LEAVE).expect("the terminal is restored");
    assert!(last.trim_start().starts_with("view: "), "{last:?}");
}

/// The frames of a drawn view's output as the terminal shows them: split
/// where each frame homes the cursor, escape codes dropped, lines split.
fn visible_frames(out: &str) -> Vec<Vec<String>> {
    let mut text = String::new();
    let mut chars = out.chars();
    while let Some(c) = chars.next() {
        if c != '\x1b' {
            text.push(c);
            continue;
        }
        // CSI: ESC [ parameters… final byte (@..~); "ESC [ H" homes the cursor.
        chars.next();
        let mut sequence = String::new();
        for c in chars.by_ref() {
            sequence.push(c);
            if ('@'..='~').contains(&c) {
                break;
            }
        }
        if sequence == "H" {
            text.push('\u{c}');
        }
    }
    text.split('\u{c}')
        .skip(1)
        .map(|frame| frame.split("\r\n").map(str::to_string).collect())
        .collect()
}

/// The drawn view against the real simulator and filter fits the terminal
/// it is given (here through `$COLUMNS` × `$LINES`: stdout is a pipe): at
/// 80×24 the panels are scaled down, at 200×60 shown whole; every frame has
/// the legend, the robot's marker on each panel and the status.
#[test]
fn the_drawn_view_fits_80x24_and_200x60() {
    use deeptrack::view::term::{LEAVE, ROBOT_MARK};
    let pipeline = Pipeline::new("view_fits");
    let filter = Child::spawn("filter_process", &support::filter_args(&pipeline, &[]));
    filter.wait_for_line(filter_process::READY_LINE, Duration::from_secs(30));
    let mut args = pipeline.args();
    args.extend(["--rate-hz", "100", "--steps", "0"].map(String::from));
    let _sim = Child::spawn("sim_process", &args);
    for (cols, rows) in [(80usize, 24usize), (200, 60)] {
        let child = Command::new(env!("CARGO_BIN_EXE_deeptrack"))
            .arg("view")
            .args(pipeline.args())
            .args(["--frames", "20"])
            .env("COLUMNS", cols.to_string())
            .env("LINES", rows.to_string())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("deeptrack view starts");
        let mut view = View { child };
        // Read while it draws: frames fill a pipe's buffer in a few redraws.
        let mut stdout = view.child.stdout.take().unwrap();
        let reader = std::thread::spawn(move || {
            let mut out = String::new();
            stdout.read_to_string(&mut out).map(|_| out)
        });
        let (status, _) = view.finish(Duration::from_secs(60));
        assert!(status.success(), "{status:?}");
        let out = reader.join().unwrap().unwrap();
        // What comes after leaving the alternate screen (the final status
        // line) is on the terminal's own screen, not in a frame.
        let (drawn, _) = out.split_once(LEAVE).expect("the terminal is restored");
        let frames = visible_frames(drawn);
        assert!(!frames.is_empty(), "{out:?}");
        for frame in &frames {
            assert!(frame.len() <= rows, "{cols}x{rows}: {frame:#?}");
            for line in frame {
                assert!(line.chars().count() <= cols, "{cols}x{rows}: {line:?}");
            }
            assert!(frame[0].contains(&pipeline.ipc.instance), "{frame:#?}");
            assert!(frame[1].starts_with("observation"), "{frame:#?}");
            let legend = frame.iter().find(|l| l.contains("seen free"));
            assert!(
                legend.is_some_and(|l| l.contains("robot") && l.contains(" m")),
                "{frame:#?}"
            );
            let marks: usize = frame.iter().map(|l| l.matches(ROBOT_MARK).count()).sum();
            assert_eq!(marks, 3 + 1, "{frame:#?}");
        }
        // The panels' rows: fewer than a full 50-row grid's 25 at 80×24.
        let last = frames.last().unwrap();
        let block_rows = last.iter().filter(|l| l.contains('▀')).count();
        if cols == 80 {
            assert!(block_rows < 25, "{block_rows}");
        } else {
            assert_eq!(block_rows, 25);
        }
    }
}
