//! `deeptrack validate`: every checkpoint of a training run scored on the
//! validation seeds, the validation curves as a table, JSON and a plot, and
//! the checkpoint to ship picked by the project's rule.
//!
//! # The rule
//!
//! A checkpoint qualifies when its occluded-cell F1 is at least the
//! last-seen baseline's plus `--margin` (default 0.05: a checkpoint that
//! does not complete shapes clearly better than memory is not a model worth
//! shipping). Among those, the one that reaches more of the quality targets
//! ([`Targets`]: occluded F1 ≥ 0.60 and ≥ 0.20 above last seen; blind F1
//! ≥ 0.50 [`SELECT_K`] steps into a dropout) wins; among equals, the best
//! blind-frame F1 at [`SELECT_K`] — tracking, the figure that keeps
//! improving longest in training and the one that collapses first after a
//! gradient spike. Ties go to the earlier iteration.
//!
//! The rule ranks candidates; a candidate ships only if the live fine-tune
//! test (`tests/shipped_weights.rs`) also holds on it — the demo trains the
//! shipped weights live, and figures that fade under that are not shipped.
//!
//! Until session 5 the rule was the blind-F1 ranking alone; it changed when
//! a checkpoint reached the occluded target on the validation seeds for
//! the first time (docs/DESIGN-DECISIONS.md): a model that meets one of the
//! product's targets beats one that meets none.
//!
//! The default seeds are [`VALIDATION_SEEDS`], apart from the test seeds
//! `eval` reports on ([`super::DEFAULT_SEEDS`]), so that choosing among many
//! checkpoints does not tune on the reported figures.

use std::ops::Range;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use clap::Args;
use serde_json::{Value, json};
use simulator::EVAL_SEED_BASE;
use trainer_process::checkpoint;

use super::report::{scenario_json, scores_json};
use super::run_args::{RunArgs, parse_seeds};
use super::{EvalConfig, Scores, evaluate};

/// Validation seeds: held out from training like the test seeds, and apart
/// from them (100,000 above their base).
pub const VALIDATION_SEEDS: Range<u64> = EVAL_SEED_BASE + 100_000..EVAL_SEED_BASE + 100_016;

/// The blind step `k` the rule ranks by.
pub const SELECT_K: usize = 5;

/// The quality targets a checkpoint is ranked by (docs/ARCHITECTURE.md#quality-baselines-and-targets;
/// the evaluation issue), each on the validation seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Targets {
    /// Occluded-cell F1 at least this…
    pub occluded_f1: f64,
    /// …and at least this above the last-seen baseline's.
    pub occluded_lead: f64,
    /// Blind-frame F1 [`SELECT_K`] steps into a dropout at least this.
    pub blind_f1: f64,
}

/// The targets.
pub const TARGETS: Targets = Targets {
    occluded_f1: 0.60,
    occluded_lead: 0.20,
    blind_f1: 0.50,
};

impl Targets {
    /// How many of the two per-checkpoint targets `(occluded F1, blind F1 at
    /// k)` reaches, against the last-seen occluded F1.
    pub fn met(&self, occluded: f64, blind: f64, last_seen_occluded: f64) -> u32 {
        let occluded_met =
            occluded >= self.occluded_f1 && occluded >= last_seen_occluded + self.occluded_lead;
        u32::from(occluded_met) + u32::from(blind >= self.blind_f1)
    }
}

/// Flags of `deeptrack validate`.
#[derive(Debug, Clone, Args)]
pub struct ValidateArgs {
    /// Checkpoint files, or directories of them (a trainer's
    /// --checkpoint-dir: every checkpoint-*.safetensors in it).
    #[arg(required = true)]
    pub checkpoints: Vec<PathBuf>,
    /// Of the checkpoints found in directories, only those at a multiple of
    /// N iterations (0 = all); files named on the command line always count.
    #[arg(long, default_value_t = 1000)]
    pub every: u64,
    /// Validation seeds, one sequence each, as START..END (END excluded);
    /// START must be at least 1000000000.
    #[arg(long, default_value = "1000100000..1000100016", value_parser = parse_seeds)]
    pub seeds: Range<u64>,
    #[command(flatten)]
    pub run: RunArgs,
    /// A checkpoint qualifies when its occluded F1 is at least the last-seen
    /// baseline's plus this.
    #[arg(long, default_value_t = 0.05)]
    pub margin: f64,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write a PNG of the validation curves to this path.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Score on recorded real scans instead of the validation seeds
    /// (`super::validate_recorded`: its own rule, the best blind F1).
    #[command(flatten)]
    pub recorded: super::recorded::RecordedArgs,
}

