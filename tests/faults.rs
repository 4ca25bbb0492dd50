//! The fault suite: `deeptrack demo` as a user runs it, with faults injected
//! into its children and into the launcher itself. Each test watches the
//! pipeline the way a consumer does — its own subscriber on the instance's
//! `scan` and `occupancy` topics — and counts answers, gaps and versions
//! rather than timing them; every wait is for a condition, with a deadline
//! only against hanging. Recovery times are printed (`fault: …` lines, run
//! with `--nocapture`), not asserted: they depend on the machine's load.
//!
//! The tests run one at a time: each is a whole pipeline whose filter is
//! pinned to core 0, and two at once would measure each other.

mod support;

use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::ipc::{IpcConfig, shm_files};
use common::msg::{OccupancyMsg, ScanMsg};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use support::{Child, Pipeline, ScratchDir};

/// One pipeline at a time (see the module docs).
static SERIAL: Mutex<()> = Mutex::new(());

/// The scanner rate of every test: enough scans to count in a few seconds.
const RATE_HZ: &str = "20";

/// Bound on any one wait: far above what a healthy run needs.
const PATIENCE: Duration = Duration::from_secs(90);

/// A `deeptrack demo --plain` on an instance of its own.
struct Demo {
    launcher: Child,
    ipc: IpcConfig,
    _pipeline: Pipeline,
}

impl Demo {
    fn start(tag: &str, extra: &[&str]) -> Self {
        let pipeline = Pipeline::new(tag);
        let mut args: Vec<String> = [
            "demo",
            "--plain",
            "--rate-hz",
            RATE_HZ,
            "--instance",
            &pipeline.ipc.instance,
        ]
        .map(String::from)
        .to_vec();
        args.extend(extra.iter().map(|s| s.to_string()));
        let launcher = Child::spawn("deeptrack", &args);
        let ipc = IpcConfig {
            instance: pipeline.ipc.instance.clone(),
            prefix: Some(format!("dt_demo_{}_", launcher.process.pid())),
        };
        Self {
            launcher,
            ipc,
            _pipeline: pipeline,
        }
    }

    /// The pids the launcher reported starting `role` with, in order.
    fn pids(&self, role: &str) -> Vec<u32> {
        let start = format!("deeptrack demo: started {role} (pid ");
        self.launcher
            .lines()
            .iter()
            .filter_map(|l| l.strip_prefix(&start)?.strip_suffix(')')?.parse().ok())
            .collect()
    }

    /// Waits until `role` has been started `n` times; returns the last pid.
    fn wait_started(&self, role: &str, n: usize) -> u32 {
        let deadline = Instant::now() + PATIENCE;
        loop {
            let pids = self.pids(role);
            if pids.len() >= n {
                return pids[n - 1];
            }
            assert!(
                Instant::now() < deadline,
                "{role} was not started {n} times: {:#?}",
                self.launcher.lines()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// SIGTERM (as Ctrl-C), then checks that it stopped cleanly: status 0,
    /// no child alive, no shared memory left.
    fn stop(mut self) -> Vec<String> {
        self.launcher.process.signal(libc::SIGTERM).unwrap();
        let status = self
            .launcher
            .process
            .wait_timeout(PATIENCE)
            .unwrap()
            .expect("the demo stops on SIGTERM");
        let lines = self.launcher.lines();
        assert!(status.success(), "{lines:#?}");
        for role in deeptrack::procs::ROLES {
            for pid in self.pids(role) {
                assert!(!alive(pid), "{role} (pid {pid}) outlived the demo");
            }
        }
        let left = common::ipc::shm_files(self.ipc.prefix.as_deref().unwrap()).unwrap();
        assert!(left.is_empty(), "shared memory left behind: {left:?}");
        lines
    }
}

/// Whether `pid` is a live process (a zombie is not).
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        stat.rsplit_once(") ")
            .is_some_and(|(_, s)| !s.starts_with('Z'))
    })
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: a plain kill(2) of a process the demo under test started.
    assert_eq!(unsafe { libc::kill(pid as i32, sig) }, 0, "kill {pid}");
}

/// One answer as a consumer saw it.
#[derive(Debug, Clone, Copy)]
struct Answer {
    at: Instant,
    seq: u64,
    weights_version: u64,
}

/// This test's own subscriber on the demo's `scan` and `occupancy` topics.
struct Tap {
    _node: Node<ipc::Service>,
    scan: Subscriber<ipc::Service, ScanMsg, ()>,
    occupancy: Subscriber<ipc::Service, OccupancyMsg, ()>,
    scans: Vec<(Instant, u64)>,
    answers: Vec<Answer>,
}

