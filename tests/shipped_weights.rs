//! A real check of the shipped file: the default weights compiled into the
//! binaries load, and on held-out simulator sequences (never training
//! seeds) they beat the last-seen baseline on occluded-cell F1 — the
//! network fills in what the scanner cannot see better than memory alone.
//! Kept short (a few sequences); `deeptrack eval` reports the full figures.
//! And the demo's live fine-tune recipe keeps what they learned. The
//! weights fine-tuned on a driving robot (`weights/default-moving.safetensors`)
//! track it better compensated than not, and keep the stationary figures.

mod support;

use std::sync::OnceLock;
use std::time::Duration;

use deeptrack::eval::{EvalConfig, EvalReport, evaluate_weights};
use deeptrack::stages::fine_tune_args;
use deeptrack::weights_source::WeightsSource;
use simulator::EVAL_SEED_BASE;
use support::{Child, ScratchDir};

/// A few held-out sequences (never training seeds), short enough for the suite.
fn held_out() -> EvalConfig {
    EvalConfig {
        seeds: EVAL_SEED_BASE + 500..EVAL_SEED_BASE + 504,
        steps: 120,
        jobs: 2,
        ..EvalConfig::default()
    }
}

/// The shipped weights on [`held_out`], evaluated once for both tests.
fn shipped() -> &'static (EvalReport, WeightsSource) {
    static SHIPPED: OnceLock<(EvalReport, WeightsSource)> = OnceLock::new();
    SHIPPED.get_or_init(|| evaluate_weights(None, &held_out()).unwrap_or_else(|e| panic!("{e:#}")))
}

#[test]
fn the_shipped_weights_beat_last_seen_on_occluded_cells_of_held_out_sequences() {
    let (report, source) = shipped();
    assert!(source.path.is_none(), "no --weights: the embedded default");
    assert!(source.meta.iteration > 0, "the shipped weights are trained");
    let model = report.model.occluded.f1();
    let last_seen = report.last_seen.occluded.f1();
    let observation_only = report.observation_only.occluded.f1();
    println!(
        "shipped weights (iteration {}): occluded F1 model {model:.3}, last seen {last_seen:.3}, observation only {observation_only:.3}; visible F1 model {:.3}",
        source.meta.iteration,
        report.model.visible.f1()
    );
    assert!(
        model > last_seen + 0.05,
        "occluded F1 {model:.3} does not beat last-seen {last_seen:.3} by 0.05"
    );
    assert!(model > observation_only);
    assert!(
        report.model.all.bce() < report.last_seen.all.bce(),
        "model BCE {} vs last-seen {}",
        report.model.all.bce(),
        report.last_seen.all.bce()
    );
}

#[test]
fn the_live_fine_tune_recipe_keeps_what_the_shipped_weights_learned() {
    let scratch = ScratchDir::new("fine_tune");
    let out = scratch.join("tuned.safetensors");
    // The demo's trainer recipe on simulated sequences instead of the live
    // stream: 150 iterations, what the demo runs in its first half minute.
    let (_, meta) = network::weight_file::load_default().unwrap();
    let mut args = fine_tune_args(&meta);
    args.extend(
        [
            "--source",
            "sim",
            "--init-weights",
            "default",
            "--iterations",
            "150",
            "--publish-every",
            "0",
            "--out",
            &out.to_string_lossy(),
        ]
        .map(String::from),
    );
    let mut trainer = Child::spawn("trainer_process", &args);
    let status = trainer
        .process
        .wait_timeout(Duration::from_secs(120))
        .unwrap()
        .expect("150 small iterations finish");
    assert!(status.success(), "{status:?}: {:?}", trainer.lines());

    let (shipped, _) = shipped();
    let (tuned, _) = evaluate_weights(Some(&out), &held_out()).unwrap_or_else(|e| panic!("{e:#}"));
    let (occluded, tuned_occluded) = (shipped.model.occluded.f1(), tuned.model.occluded.f1());
    let (blind, tuned_blind) = (shipped.model.blind.f1(), tuned.model.blind.f1());
    println!(
        "live fine-tune, 150 iterations: occluded F1 {occluded:.3} -> {tuned_occluded:.3}, blind F1 {blind:.3} -> {tuned_blind:.3}"
    );
    // The trainer's defaults (Adagrad 0.01) fall to ≈ 0.27 and ≈ 0.09 here.
    assert!(
        tuned_occluded > occluded - 0.03,
        "occluded F1 {occluded:.3} -> {tuned_occluded:.3}"
    );
    assert!(
        tuned_blind > blind - 0.05,
        "blind F1 {blind:.3} -> {tuned_blind:.3}"
    );
}

/// `weights/default-moving.safetensors` on [`held_out`] sequences: driving
/// (the paper's world, `--robot-motion drive`) and standing still.
#[test]
fn the_moving_weights_track_a_driving_robot_compensated_and_keep_the_stationary_figures() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/default-moving.safetensors");
    let driving = EvalConfig {
        sim: simulator::SimConfig {
            robot: simulator::RobotMotion::Drive(simulator::DriveConfig::paper(1.0)),
            ..simulator::SimConfig::default()
        },
        ..held_out()
    };
    let (moving, source) =
        evaluate_weights(Some(&path), &driving).unwrap_or_else(|e| panic!("{e:#}"));
    assert!(source.meta.iteration > 0, "the moving weights are trained");
    let uncompensated = moving
        .model_uncompensated
        .as_ref()
        .expect("the robot drives");
    let k5 = |s: &deeptrack::eval::Scores| s.blind_f1_by_k()[4];
    println!(
        "moving weights, driving: occluded F1 {:.3} (no ego-motion {:.3}, last seen {:.3}), blind k=5 {:.3} ({:.3}, {:.3})",
        moving.model.occluded.f1(),
        uncompensated.occluded.f1(),
        moving.last_seen.occluded.f1(),
        k5(&moving.model),
        k5(uncompensated),
        k5(&moving.last_seen)
    );
    assert!(
        k5(&moving.model) > k5(uncompensated) + 0.03,
        "compensation helps blind frames"
    );
    assert!(k5(&moving.model) > k5(&moving.last_seen) + 0.2);
    assert!(moving.model.occluded.f1() > moving.last_seen.occluded.f1() + 0.2);
    // Standing still, within 0.02 of the default weights' figures.
    let (still, _) = evaluate_weights(Some(&path), &held_out()).unwrap_or_else(|e| panic!("{e:#}"));
    let (default, _) = shipped();
    for (what, ours, theirs) in [
        (
            "occluded F1",
            still.model.occluded.f1(),
            default.model.occluded.f1(),
        ),
        ("blind k=5 F1", k5(&still.model), k5(&default.model)),
    ] {
        assert!(
            ours >= theirs - 0.02,
            "standing still, {what} {ours:.3} vs the default's {theirs:.3}"
        );
    }
}
