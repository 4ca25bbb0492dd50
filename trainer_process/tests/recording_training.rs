//! `trainer_process --source recording`: a recording the test writes (a
//! simulated run recorded to MCAP, as `deeptrack record` would, with its
//! ground truth) trains the network unsupervised and supervised, and the loss
//! of the held-back time span, logged at every checkpoint, falls clearly below
//! its value at the untrained start.

use std::path::Path;
use std::process::Command;

use common::msg::{GridGeometry, ScanMsg};
use recording::RecordedScan;
use recording::mcap::{McapWriter, WriterOptions};
use recording::ros2::{Header, Time, Truth};
use simulator::{SimConfig, Simulator};
use test_support::{ScratchDir, tiny_grid, tiny_grid_args};

const FRAMES: usize = 600;

/// `FRAMES` scans of one simulated run on the tiny grid, as an MCAP file,
/// with each scan's truth on `/deeptrack/truth` when `with_truth`.
fn write_recording(path: &Path, with_truth: bool) {
    let config = SimConfig {
        grid: tiny_grid(),
        min_objects: 1,
        max_objects: 3,
        ..SimConfig::default()
    };
    let mut sim = Simulator::new(config, 7).unwrap();
    // SAFETY: all-zero bytes are a valid ScanMsg (integers and floats only).
    let mut msg: Box<ScanMsg> = unsafe { test_support::boxed_filled(0) };
    let mut writer = McapWriter::create(path, &WriterOptions::default()).unwrap();
    for i in 0..FRAMES as u64 {
        sim.step();
        sim.scan_into_msg(&mut msg);
        msg.stamp_ns = 1_000_000_000 + i * 100_000_000;
        writer
            .write_scan("/scan", &RecordedScan::from_scan_msg(&msg, "laser"))
            .unwrap();
        if with_truth {
            let mut cells = vec![0u8; tiny_grid().cells()];
            sim.truth_into(&mut cells).unwrap();
            let truth = Truth {
                header: Header {
                    stamp: Time::from_ns(msg.stamp_ns),
                    frame_id: "laser".into(),
                },
                seq: i,
                episode: 0,
                geometry: GridGeometry::from(&tiny_grid()),
                objects: Vec::new(),
                cells,
            };
            writer
                .write("/deeptrack/truth", msg.stamp_ns, msg.stamp_ns, &truth)
                .unwrap();
        }
    }
    writer.finish().unwrap();
}

/// The `held-back loss L over N windows at iteration I` lines: `(I, L, N)`.
fn held_back_losses(stderr: &str) -> Vec<(u64, f32, usize)> {
    stderr
        .lines()
        .filter_map(|line| {
            let rest = line.split("held-back loss ").nth(1)?;
            let words: Vec<&str> = rest.split_whitespace().collect();
            // "L over N windows at iteration I"
            Some((
                words.get(6)?.parse().ok()?,
                words.first()?.parse().ok()?,
                words.get(2)?.parse().ok()?,
            ))
        })
        .collect()
}

