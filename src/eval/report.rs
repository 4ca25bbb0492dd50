//! An [`EvalReport`] as one JSON object and as a readable table.

use std::fmt::Write as _;

use serde_json::{Value, json};

use super::metrics::{Split, THRESHOLD};
use super::{EvalConfig, EvalReport, Scores};
use crate::weights_source::WeightsSource;

fn split_json(s: &Split) -> Value {
    let c = &s.confusion;
    json!({
        "precision": s.precision(), "recall": s.recall(), "f1": s.f1(),
        "tp": c.tp, "fp": c.fp, "fn": c.fn_, "tn": c.tn,
        "cells": s.cells(), "bce": s.bce(),
    })
}

/// Every figure of one predictor.
pub fn scores_json(s: &Scores) -> Value {
    json!({
        "bce": s.all.bce(),
        "frames": s.frames,
        "visible": split_json(&s.visible),
        "occluded": split_json(&s.occluded),
        "blind": split_json(&s.blind),
        "blind_f1_by_k": s.blind_f1_by_k(),
        "blind_by_k": s.blind_by_k.iter().map(split_json).collect::<Vec<_>>(),
        "horizon_f1": s.horizon_f1(),
        "hidden_object_recall": s.hidden.recall(),
        "hidden_objects": { "hidden": s.hidden.hidden, "recalled": s.hidden.recalled },
    })
}

/// What `config` runs: seeds, steps, protocol, world and grid.
pub fn scenario_json(config: &EvalConfig, sequences: usize) -> Value {
    let g = &config.sim.grid;
    json!({
        "seeds": {
            "start": config.seeds.start, "end": config.seeds.end,
            "count": sequences,
        },
        "steps": config.steps,
        "warmup": config.protocol.warmup,
        "schedule": {
            "shown": config.protocol.schedule.shown(),
            "blanked": config.protocol.schedule.blanked(),
        },
        "horizon": config.protocol.horizon,
        "threshold": THRESHOLD,
        "shape": config.sim.shape.name(),
        "noise": config.sim.scanner.noise,
        "min_objects": config.sim.min_objects,
        "max_objects": config.sim.max_objects,
        "grid": {
            "width": g.width, "height": g.height, "resolution": g.resolution,
            "robot_row": g.robot_row, "robot_col": g.robot_col,
        },
    })
}

/// `{"scenario": …, "model": …, "observation_only": …, "last_seen": …}`.
pub fn to_json(report: &EvalReport, config: &EvalConfig, weights: &WeightsSource) -> Value {
    let m = &weights.meta;
    let mut scenario = scenario_json(config, report.sequences);
    scenario["weights"] = json!({
        "path": weights.path.as_ref().map(|p| p.display().to_string()),
        "name": weights.name(),
        "iteration": m.iteration, "loss": m.loss, "seed": m.seed, "note": m.note,
    });
    let mut root = json!({ "scenario": scenario });
    for (key, scores) in report.systems() {
        root[key] = scores_json(scores);
    }
    root
}

/// A fixed-width row of numbers, two decimals.
fn row(out: &mut String, name: &str, values: impl IntoIterator<Item = f64>) {
    let _ = write!(out, "{name:<18}");
    for v in values {
        let _ = write!(out, " {v:>5.2}");
    }
    out.push('\n');
}

/// The report for a terminal.
pub fn to_table(report: &EvalReport, config: &EvalConfig, weights: &WeightsSource) -> String {
    let p = &config.protocol;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "deeptrack eval: {} sequences (seeds {}..{}), {} steps, warm-up {}, {} shown / {} blanked, shape {}, noise {}",
        report.sequences,
        config.seeds.start,
        config.seeds.end,
        config.steps,
        p.warmup,
        p.schedule.shown(),
        p.schedule.blanked(),
        config.sim.shape.name(),
        config.sim.scanner.noise,
    );
    let _ = writeln!(
        out,
        "weights: {} (iteration {}, loss {:.4}, seed {})",
        weights.name(),
        weights.meta.iteration,
        weights.meta.loss,
        weights.meta.seed
    );
    let _ = writeln!(
        out,
        "F1/P/R at p >= {THRESHOLD}; BCE per cell against the truth\n"
    );
    let _ = writeln!(
        out,
        "{:<18} {:>6}   {:^17}   {:^17}   {:^17}   {:>6}",
        "", "BCE", "visible F1 P R", "occluded F1 P R", "blind F1 P R", "hidden"
    );
    for (name, s) in report.systems() {
        let _ = write!(out, "{name:<18} {:>6.3}", s.all.bce());
        for split in [&s.visible, &s.occluded, &s.blind] {
            let _ = write!(
                out,
                "   {:>5.2} {:>5.2} {:>5.2}",
                split.f1(),
                split.precision(),
                split.recall()
            );
        }
        let _ = writeln!(out, "   {:>6.2}", s.hidden.recall());
    }
    let _ = writeln!(
        out,
        "(hidden: fully hidden objects recalled, of {} object-steps)\n",
        report.model.hidden.hidden
    );
    if p.schedule.blanked() > 0 {
        let _ = write!(out, "{:<18}", "blind F1, k =");
        for k in 1..=p.schedule.blanked() {
            let _ = write!(out, " {k:>5}");
        }
        out.push('\n');
        for (name, s) in report.systems() {
            row(&mut out, name, s.blind_f1_by_k());
        }
        out.push('\n');
    }
    if report.model_uncompensated.is_some() {
        let _ = writeln!(
            out,
            "(horizon F1 not scored: a forecast assumes the scanner stands still, and this one drives)"
        );
        return out;
    }
    let _ = write!(out, "{:<18}", "horizon F1, n =");
    for n in 0..=p.horizon {
        let _ = write!(out, " {n:>5}");
    }
    out.push('\n');
    for (name, s) in report.systems() {
        row(&mut out, name, s.horizon_f1());
    }
    out
}
