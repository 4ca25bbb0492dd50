//! `deeptrack eval --recording` as a user runs it: the real binary on CARMEN
//! logs this test writes (a static half-room seen by a 180° front laser, with
//! a mover appearing while the input is blank), a log cut short, and files
//! that are not recordings. The counting itself is checked against
//! hand-computed figures in `src/eval/recorded.rs`.

mod support;

use std::fmt::Write as _;
use std::process::{Command, Output};

use deeptrack::eval::recorded::RecordedReport;
use support::ScratchDir;

fn deeptrack(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_deeptrack"))
        .args(args)
        .output()
        .expect("the deeptrack binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Scans in the log: two cycles of the official 10 shown / 10 blanked.
const SCANS: usize = 40;
/// Beams of CARMEN's 180° front laser at 1°, beam 0 at −90°.
const BEAMS: usize = 180;

/// A CARMEN log: every beam ends on a wall 5 m away, except that in scans
/// 13..17 (blanked frames k = 4..7 of the first cycle) a mover stands 3 m
/// ahead across beams 80..100 — cells that the last shown scan (9) saw free.
fn log_text(scans: usize) -> String {
    let mut text =
        String::from("# written by tests/eval_recording.rs\nPARAM robot_front_laser_max 8.0\n");
    for i in 0..scans {
        let _ = write!(text, "FLASER {BEAMS}");
        for b in 0..BEAMS {
            let mover = (13..17).contains(&i) && (80..100).contains(&b);
            let _ = write!(text, " {}", if mover { "3.00" } else { "5.00" });
        }
        let t = i as f64 * 0.1;
        let _ = writeln!(text, " 0 0 0 0 0 0 {t:.3} testhost {t:.3}");
    }
    text
}

fn eval_json(args: &[&str]) -> RecordedReport {
    let o = deeptrack(args);
    assert!(o.status.success(), "{}", stderr(&o));
    serde_json::from_slice(&o.stdout).expect("eval --recording --json prints its report")
}

#[test]
fn a_mover_in_blanked_frames_is_missed_by_last_seen_and_counted_as_moved_in() {
    let dir = ScratchDir::new("eval-recording");
    let log = dir.join("room.log");
    std::fs::write(&log, log_text(SCANS)).unwrap();
    let report = eval_json(&["eval", "--recording", log.to_str().unwrap(), "--json"]);
    assert_eq!(report.files.len(), 1);
    let file = &report.files[0];
    assert_eq!((file.frames, file.rejected), (SCANS as u64, 0));
    assert_eq!(file.format, "CARMEN log");
    assert_eq!(file.read_end, "complete");
    assert_eq!((report.shown, report.blanked), (10, 10));
    let last_seen = &file.scores.last_seen;
    // The wall never moves: whatever last seen calls occupied still is.
    assert_eq!(last_seen.blind_precision, 1.0);
    // The mover's cells are occupied in the blanked scans and last seen says free.
    assert!(last_seen.blind_recall < 1.0, "{last_seen:?}");
    assert!(last_seen.moved_in_cells > 0, "{last_seen:?}");
    assert_eq!(last_seen.moved_in_recall, 0.0);
    // Before the mover (k = 1..3) and after it (k = 8..10) the scene is the
    // last shown one exactly.
    for k in [1, 2, 3, 8, 9, 10] {
        assert_eq!(last_seen.f1_by_k[k - 1], 1.0, "k = {k}: {last_seen:?}");
    }
    assert!(last_seen.f1_by_k[4] < 1.0);
    // Observation only sees nothing in a blanked frame.
    let observation_only = &file.scores.observation_only;
    assert_eq!(observation_only.blind_recall, 0.0);
    assert_eq!(observation_only.moved_in_cells, last_seen.moved_in_cells);
    // One file: the pooled figures are that file's.
    assert_eq!(report.all, file.scores);
    assert_eq!(report.all.network.f1_by_k.len(), 10);
}

#[test]
fn spans_files_and_a_log_cut_short_are_each_accounted() {
    let dir = ScratchDir::new("eval-recording-spans");
    let whole = dir.join("whole.log");
    std::fs::write(&whole, log_text(SCANS)).unwrap();
    // Cut in the middle of scan 25's line: 25 complete scans remain.
    let text = log_text(SCANS);
    let line_starts: Vec<usize> = text.match_indices("FLASER").map(|(i, _)| i).collect();
    let cut = dir.join("cut.log");
    std::fs::write(&cut, &text[..line_starts[25] + 40]).unwrap();
    let report = eval_json(&[
        "eval",
        "--recording",
        whole.to_str().unwrap(),
        cut.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(report.files[1].frames, 25);
    assert!(
        report.files[1].read_end.contains("truncated"),
        "{:?}",
        report.files[1]
    );
    let pooled = report.all.last_seen.blind_cells;
    let each: u64 = report
        .files
        .iter()
        .map(|f| f.scores.last_seen.blind_cells)
        .sum();
    assert_eq!(pooled, each);
    // A held-back span: scans at 1.0 s (index 10) up to 2.0 s.
    let span = eval_json(&[
        "eval",
        "--recording",
        whole.to_str().unwrap(),
        "--start",
        "1.0",
        "--end",
        "2.0",
        "--json",
    ]);
    assert_eq!(span.files[0].frames, 10);
}

#[test]
fn a_file_that_is_no_recording_is_one_line_naming_it() {
    let dir = ScratchDir::new("eval-recording-bad");
    let bad = dir.join("notes.bin");
    std::fs::write(&bad, [0u8, 1, 2, 3, 0xff, 0xfe]).unwrap();
    let o = deeptrack(&["eval", "--recording", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("notes.bin") && err.contains("no known recording format"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    let missing = dir.join("missing.bag");
    let o = deeptrack(&["eval", "--recording", missing.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("missing.bag"), "{}", stderr(&o));
}

/// `deeptrack validate --recording --held-back`: every checkpoint of a run
/// trained on the log is scored on the span the trainer held back, the same
/// frames `eval --recording --held-back` scores (so its last-seen figures are
/// eval's), and the pick is the best blind F1.
#[test]
fn validate_scores_each_checkpoint_on_the_held_back_span() {
    let dir = ScratchDir::new("validate-recording");
    let log = dir.join("room.log");
    std::fs::write(&log, log_text(100)).unwrap();
    let checkpoints = dir.join("checkpoints");
    let trainer = support::binary("trainer_process");
    let trained = Command::new(&trainer.path)
        .args(&trainer.leading_args)
        .args(["--source", "recording", "--recording"])
        .arg(&log)
        .args([
            "--validation-fraction",
            "0.4",
            "--seq-len",
            "20",
            "--batch",
            "1",
        ])
        .args([
            "--iterations",
            "4",
            "--publish-every",
            "0",
            "--checkpoint-every",
            "2",
        ])
        .arg("--checkpoint-dir")
        .arg(&checkpoints)
        .output()
        .unwrap();
    assert!(trained.status.success(), "{}", stderr(&trained));
    let o = deeptrack(&[
        "validate",
        checkpoints.to_str().unwrap(),
        "--every",
        "0",
        "--recording",
        log.to_str().unwrap(),
        "--held-back",
        "0.4",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: deeptrack::eval::validate_recorded::RecordedValidation =
        serde_json::from_slice(&o.stdout).expect("validate --recording --json prints its report");
    let iterations: Vec<u64> = v.checkpoints.iter().map(|c| c.iteration).collect();
    assert_eq!(iterations, [2, 4]);
    assert_eq!(v.frames, 40, "the last 40% of 100 scans");
    // The best blind F1; among equals the earlier iteration.
    let top = v
        .checkpoints
        .iter()
        .map(|c| c.figures.blind_f1)
        .fold(f64::MIN, f64::max);
    let best = v
        .checkpoints
        .iter()
        .find(|c| c.figures.blind_f1 == top)
        .unwrap();
    assert_eq!(v.best, best.path);
    // The same frames as eval's held-back span, where last seen scores the same.
    let report = eval_json(&[
        "eval",
        "--recording",
        log.to_str().unwrap(),
        "--held-back",
        "0.4",
        "--json",
    ]);
    assert_eq!(report.files[0].frames, 40);
    assert_eq!(report.all.last_seen, v.last_seen);
    // The flags that do not apply to recordings are refused in one line.
    let plot = deeptrack(&[
        "validate",
        checkpoints.to_str().unwrap(),
        "--recording",
        log.to_str().unwrap(),
        "--plot",
        dir.join("p.png").to_str().unwrap(),
    ]);
    assert!(!plot.status.success());
    assert!(stderr(&plot).contains("--plot"), "{}", stderr(&plot));
    let fraction = deeptrack(&[
        "eval",
        "--recording",
        log.to_str().unwrap(),
        "--held-back",
        "1.5",
    ]);
    assert!(!fraction.status.success());
    assert!(
        stderr(&fraction).contains("--held-back 1.5"),
        "{}",
        stderr(&fraction)
    );
}

#[test]
fn a_driving_robot_is_scored_with_its_motion_beside_the_network_without_it() {
    let dir = ScratchDir::new("eval-recording-drive");
    let log = dir.join("corridor.log");
    std::fs::write(&log, support::carmen_corridor(SCANS)).unwrap();
    let args = ["eval", "--weights", "people-indoor", "--recording"];
    let report = eval_json(&[&args[..], &[log.to_str().unwrap(), "--json"]].concat());
    let all = &report.all;
    let uncompensated = all
        .network_no_ego_motion
        .as_ref()
        .expect("a moving recording reports the network without ego-motion");
    // The last seen memory moves with the robot: a static corridor stays
    // where it is in every blanked frame, but for what enters the view.
    assert!(all.last_seen.blind_f1 > 0.8, "{:?}", all.last_seen);
    assert_ne!(uncompensated.blind_f1, all.network.blind_f1);
    // Moved-in cells compare two sensor frames: not counted when moving.
    for fig in [&all.network, uncompensated, &all.last_seen] {
        assert_eq!(fig.moved_in_cells, 0);
    }
    // The stationary room has no motion: no extra row.
    let room = dir.join("room.log");
    std::fs::write(&room, log_text(SCANS)).unwrap();
    let report = eval_json(&[&args[..], &[room.to_str().unwrap(), "--json"]].concat());
    assert!(report.all.network_no_ego_motion.is_none());
    // The table names the extra row.
    let o = deeptrack(&[&args[..], &[log.to_str().unwrap()]].concat());
    assert!(String::from_utf8_lossy(&o.stdout).contains("network, no ego"));
}
