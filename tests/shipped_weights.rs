//! A real check of the shipped file: the default weights compiled into the
//! binaries load, and on held-out simulator sequences (never training
//! seeds) they beat the last-seen baseline on occluded-cell F1 — the
//! network fills in what the scanner cannot see better than memory alone.
//! Kept short (a few sequences); `deeptrack eval` reports the full figures.

use common::sim::EVAL_SEED_BASE;
use deeptrack::eval::{EvalConfig, evaluate_weights};

#[test]
fn the_shipped_weights_beat_last_seen_on_occluded_cells_of_held_out_sequences() {
    let config = EvalConfig {
        seeds: EVAL_SEED_BASE + 500..EVAL_SEED_BASE + 504,
        steps: 120,
        jobs: 2,
        ..EvalConfig::default()
    };
    let (report, source) = evaluate_weights(None, &config).unwrap_or_else(|e| panic!("{e:#}"));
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