impl Tap {
    fn open(ipc: &IpcConfig) -> Self {
        let node = ipc.node("faults_tap").unwrap();
        Self {
            scan: ipc.subscriber::<ScanMsg>(&node).unwrap(),
            occupancy: ipc.subscriber::<OccupancyMsg>(&node).unwrap(),
            _node: node,
            scans: Vec::new(),
            answers: Vec::new(),
        }
    }

    fn poll(&mut self) {
        let at = Instant::now();
        while let Some(s) = self.scan.receive().unwrap() {
            self.scans.push((at, s.seq));
        }
        while let Some(a) = self.occupancy.receive().unwrap() {
            self.answers.push(Answer {
                at,
                seq: a.seq,
                weights_version: a.weights_version,
            });
        }
    }

    /// Polls until `done` holds; panics after [`PATIENCE`] naming `what`.
    fn until(&mut self, what: &str, mut done: impl FnMut(&Tap) -> bool) {
        let deadline = Instant::now() + PATIENCE;
        loop {
            self.poll();
            if done(self) {
                return;
            }
            assert!(Instant::now() < deadline, "{what} never happened");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// [`Demo::wait_started`], taking in answers meanwhile (the topics'
    /// buffers hold under a second of them).
    fn wait_started(&mut self, demo: &Demo, role: &str, n: usize) -> u32 {
        self.until(&format!("start {n} of {role}"), |_| {
            demo.pids(role).len() >= n
        });
        demo.pids(role)[n - 1]
    }

    /// The first answer received at or after `t`.
    fn first_answer_after(&self, t: Instant) -> Option<Answer> {
        self.answers.iter().find(|a| a.at >= t).copied()
    }

    /// How many answers were received after `t`.
    fn answers_after(&self, t: Instant) -> usize {
        self.answers.iter().filter(|a| a.at >= t).count()
    }

    /// Seq steps other than +1 between consecutive answers (a restarted
    /// scanner starts over at 0, which counts too).
    fn answer_gaps(&self) -> Vec<(u64, u64)> {
        self.answers
            .windows(2)
            .filter(|w| w[1].seq != w[0].seq + 1)
            .map(|w| (w[0].seq, w[1].seq))
            .collect()
    }

    /// Scans seen that never got an answer, among those before the last
    /// answered scan (later ones may still be in flight).
    fn unanswered_scans(&self) -> usize {
        let Some(last) = self.answers.last() else {
            return self.scans.len();
        };
        let answered: std::collections::HashSet<u64> = self.answers.iter().map(|a| a.seq).collect();
        let end = self
            .scans
            .iter()
            .rposition(|(_, s)| *s == last.seq)
            .unwrap_or(self.scans.len());
        self.scans[..end]
            .iter()
            .filter(|(_, s)| !answered.contains(s))
            .count()
    }
}

fn report(fault: &str, what: &str, lost: usize, recovery: Option<Duration>) {
    let recovery = recovery.map_or("-".into(), |d| format!("{:.2} s", d.as_secs_f64()));
    eprintln!("fault: {fault} | {what} | answers lost {lost} | recovery {recovery}");
}

#[test]
fn the_filter_answers_through_a_stopped_and_a_killed_trainer_which_resumes_its_versions() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let demo = Demo::start("faults_trainer", &[]);
    demo.wait_started("sim_process", 1);
    let mut tap = Tap::open(&demo.ipc);
    let mut ends = Vec::new();
    for (n, (sig, fault, how)) in [
        (libc::SIGTERM, "SIGTERM trainer", "exited with code 0"),
        (
            libc::SIGKILL,
            "kill -9 trainer",
            "killed by signal 9 (SIGKILL)",
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let trainer = tap.wait_started(&demo, "trainer_process", n + 1);
        // The filter runs this trainer's weights: a restart must not take
        // it back.
        let floor = tap.answers.last().map_or(0, |a| a.weights_version);
        tap.until("a snapshot of this trainer in the filter", |t| {
            t.answers
                .last()
                .is_some_and(|a| a.weights_version > floor + 1)
        });
        let before = tap.answers.last().unwrap().weights_version;
        let killed = Instant::now();
        signal(trainer, sig);
        tap.wait_started(&demo, "trainer_process", n + 2);
        tap.until("a snapshot of the restarted trainer in the filter", |t| {
            t.answers.last().is_some_and(|a| a.weights_version > before)
        });
        let newer = tap
            .answers
            .iter()
            .find(|a| a.weights_version > before)
            .copied()
            .unwrap();
        let answered_while_down = tap.answers_after(killed) - tap.answers_after(newer.at);
        assert!(
            answered_while_down > 0,
            "no answers while the trainer was down"
        );
        report(
            fault,
            &format!(
                "filter answered {answered_while_down} scans on v{before} until v{} of the resumed trainer",
                newer.weights_version
            ),
            tap.unanswered_scans(),
            Some(newer.at - killed),
        );
        ends.push(format!(
            "trainer_process (pid {trainer}) {how}; its last line was: "
        ));
    }
    // The filter answered every scan throughout, and its weights never went
    // back.
    assert_eq!(tap.answer_gaps(), [], "the filter skipped scans");
    assert_eq!(tap.unanswered_scans(), 0);
    let versions: Vec<u64> = tap.answers.iter().map(|a| a.weights_version).collect();
    assert!(
        versions.windows(2).all(|w| w[0] <= w[1]),
        "the weights went backwards: {versions:?}"
    );
    drop(tap);
    let lines = demo.stop();
    for end in ends {
        assert!(
            lines
                .iter()
                .any(|l| l.contains(&end) && l.contains("restarting it in")),
            "no line reports {end:?}: {lines:#?}"
        );
    }
    let resumed = lines.iter().filter(|l| l.contains("resuming from")).count();
    assert_eq!(
        resumed, 2,
        "the restarted trainers did not resume: {lines:#?}"
    );
}

/// Kills `role` with SIGKILL once the pipeline answers, and checks that it
/// answers again after the launcher restarted `role` (and nothing else).
fn recovers_from_kill_9_of(role: &str, tag: &str) {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let demo = Demo::start(tag, &["--no-trainer"]);
    demo.wait_started("sim_process", 1);
    let victim = demo.wait_started(role, 1);
    let mut tap = Tap::open(&demo.ipc);
    tap.until("20 answers", |t| t.answers.len() >= 20);
    let killed = Instant::now();
    signal(victim, libc::SIGKILL);
    tap.wait_started(&demo, role, 2);
    let restarted = Instant::now();
    tap.until("an answer after the restart", |t| {
        t.first_answer_after(restarted).is_some()
    });
    let back = tap.first_answer_after(restarted).unwrap();
    tap.until("20 answers after the restart", |t| {
        t.answers_after(restarted) >= 20
    });
    let lost = tap.unanswered_scans();
    // Only the victim was restarted.
    for other in ["filter_process", "sim_process"] {
        let expected = if other == role { 2 } else { 1 };
        assert_eq!(demo.pids(other).len(), expected, "{other}");
    }
    // One break in the answers' seqs: where a restarted scanner starts over,
    // or the scans a dead filter could not answer.
    let gaps = tap.answer_gaps();
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    if role == "sim_process" {
        assert_eq!(lost, 0, "the filter missed a scan");
    }
    report(
        &format!("kill -9 {role}"),
        &format!("restarted; answers again from seq {}", back.seq),
        lost,
        Some(back.at - killed),
    );
    drop(tap);
    let lines = demo.stop();
    let report = format!("{role} (pid {victim}) killed by signal 9 (SIGKILL); its last line was: ");
    assert!(
        lines
            .iter()
            .any(|l| l.contains(&report) && l.contains("restarting it in 500ms (restart 1 ")),
        "no line reports {report:?}: {lines:#?}"
    );
}

#[test]
fn kill_9_of_the_scanner_is_restarted_and_the_pipeline_answers_again() {
    recovers_from_kill_9_of("sim_process", "faults_scanner");
}

#[test]
fn kill_9_of_the_filter_is_restarted_and_the_pipeline_answers_again() {
    recovers_from_kill_9_of("filter_process", "faults_filter");
}

#[test]
fn a_stopped_filter_is_detected_as_frozen_killed_and_restarted() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let demo = Demo::start("faults_frozen", &["--no-trainer", "--answer-timeout", "1"]);
    demo.wait_started("sim_process", 1);
    let filter = demo.wait_started("filter_process", 1);
    let mut tap = Tap::open(&demo.ipc);
    tap.until("20 answers", |t| t.answers.len() >= 20);
    let frozen = Instant::now();
    signal(filter, libc::SIGSTOP);
    tap.wait_started(&demo, "filter_process", 2);
    let restarted = Instant::now();
    tap.until("an answer after the restart", |t| {
        t.first_answer_after(restarted).is_some()
    });
    let back = tap.first_answer_after(restarted).unwrap();
    assert!(
        !alive(filter),
        "the frozen filter (pid {filter}) is still alive"
    );
    let lines = demo.launcher.lines();
    let verdict = lines
        .iter()
        .find(|l| l.contains(&format!("filter_process (pid {filter}) was frozen (")))
        .unwrap_or_else(|| panic!("no line reports the frozen filter: {lines:#?}"));
    assert!(verdict.contains("killed (SIGKILL)"), "{verdict}");
    // The scans it held were answered by nobody; the scanner ran on.
    let lost = tap.unanswered_scans();
    assert!(lost > 0);
    assert_eq!(demo.pids("sim_process").len(), 1);
    report(
        "SIGSTOP filter (--answer-timeout 1)",
        "detected as frozen, SIGKILLed, restarted",
        lost,
        Some(back.at - frozen),
    );
    drop(tap);
    demo.stop();
}

#[test]
fn a_filter_that_fails_every_start_is_given_up_after_the_restart_limit_naming_it() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = ScratchDir::new("faults_give_up");
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, b"not a weight file").unwrap();
    let began = Instant::now();
    let mut demo = Demo::start(
        "faults_give_up",
        &[
            "--no-trainer",
            "--weights",
            bad.to_str().unwrap(),
            "--max-restarts",
            "2",
            "--restart-backoff",
            "0.05",
        ],
    );
    let status = demo
        .launcher
        .process
        .wait_timeout(PATIENCE)
        .unwrap()
        .expect("the demo gives up by itself");
    let lines = demo.launcher.lines();
    assert!(!status.success(), "{lines:#?}");
    assert_eq!(demo.pids("filter_process").len(), 3, "{lines:#?}");
    assert_eq!(demo.pids("sim_process").len(), 0, "{lines:#?}");
    let error = lines
        .iter()
        .find(|l| l.starts_with("deeptrack: error: "))
        .unwrap_or_else(|| panic!("no error line: {lines:#?}"));
    assert!(
        error.contains(
            "Unable to keep the pipeline running since filter_process failed 3 times in a row (--max-restarts 2); the last time, filter_process (pid "
        ) && error.contains("exited with code 1; its last line was: ")
            && error.contains("Unable to load the weights"),
        "{error}"
    );
    let left = common::ipc::shm_files(demo.ipc.prefix.as_deref().unwrap()).unwrap();
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
    report(
        "filter fails every start (--max-restarts 2)",
        "3 starts, then exit non-zero naming filter_process",
        0,
        None,
    );
    eprintln!("fault: give-up took {:.2} s", began.elapsed().as_secs_f64());
}