/// One checkpoint's scores.
#[derive(Debug, Clone)]
pub struct Scored {
    pub path: PathBuf,
    pub iteration: u64,
    pub scores: Scores,
}

impl Scored {
    /// The figure the rule ranks by.
    pub fn blind_at_k(&self) -> f64 {
        blind_at_k(&self.scores)
    }
}

/// Blind-frame F1 [`SELECT_K`] steps into a dropout: what the rule ranks by.
pub fn blind_at_k(scores: &Scores) -> f64 {
    scores.blind_f1_by_k()[SELECT_K - 1]
}

/// What a validation found: the checkpoints in iteration order, the
/// baseline, and the pick.
#[derive(Debug, Clone)]
pub struct Validation {
    pub config: EvalConfig,
    pub sequences: usize,
    pub checkpoints: Vec<Scored>,
    pub last_seen: Scores,
    /// How far a qualifying checkpoint's occluded F1 must be above last seen's.
    pub margin: f64,
    /// Index into `checkpoints`.
    pub selected: Option<usize>,
}

impl Validation {
    /// The occluded F1 a checkpoint needs to qualify.
    pub fn needed(&self) -> f64 {
        self.last_seen.occluded.f1() + self.margin
    }

    /// Whether checkpoint `s` reaches [`Validation::needed`].
    pub fn qualifies(&self, s: &Scored) -> bool {
        s.scores.occluded.f1() >= self.needed()
    }

    /// How many [`TARGETS`] checkpoint `s` reaches.
    pub fn targets_met(&self, s: &Scored) -> u32 {
        TARGETS.met(
            s.scores.occluded.f1(),
            s.blind_at_k(),
            self.last_seen.occluded.f1(),
        )
    }
}

/// The rule on `(occluded F1, blind F1 at k)` pairs, given the last-seen
/// occluded F1: among the pairs whose occluded F1 reaches it plus `margin`,
/// the most [`TARGETS`] met, then the best blind F1, then the first; `None`
/// if none qualifies.
pub fn select(candidates: &[(f64, f64)], last_seen_occluded: f64, margin: f64) -> Option<usize> {
    let mut best: Option<(usize, (u32, f64))> = None;
    for (i, &(occluded, blind)) in candidates.iter().enumerate() {
        if occluded < last_seen_occluded + margin {
            continue;
        }
        let key = (TARGETS.met(occluded, blind, last_seen_occluded), blind);
        if best.is_none_or(|(_, b)| key.0 > b.0 || (key.0 == b.0 && key.1 > b.1)) {
            best = Some((i, key));
        }
    }
    best.map(|(i, _)| i)
}

/// The checkpoint files `inputs` name, in order: a directory expands to its
/// checkpoints at multiples of `every` (0 = all), oldest first; a file is
/// taken as it is. Duplicates are dropped.
pub fn find(inputs: &[PathBuf], every: u64) -> Result<Vec<PathBuf>> {
    let mut found = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let listed = checkpoint::list(input)?;
            found.extend(
                listed
                    .into_iter()
                    .filter(|(i, _)| every == 0 || i.is_multiple_of(every))
                    .map(|(_, p)| p),
            );
        } else if input.is_file() {
            found.push(input.clone());
        } else {
            bail!(
                "Unable to validate {} since it is neither a checkpoint file nor a directory",
                input.display()
            );
        }
    }
    let mut seen = std::collections::HashSet::new();
    found.retain(|p| seen.insert(p.clone()));
    Ok(found)
}

