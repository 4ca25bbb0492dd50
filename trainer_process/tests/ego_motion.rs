//! Ego-motion compensation in training: a CARMEN log the test writes (a
//! robot driving a circle in a walled room, turning as it goes, so every
//! step rotates and moves by less than a cell) carries its poses into the
//! training windows; the trainer follows them by default and trains with a
//! finite loss; `--ego-motion off` changes the gradient of that moving
//! recording and leaves a stationary one's bit for bit; the jump bound
//! applies as in the filter; poses without a grid geometry, or too few of
//! them, are refused by name.

use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;

use common::grid::Observation;
use network::loss::TargetOccupied;
use network::model::Params;
use network::warp::EgoConfig;
use test_support::{ScratchDir, tiny_grid, tiny_grid_args};
use trainer_process::source::recording::{RecordingSource, WindowDraw};
use trainer_process::train::{Sequence, Trainer, TrainerConfig};

const FRAMES: usize = 80;
const STEPS: usize = 20;
const BEAMS: usize = 180;

/// The laser pose of frame `i`: on a circle of 1.5 m about the room's
/// centre, heading along it (0.06 m and 0.04 rad a frame), or at the
/// circle's start throughout when not `moving`.
fn pose(i: usize, moving: bool) -> (f64, f64, f64) {
    let a = if moving { 0.04 * i as f64 } else { 0.0 };
    (
        1.5 * a.cos(),
        1.5 * a.sin(),
        a + std::f64::consts::FRAC_PI_2,
    )
}

/// The range from `(x, y)` along `bearing` to the walls of the room
/// `[-4, 4] × [-3, 3]` metres.
fn range_to_walls(x: f64, y: f64, bearing: f64) -> f64 {
    let (dx, dy) = (bearing.cos(), bearing.sin());
    let along = |p: f64, d: f64, lo: f64, hi: f64| {
        if d > 1e-12 {
            (hi - p) / d
        } else if d < -1e-12 {
            (lo - p) / d
        } else {
            f64::INFINITY
        }
    };
    along(x, dx, -4.0, 4.0).min(along(y, dy, -3.0, 3.0))
}

/// A CARMEN log of `FRAMES` 180° front-laser scans of the room.
fn write_log(path: &Path, moving: bool) {
    let mut text = String::from("PARAM robot_front_laser_max 8.0\n");
    for i in 0..FRAMES {
        let (x, y, yaw) = pose(i, moving);
        let _ = write!(text, "FLASER {BEAMS}");
        for k in 0..BEAMS {
            let bearing =
                yaw - std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::PI / 180.0;
            let _ = write!(text, " {:.3}", range_to_walls(x, y, bearing));
        }
        let stamp = 0.1 * i as f64;
        let _ = writeln!(text, " {x} {y} {yaw} {x} {y} {yaw} {stamp} host {stamp}");
    }
    std::fs::write(path, text).unwrap();
}

/// Two training windows of the log at `path`, with their poses.
fn windows(path: &Path) -> Vec<Sequence> {
    let grid = tiny_grid();
    let source = RecordingSource::load(
        &[path.to_owned()],
        None,
        grid,
        STEPS,
        0.0,
        TargetOccupied::Official,
        false,
        |_| {},
    )
    .unwrap();
    [0, 40]
        .into_iter()
        .map(|start| {
            let mut sequence = Sequence {
                observations: vec![Observation::empty(&grid); STEPS],
                truth: None,
                targets: None,
                poses: vec![None; STEPS],
            };
            source.fill(
                WindowDraw {
                    recording: 0,
                    start,
                },
                &mut sequence.observations,
                None,
                None,
                Some(&mut sequence.poses),
            );
            sequence
        })
        .collect()
}

/// A trainer for the tiny grid with `ego` and the gradient of `batch`
/// under one dropout draw.
fn gradient(batch: &[Sequence], ego: EgoConfig) -> (f32, Params) {
    let grid = tiny_grid();
    let config = TrainerConfig {
        max_sequence_len: STEPS,
        ego_motion: ego,
        grid: Some(grid),
        ..TrainerConfig::official(3)
    };
    let mut trainer = Trainer::new(Params::init(&grid, 5), config).unwrap();
    let loss = trainer.held_out_loss(batch, 11).unwrap();
    (loss, trainer.gradient().clone())
}

fn off() -> EgoConfig {
    EgoConfig {
        enabled: false,
        ..EgoConfig::default()
    }
}