/// Trains 200 iterations on a recorded run in `mode` and checks the
/// held-back loss falls to below 0.7 of its start.
fn held_back_loss_falls(mode: &str) {
    let dir = ScratchDir::new(&format!("recording-training-{mode}"));
    let recording = dir.join("run.mcap");
    write_recording(&recording, true);
    let output = Command::new(env!("CARGO_BIN_EXE_trainer_process"))
        .args(tiny_grid_args())
        .args(["--source", "recording", "--mode", mode, "--recording"])
        .arg(&recording)
        .args([
            "--validation-fraction",
            "0.2",
            "--seq-len",
            "20",
            "--batch",
            "2",
            "--optimizer",
            "adam",
            "--lr",
            "0.01",
            "--dropout",
            "official",
            "--iterations",
            "200",
            "--publish-every",
            "0",
            "--checkpoint-every",
            "100",
            "--checkpoint-dir",
        ])
        .arg(dir.join("checkpoints"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "trainer failed:\n{stderr}");
    assert!(
        stderr.contains("recordings: 1 recordings, 600 frames (480 for training, 120 held back)"),
        "{stderr}"
    );
    let losses = held_back_losses(&stderr);
    let iterations: Vec<u64> = losses.iter().map(|l| l.0).collect();
    assert_eq!(iterations, [0, 100, 200], "{stderr}");
    // 120 held-back frames hold six 20-step windows.
    assert!(losses.iter().all(|l| l.2 == 6), "{losses:?}");
    let (first, last) = (losses[0].1, losses[2].1);
    assert!(
        last.is_finite() && last < 0.7 * first,
        "held-back loss {first} -> {last}: not clearly lower\n{stderr}"
    );
}

#[test]
fn training_on_a_recording_lowers_the_loss_of_its_held_back_span() {
    held_back_loss_falls("unsupervised");
}

#[test]
fn supervised_training_on_a_recorded_simulation_lowers_its_held_back_loss() {
    held_back_loss_falls("supervised");
}

#[test]
fn recording_flags_are_checked_before_training() {
    let dir = ScratchDir::new("recording-flags");
    let trainer = |args: &[&str]| {
        let output = Command::new(env!("CARGO_BIN_EXE_trainer_process"))
            .args(tiny_grid_args())
            .args(["--publish-every", "0"])
            .args(args)
            .output()
            .unwrap();
        assert!(!output.status.success(), "{args:?} was accepted");
        String::from_utf8_lossy(&output.stderr).into_owned()
    };
    let missing = dir.arg("missing.mcap");
    assert!(trainer(&["--source", "recording"]).contains("--recording is invalid"));
    assert!(trainer(&["--recording", &missing]).contains("only with --source recording"));
    assert!(
        trainer(&[
            "--source",
            "recording",
            "--recording",
            &missing,
            "--validation-fraction",
            "1"
        ])
        .contains("--validation-fraction is invalid")
    );
    let no_truth = dir.join("no-truth.mcap");
    write_recording(&no_truth, false);
    let supervised = trainer(&[
        "--source",
        "recording",
        "--recording",
        no_truth.to_str().unwrap(),
        "--mode",
        "supervised",
    ]);
    assert!(
        supervised.contains("no-truth.mcap")
            && supervised.contains("holds no deeptrack_msgs/msg/Truth"),
        "{supervised}"
    );
    let unreadable = trainer(&["--source", "recording", "--recording", &missing]);
    assert!(unreadable.contains("missing.mcap"), "{unreadable}");
    assert_eq!(unreadable.lines().count(), 1, "{unreadable}");
}

/// Runs `trainer_process --source recording` on `recording` (20-step
/// windows, 20% held back) with `args`; returns its stderr, failing the
/// test if it fails.
fn train_on(recording: &Path, args: &[&str]) -> String {
    let output = Command::new(env!("CARGO_BIN_EXE_trainer_process"))
        .args(tiny_grid_args())
        .args(["--source", "recording", "--recording"])
        .arg(recording)
        .args(["--validation-fraction", "0.2", "--seq-len", "20"])
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(output.status.success(), "trainer failed:\n{stderr}");
    stderr
}

#[test]
fn the_gate_scores_snapshots_on_the_held_back_span_and_keeps_bad_ones_back() {
    let dir = ScratchDir::new("recording-gate");
    let recording = dir.join("run.mcap");
    write_recording(&recording, false);
    let good = dir.join("good.safetensors");
    let good_arg = good.to_str().unwrap();
    // The incumbent: trained on the recording, published nowhere.
    let args = ["--optimizer", "adam", "--lr", "0.01", "--iterations", "200"];
    train_on(
        &recording,
        &[&args[..], &["--publish-every", "0", "--out", good_arg]].concat(),
    );

    let pipeline = test_support::Pipeline::new("recording_gate");
    let ipc = pipeline.args();
    let ipc: Vec<&str> = ipc.iter().map(String::as_str).collect();
    let gated = [
        &ipc[..],
        &["--init-weights", good_arg, "--publish-every", "10"],
    ]
    .concat();
    // Gone bad on purpose: every snapshot calls the unseen occupied.
    let bad = train_on(
        &recording,
        &[
            &gated[..],
            &[
                "--optimizer",
                "adam",
                "--lr",
                "0.01",
                "--positive-weight",
                "1000",
                "--iterations",
                "60",
            ],
        ]
        .concat(),
    );
    // 120 held-back frames, all within the default 200-step window.
    assert!(
        bad.contains("snapshot gate on: each snapshot is scored on 120 held-back steps"),
        "{bad}"
    );
    assert!(
        bad.contains("snapshot at iteration 10 not published since"),
        "{bad}"
    );
    assert!(bad.contains("snapshot_version=0"), "{bad}");
    // The benign recipe from the same weights: published, and its last
    // snapshot kept for a resumed run's gate.
    let checkpoints = dir.join("checkpoints");
    let benign = train_on(
        &recording,
        &[
            &gated[..],
            &[
                "--optimizer",
                "adam",
                "--lr",
                "0.00001",
                "--iterations",
                "20",
                "--checkpoint-dir",
            ],
            &[checkpoints.to_str().unwrap()],
        ]
        .concat(),
    );
    assert!(!benign.contains("not published"), "{benign}");
    assert!(benign.contains("snapshot_version=2"), "{benign}");
    let (_, meta) =
        network::weight_file::load(&checkpoints.join(trainer_process::run::PUBLISHED_FILE))
            .unwrap();
    assert_eq!(meta.iteration, 20);
}