/// Scores every checkpoint of `paths` on `args`' seeds and applies the
/// rule; `progress` gets a line per checkpoint.
pub fn validate(
    args: &ValidateArgs,
    paths: &[PathBuf],
    progress: &mut dyn FnMut(&str),
) -> Result<Validation> {
    let blanked = args.run.scenario.schedule()?.blanked();
    if blanked < SELECT_K {
        bail!(
            "Unable to select a checkpoint by blind F1 at k = {SELECT_K} since the schedule blanks only {blanked} frames"
        );
    }
    let mut first: Option<(EvalConfig, Scores, usize)> = None;
    let mut checkpoints = Vec::new();
    for path in paths {
        let c = checkpoint::load(path)?;
        let config = args.run.config(args.seeds.clone(), c.grid)?;
        if let Some((f, _, _)) = &first
            && f.sim.grid != config.sim.grid
        {
            bail!(
                "Unable to compare {} with the checkpoints before it since it was trained on another grid",
                path.display()
            );
        }
        let started = Instant::now();
        let report = evaluate(&config, &c.params)?;
        let scored = Scored {
            path: path.clone(),
            iteration: c.state.iteration,
            scores: report.model,
        };
        progress(&format!(
            "validate: iteration {}: occluded F1 {:.3}, blind k={SELECT_K} F1 {:.3} ({:.1} s, {})",
            scored.iteration,
            scored.scores.occluded.f1(),
            scored.blind_at_k(),
            started.elapsed().as_secs_f64(),
            path.display()
        ));
        checkpoints.push(scored);
        first.get_or_insert((config, report.last_seen, report.sequences));
    }
    let Some((config, last_seen, sequences)) = first else {
        bail!(
            "Unable to validate {} since it holds no checkpoint{}",
            inputs_name(&args.checkpoints),
            match args.every {
                0 => String::new(),
                n => format!(" at a multiple of {n} iterations (--every 0 takes them all)"),
            }
        );
    };
    checkpoints.sort_by_key(|s| s.iteration);
    let pairs: Vec<(f64, f64)> = checkpoints
        .iter()
        .map(|s| (s.scores.occluded.f1(), s.blind_at_k()))
        .collect();
    let selected = select(&pairs, last_seen.occluded.f1(), args.margin);
    Ok(Validation {
        config,
        sequences,
        checkpoints,
        last_seen,
        margin: args.margin,
        selected,
    })
}

/// `{"scenario", "rule", "last_seen", "checkpoints": [...], "selected"}`.
pub fn to_json(v: &Validation) -> Value {
    let checkpoints: Vec<Value> = v
        .checkpoints
        .iter()
        .map(|s| {
            json!({
                "path": s.path.display().to_string(),
                "iteration": s.iteration,
                "qualifies": v.qualifies(s),
                "targets_met": v.targets_met(s),
                "scores": scores_json(&s.scores),
            })
        })
        .collect();
    let selected = v.selected.map(|i| {
        let s = &v.checkpoints[i];
        json!({ "path": s.path.display().to_string(), "iteration": s.iteration })
    });
    json!({
        "scenario": scenario_json(&v.config, v.sequences),
        "rule": {
            "k": SELECT_K, "margin": v.margin, "occluded_f1_needed": v.needed(),
            "targets": {
                "occluded_f1": TARGETS.occluded_f1,
                "occluded_lead": TARGETS.occluded_lead,
                "blind_f1": TARGETS.blind_f1,
            },
        },
        "last_seen": scores_json(&v.last_seen),
        "checkpoints": checkpoints,
        "selected": selected,
    })
}

/// The validation for a terminal.
pub fn to_table(v: &Validation) -> String {
    use std::fmt::Write as _;
    let c = &v.config;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "deeptrack validate: {} checkpoints, {} sequences (seeds {}..{}), {} steps, shape {}, noise {}",
        v.checkpoints.len(),
        v.sequences,
        c.seeds.start,
        c.seeds.end,
        c.steps,
        c.sim.shape.name(),
        c.sim.scanner.noise
    );
    let _ = writeln!(
        out,
        "{:<10} {:>6} {:>8} {:>6} {:>5} {:>5} {:>5} {:>6} {:>7}",
        "iteration", "BCE", "occluded", "blind", "k=1", "k=5", "k=10", "hidden", "targets"
    );
    let mut line = |name: &str, s: &Scores, targets: &str, mark: &str| {
        let k = s.blind_f1_by_k();
        let at = |i: usize| k.get(i).copied().unwrap_or(0.0);
        let _ = writeln!(
            out,
            "{name:<10} {:>6.4} {:>8.3} {:>6.3} {:>5.2} {:>5.2} {:>5.2} {:>6.3} {targets:>7}{mark}",
            s.all.bce(),
            s.occluded.f1(),
            s.blind.f1(),
            at(0),
            at(4),
            at(9),
            s.hidden.recall()
        );
    };
    line("last seen", &v.last_seen, "", "");
    for (i, s) in v.checkpoints.iter().enumerate() {
        let mark = match (v.selected == Some(i), v.qualifies(s)) {
            (true, _) => "  <- selected",
            (false, false) => "  (occluded below the bar)",
            (false, true) => "",
        };
        let targets = format!("{}/2", v.targets_met(s));
        line(&s.iteration.to_string(), &s.scores, &targets, mark);
    }
    match v.selected {
        Some(i) => {
            let s = &v.checkpoints[i];
            let _ = writeln!(
                out,
                "selected: iteration {} ({}): {} of 2 targets, blind k={SELECT_K} F1 {:.3}: the most targets, then the best blind k={SELECT_K} F1, among the checkpoints whose occluded F1 is at least last seen + {} = {:.3}",
                s.iteration,
                s.path.display(),
                v.targets_met(s),
                s.blind_at_k(),
                v.margin,
                v.needed()
            );
        }
        None => {
            let _ = writeln!(
                out,
                "selected: none, since no checkpoint's occluded F1 reaches last seen + {} = {:.3}",
                v.margin,
                v.needed()
            );
        }
    }
    out
}