fn bits(p: &Params) -> Vec<u32> {
    p.tensors()
        .iter()
        .flat_map(|t| t.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
        .collect()
}

#[test]
fn recorded_poses_reach_the_windows_and_change_the_gradient_only_when_moving() {
    let dir = ScratchDir::new("ego-motion-gradient");
    let (moving, still) = (dir.join("moving.log"), dir.join("still.log"));
    write_log(&moving, true);
    write_log(&still, false);

    let batch = windows(&moving);
    // Every frame's pose, as logged (the second window starts at frame 40).
    for (sequence, start) in batch.iter().zip([0, 40]) {
        for (t, p) in sequence.poses.iter().enumerate() {
            let (x, y, yaw) = pose(start + t, true);
            let p = p.expect("every CARMEN laser line carries a pose");
            assert!(
                (p.x - x).abs() < 1e-9 && (p.y - y).abs() < 1e-9 && (p.yaw - yaw).abs() < 1e-9,
                "frame {}: {p:?}",
                start + t
            );
        }
    }
    let (loss_on, on) = gradient(&batch, EgoConfig::default());
    let (loss_off, plain) = gradient(&batch, off());
    assert!(loss_on.is_finite() && loss_off.is_finite());
    assert_ne!(loss_on, loss_off, "the warp leaves the loss unchanged");
    let differing = on
        .tensors()
        .iter()
        .zip(plain.tensors())
        .filter(|(a, b)| a[..] != b[..])
        .count();
    assert_eq!(
        differing, 7,
        "every parameter group's gradient moves with the warp"
    );
    // A jump bound below the step's 6 cm restarts every step from b_0:
    // another gradient again.
    let (_, jumping) = gradient(
        &batch,
        EgoConfig {
            max_jump_m: 0.01,
            ..EgoConfig::default()
        },
    );
    assert_ne!(bits(&jumping), bits(&on));
    assert_ne!(bits(&jumping), bits(&plain));

    // The same room seen from a scanner that stands still: on and off are
    // the same computation, bit for bit.
    let batch = windows(&still);
    assert!(batch[0].poses.iter().all(Option::is_some));
    let (loss_on, on) = gradient(&batch, EgoConfig::default());
    let (loss_off, plain) = gradient(&batch, off());
    assert_eq!(loss_on.to_bits(), loss_off.to_bits());
    assert_eq!(bits(&on), bits(&plain));
}

#[test]
fn a_moving_recording_trains_with_finite_losses() {
    let dir = ScratchDir::new("ego-motion-train");
    let log = dir.join("moving.log");
    write_log(&log, true);
    let batch = windows(&log);
    let grid = tiny_grid();
    let config = TrainerConfig {
        max_sequence_len: STEPS,
        grid: Some(grid),
        ..TrainerConfig::official(4)
    };
    let mut trainer = Trainer::new(Params::init(&grid, 6), config).unwrap();
    for _ in 0..5 {
        let stats = trainer.train_iteration(&batch).unwrap();
        assert!(
            stats.loss.is_finite() && stats.grad_norm.is_finite(),
            "{stats:?}"
        );
    }
    assert_eq!(trainer.iterations(), 5);
}

/// Runs `trainer_process --source recording` on `log` with `args`.
fn trainer(log: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trainer_process"))
        .args(tiny_grid_args())
        .args(["--source", "recording", "--recording"])
        .arg(log)
        .args([
            "--validation-fraction",
            "0.2",
            "--seq-len",
            "20",
            "--iterations",
            "3",
            "--publish-every",
            "0",
        ])
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn the_trainer_binary_follows_the_poses_and_checks_the_jump_flags() {
    let dir = ScratchDir::new("ego-motion-cli");
    let log = dir.join("moving.log");
    write_log(&log, true);
    for args in [&[][..], &["--ego-motion", "off"][..]] {
        let output = trainer(&log, args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "{args:?}:\n{stderr}");
        assert!(
            stderr.contains("recordings: 1 recordings, 80 frames"),
            "{stderr}"
        );
    }
    for (flag, value) in [("--max-pose-jump", "0"), ("--max-pose-jump-deg", "200")] {
        let output = trainer(&log, &[flag, value]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{flag} {value} was accepted");
        assert!(
            stderr.contains(&format!("Unable to use {flag} {value}")),
            "{stderr}"
        );
        assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    }
}

#[test]
fn poses_without_a_geometry_or_too_few_of_them_are_refused() {
    use trainer_process::train::TrainerError;
    let dir = ScratchDir::new("ego-motion-refused");
    let log = dir.join("moving.log");
    write_log(&log, true);
    let mut batch = windows(&log);
    let grid = tiny_grid();
    let config = TrainerConfig {
        max_sequence_len: STEPS,
        ..TrainerConfig::official(3)
    };
    // No grid geometry to turn metres into cells: refused while on ...
    let mut trainer = Trainer::new(Params::init(&grid, 5), config).unwrap();
    assert_eq!(
        trainer.batch_gradient(&batch),
        Err(TrainerError::NoGeometry { index: 0 })
    );
    // ... and ignored when off.
    let mut off_trainer = Trainer::new(
        Params::init(&grid, 5),
        TrainerConfig {
            ego_motion: off(),
            ..config
        },
    )
    .unwrap();
    assert!(off_trainer.batch_gradient(&batch).unwrap().is_finite());
    // A geometry of another size than the network's.
    let other = common::geometry::GridSpec { width: 17, ..grid };
    let e = Trainer::new(
        Params::init(&grid, 5),
        TrainerConfig {
            grid: Some(other),
            ..config
        },
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            TrainerError::Geometry {
                width: 16,
                grid_width: 17,
                ..
            }
        ),
        "{e}"
    );
    // Fewer poses than steps.
    batch[1].poses.truncate(STEPS - 1);
    let mut trainer = Trainer::new(
        Params::init(&grid, 5),
        TrainerConfig {
            grid: Some(grid),
            ..config
        },
    )
    .unwrap();
    let e = trainer.batch_gradient(&batch).unwrap_err();
    assert_eq!(
        e,
        TrainerError::MissingPoses {
            index: 1,
            steps: STEPS,
            found: STEPS - 1
        }
    );
    assert!(
        e.to_string().starts_with("Unable to train on sequence 1"),
        "{e}"
    );
}