#[test]
fn kill_9_of_the_launcher_leaves_no_child_alive() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut demo = Demo::start("faults_launcher", &[]);
    demo.wait_started("sim_process", 1);
    let children: Vec<u32> = deeptrack::procs::ROLES
        .iter()
        .flat_map(|r| demo.pids(r))
        .collect();
    assert_eq!(children.len(), 3, "{:#?}", demo.launcher.lines());
    assert!(children.iter().all(|&p| alive(p)));
    demo.launcher.process.signal(libc::SIGKILL).unwrap();
    let killed = Instant::now();
    demo.launcher
        .process
        .wait_timeout(PATIENCE)
        .unwrap()
        .expect("the launcher dies");
    let deadline = Instant::now() + PATIENCE;
    while children.iter().any(|&p| alive(p)) {
        assert!(
            Instant::now() < deadline,
            "children outlived the launcher: {:?}",
            children.iter().filter(|&&p| alive(p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    report(
        "kill -9 launcher",
        "every child got SIGKILL (parent-death signal)",
        0,
        Some(killed.elapsed()),
    );
    // Nobody ran the killed launcher's cleanup: the next demo does (its
    // shared memory and the trainer's checkpoints).
    let prefix = demo.ipc.prefix.clone().unwrap();
    let checkpoints = std::env::temp_dir().join(format!(
        "deeptrack-demo-{}-trainer",
        demo.launcher.process.pid()
    ));
    assert!(
        !shm_files(&prefix).unwrap().is_empty(),
        "the killed demo left its shared memory"
    );
    let mut next = Demo::start("faults_launcher_next", &["--seconds", "1", "--no-trainer"]);
    let status = next
        .launcher
        .process
        .wait_timeout(PATIENCE)
        .unwrap()
        .expect("the next demo ends after --seconds 1");
    assert!(status.success(), "{:#?}", next.launcher.lines());
    let left = shm_files(&prefix).unwrap();
    assert!(
        left.is_empty(),
        "the next demo left the killed one's shared memory: {left:?}"
    );
    assert!(
        !checkpoints.exists(),
        "the next demo left the killed one's checkpoints"
    );
    assert!(
        next.launcher
            .lines()
            .iter()
            .any(|l| l.contains("left by demos that were killed")),
        "{:#?}",
        next.launcher.lines()
    );
}