/// The inputs as the user named them: the first, and how many more.
pub fn inputs_name(inputs: &[PathBuf]) -> String {
    let first = inputs
        .first()
        .map_or_else(String::new, |p| p.display().to_string());
    match inputs.len() {
        0 | 1 => first,
        n => format!("{first} and {} more", n - 1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rule_takes_the_most_targets_then_the_best_tracking_among_qualifying_checkpoints() {
        // (occluded F1, blind k=5 F1); last seen 0.35, margin 0.05: the bar is 0.40.
        let rows = [
            (0.39, 0.90),
            (0.45, 0.30),
            (0.50, 0.35),
            (0.41, 0.35),
            (0.58, 0.10),
        ];
        assert_eq!(
            select(&rows, 0.35, 0.05),
            Some(2),
            "0.90 is below the bar, 0.35 ties go first"
        );
        assert_eq!(select(&rows, 0.35, 0.20), Some(4));
        assert_eq!(select(&rows, 0.35, 0.24), None);
        assert_eq!(select(&[], 0.0, 0.0), None);
        assert_eq!(
            select(&[(0.4, 0.0)], 0.35, 0.05),
            Some(0),
            "reaching the bar is enough"
        );
        // A checkpoint that reaches the occluded target beats better tracking.
        let with_target = [(0.50, 0.35), (0.64, 0.26), (0.61, 0.30)];
        assert_eq!(select(&with_target, 0.34, 0.05), Some(2));
        // …but not when it is too close to last seen (lead below 0.20).
        assert_eq!(select(&with_target, 0.45, 0.05), Some(0));
        // Both targets beat one.
        assert_eq!(
            select(&[(0.64, 0.26), (0.45, 0.55), (0.62, 0.51)], 0.34, 0.05),
            Some(2)
        );
    }

    #[test]
    fn targets_count_the_occluded_pair_as_one_and_blind_as_another() {
        assert_eq!(TARGETS.met(0.61, 0.50, 0.40), 2);
        assert_eq!(TARGETS.met(0.61, 0.49, 0.40), 1);
        assert_eq!(TARGETS.met(0.61, 0.49, 0.42), 0, "lead 0.19");
        assert_eq!(TARGETS.met(0.59, 0.50, 0.10), 1);
    }

    #[test]
    fn directories_expand_to_their_checkpoints_at_the_interval_and_files_always_count() {
        let dir = std::env::temp_dir().join(format!("dt-validate-find-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for i in [500u64, 1000, 1500, 2000] {
            std::fs::write(dir.join(checkpoint::file_name(i)), b"").unwrap();
        }
        std::fs::write(dir.join("notes.txt"), b"").unwrap();
        let named = dir.join(checkpoint::file_name(1500));
        let found = find(&[dir.clone(), named.clone()], 1000).unwrap();
        let names: Vec<_> = found
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [1000u64, 2000, 1500].map(checkpoint::file_name).to_vec()
        );
        assert_eq!(find(std::slice::from_ref(&dir), 0).unwrap().len(), 4);
        assert_eq!(
            find(&[named.clone(), named], 0).unwrap().len(),
            1,
            "no duplicates"
        );
        let missing = dir.join("nope");
        let e = find(&[missing], 0).unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains("neither"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_validation_seeds_are_held_out_and_apart_from_the_test_seeds() {
        let (test, validation) = (super::super::DEFAULT_SEEDS, VALIDATION_SEEDS);
        assert!(validation.start >= EVAL_SEED_BASE);
        assert!(validation.start >= test.end || validation.end <= test.start);
        assert_eq!(
            parse_seeds("1000100000..1000100016").unwrap(),
            VALIDATION_SEEDS,
            "the flag's default"
        );
    }
}
