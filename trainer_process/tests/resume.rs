//! Exact resumption with the real binary: a run interrupted — stopped
//! cleanly or SIGKILLed — and resumed from its checkpoint ends with weights
//! and optimiser state bit-identical to a run that was never interrupted.

mod support;

use network::weight_file;
use support::*;
use trainer_process::checkpoint::{self, Checkpoint};

/// Asserts two checkpoints hold bit-identical training state.
fn assert_same_state(a: &Checkpoint, b: &Checkpoint) {
    assert_eq!(a.state, b.state);
    assert_eq!(a.optimizer_steps, b.optimizer_steps);
    assert_bit_identical(&a.params, &b.params, "parameters");
    assert_eq!(a.slots.len(), b.slots.len());
    for ((name, x), (_, y)) in a.slots.iter().zip(&b.slots) {
        assert_bit_identical(x, y, name);
    }
}

/// A straight run of `recipe` to `iterations`; returns its final checkpoint.
fn straight(scratch: &ScratchDir, recipe: &[&str], iterations: u64) -> Checkpoint {
    let dir = scratch.arg("straight");
    let mut args = tiny_with(recipe);
    args.extend(
        [
            "--iterations",
            &iterations.to_string(),
            "--checkpoint-dir",
            &dir,
            "--checkpoint-every",
            "0",
            "--out",
            &scratch.arg("straight.safetensors"),
        ]
        .map(String::from),
    );
    run_ok(&args);
    latest_checkpoint(&scratch.join("straight"))
}

/// Runs `recipe` to `k` (clean stop), resumes it to `n`, compares with a
/// straight run to `n`.
fn stop_and_resume(tag: &str, recipe: &[&str], k: u64, n: u64) {
    let scratch = ScratchDir::new(tag);
    let dir = scratch.arg("interrupted");
    let with = |iterations: u64, resume: bool| {
        let mut args = tiny_with(recipe);
        args.extend(
            [
                "--iterations",
                &iterations.to_string(),
                "--checkpoint-dir",
                &dir,
                "--checkpoint-every",
                "2",
                "--out",
                &scratch.arg("resumed.safetensors"),
            ]
            .map(String::from),
        );
        if resume {
            args.push("--resume".into());
        }
        args
    };
    run_ok(&with(k, false));
    assert_eq!(
        latest_checkpoint(&scratch.join("interrupted"))
            .state
            .iteration,
        k
    );
    let lines = run_ok(&with(n, true));
    assert!(
        lines
            .iter()
            .any(|l| l.contains(&format!("at iteration {k}"))),
        "{lines:#?}"
    );
    let resumed = latest_checkpoint(&scratch.join("interrupted"));
    let reference = straight(&scratch, recipe, n);
    assert_eq!(resumed.state.iteration, n);
    assert_same_state(&resumed, &reference);
    // The weight files agree too (their notes differ: the command lines).
    let (a, ma) = weight_file::load(&scratch.join("resumed.safetensors")).unwrap();
    let (b, mb) = weight_file::load(&scratch.join("straight.safetensors")).unwrap();
    assert_bit_identical(&a, &b, "--out weights");
    assert_eq!((ma.iteration, ma.loss), (mb.iteration, mb.loss));
    assert!(ma.note.contains("--resume") && !mb.note.contains("--resume"));
    assert!(
        ma.note.contains(&format!("resumed at iteration {k}")),
        "{}",
        ma.note
    );
}

#[test]
fn a_stopped_and_resumed_run_matches_a_straight_one() {
    stop_and_resume("adagrad", &[], 5, 11);
}

#[test]
fn resumption_is_exact_for_adam_supervised_batches_random_dropout_weight_decay_and_threads() {
    stop_and_resume(
        "adam",
        &[
            "--optimizer",
            "adam",
            "--mode",
            "supervised",
            "--batch",
            "2",
            "--dropout",
            "random",
            "--clip-norm",
            "0.5",
            "--weight-decay",
            "0.05",
            "--threads",
            "2",
            "--seed",
            "9",
        ],
        3,
        8,
    );
}

#[test]
fn resuming_with_another_recipe_is_refused_with_the_flag() {
    let scratch = ScratchDir::new("recipe");
    let dir = scratch.arg("run");
    let with = |extra: &[&str], resume: bool| {
        let mut args = tiny_with(extra);
        args.extend(["--iterations", "2", "--checkpoint-dir", &dir].map(String::from));
        if resume {
            args.push("--resume".into());
        }
        args
    };
    run_ok(&with(&["--weight-decay", "0.05"], false));
    // Another value, and the flag left out (recorded only when set).
    let changed = run_err(&with(&["--weight-decay", "0.1"], true));
    assert!(
        changed.contains("--weight-decay 0.05, not 0.1"),
        "{changed}"
    );
    let dropped = run_err(&with(&[], true));
    assert!(
        dropped.contains("--weight-decay 0.05, which this run does not set"),
        "{dropped}"
    );
    let lr = run_err(&with(&["--weight-decay", "0.05", "--lr", "0.5"], true));
    assert!(lr.contains("--lr"), "{lr}");
}

#[test]
fn a_decaying_run_resumes_only_towards_the_same_end() {
    let scratch = ScratchDir::new("decay");
    let dir = scratch.arg("run");
    let with = |iterations: &str, resume: bool| {
        let mut args = tiny_with(&["--lr-decay", "cosine", "--lr-final", "0.001"]);
        args.extend(["--iterations", iterations, "--checkpoint-dir", &dir].map(String::from));
        if resume {
            args.push("--resume".into());
        }
        args
    };
    let lines = run_ok(&with("4", false));
    assert!(
        lines
            .iter()
            .any(|l| l.contains("lr-decay=cosine lr-final=0.001 lr-decay-from=0 iterations=4")),
        "{lines:#?}"
    );
    // Status lines carry the scheduled rate and the largest gradient norm
    // since the line before (Adagrad's 0.01 decaying towards 0.001).
    let status = lines
        .iter()
        .find(|l| l.contains("iteration 1/4 "))
        .expect("a status line for the first iteration");
    let field = |name: &str| -> f32 {
        let rest = &status[status
            .find(name)
            .unwrap_or_else(|| panic!("{name} in {status}"))
            + name.len()..];
        rest.split_whitespace().next().unwrap().parse().unwrap()
    };
    let lr = field(" lr ");
    assert!(lr < 0.01 && lr > 0.001, "{status}");
    let grad_norm = field(" grad_norm_max ");
    assert!(grad_norm.is_finite() && grad_norm > 0.0, "{status}");
    // Extending the run would change the rate of every update after the
    // checkpoint; the same end resumes (and has nothing left to do).
    let extended = run_err(&with("8", true));
    assert!(extended.contains("--iterations 4, not 8"), "{extended}");
    run_ok(&with("4", true));
    assert_eq!(latest_checkpoint(&scratch.join("run")).state.iteration, 4);
}

#[test]
fn a_killed_run_resumes_from_its_last_checkpoint_exactly() {
    let scratch = ScratchDir::new("sigkill");
    let dir = scratch.arg("killed");
    let recipe = ["--optimizer", "sgd", "--lr", "0.5"];
    let mut args = tiny_with(&recipe);
    args.extend(
        [
            "--iterations",
            "0",
            "--checkpoint-dir",
            &dir,
            "--checkpoint-every",
            "3",
        ]
        .map(String::from),
    );
    let mut trainer = Running::spawn(&args);
    trainer.wait_line("checkpoint iteration 6 ");
    trainer.child.kill().expect("SIGKILL");
    let (status, _) = trainer.finish();
    assert!(!status.success(), "killed, not finished: {status}");
    let k = latest_checkpoint(&scratch.join("killed")).state.iteration;
    assert!(k >= 6 && k.is_multiple_of(3), "{k}");
    let n = k + 4;
    let mut resume = tiny_with(&recipe);
    resume.extend(
        [
            "--iterations",
            &n.to_string(),
            "--checkpoint-dir",
            &dir,
            "--resume",
        ]
        .map(String::from),
    );
    run_ok(&resume);
    let resumed = latest_checkpoint(&scratch.join("killed"));
    assert_eq!(resumed.state.iteration, n);
    assert_same_state(&resumed, &straight(&scratch, &recipe, n));
}

#[test]
fn export_writes_any_checkpoints_weights_and_names_a_bad_one() {
    let scratch = ScratchDir::new("export");
    let dir = scratch.arg("run");
    let mut args = tiny_with(&[
        "--lr-decay",
        "linear",
        "--positive-weight",
        "2",
        "--target-occupied",
        "behind",
    ]);
    args.extend(
        [
            "--iterations",
            "4",
            "--checkpoint-dir",
            &dir,
            "--checkpoint-every",
            "2",
        ]
        .map(String::from),
    );
    run_ok(&args);
    // Iteration 2 of a decaying run: resuming to it is refused (the decay
    // ends at 4), exporting it is what picks it.
    let path = scratch
        .join("run")
        .join(trainer_process::checkpoint::file_name(2));
    let c = trainer_process::checkpoint::load(&path).unwrap();
    let out = scratch.arg("w2.safetensors");
    let export = |from: &str, to: &str| ["export", from, "--out", to].map(String::from).to_vec();
    let lines = run_ok(&export(&path.to_string_lossy(), &out));
    assert!(
        lines
            .iter()
            .any(|l| l.contains("weights of iteration 2 written")),
        "{lines:#?}"
    );
    let (params, meta) = weight_file::load(&scratch.join("w2.safetensors")).unwrap();
    assert_bit_identical(&params, &c.params, "exported weights");
    assert_eq!(
        (
            meta.iteration,
            meta.loss,
            meta.grid,
            meta.positive_weight,
            meta.target_occupied
        ),
        (
            2,
            c.state.running_loss,
            c.grid,
            2.0,
            network::loss::TargetOccupied::Behind
        )
    );
    assert!(
        meta.note.starts_with("iteration 2 of the run `")
            && meta.note.contains("--lr-decay linear"),
        "{}",
        meta.note
    );

    // A damaged checkpoint is named, nothing is written; a missing one says
    // why once.
    let damaged = scratch.join("damaged.safetensors");
    std::fs::write(&damaged, &std::fs::read(&path).unwrap()[..500]).unwrap();
    let bad_out = scratch.arg("never.safetensors");
    let e = run_err(&export(&damaged.to_string_lossy(), &bad_out));
    assert!(e.contains("damaged.safetensors"), "{e}");
    assert!(!scratch.join("never.safetensors").exists());
    let e = run_err(&export(&scratch.arg("missing.safetensors"), &bad_out));
    assert_eq!(e.matches("No such file").count(), 1, "{e}");
}

#[test]
fn keep_every_spares_those_checkpoints_from_pruning() {
    let scratch = ScratchDir::new("keep");
    let dir = scratch.arg("run");
    let mut args = tiny();
    args.extend(
        [
            "--iterations",
            "7",
            "--checkpoint-dir",
            &dir,
            "--checkpoint-every",
            "1",
            "--keep-every",
            "3",
        ]
        .map(String::from),
    );
    run_ok(&args);
    let mut left: Vec<String> = std::fs::read_dir(scratch.join("run"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    let expected: Vec<String> = [3, 5, 6, 7]
        .map(trainer_process::checkpoint::file_name)
        .to_vec();
    assert_eq!(left, expected);
}

#[test]
fn a_damaged_newest_checkpoint_resumes_exactly_from_the_one_before_and_orphans_are_cleaned() {
    let scratch = ScratchDir::new("fallback");
    let dir = scratch.arg("run");
    let with = |iterations: u64, resume: bool| {
        let mut args = tiny();
        args.extend(
            [
                "--iterations",
                &iterations.to_string(),
                "--checkpoint-dir",
                &dir,
                "--checkpoint-every",
                "2",
            ]
            .map(String::from),
        );
        if resume {
            args.push("--resume".into());
        }
        args
    };
    run_ok(&with(6, false));
    let ckpt = |i| scratch.join("run").join(checkpoint::file_name(i));
    // The newest is cut short after it was written.
    let newest = ckpt(6);
    let bytes = std::fs::read(&newest).unwrap();
    std::fs::write(&newest, &bytes[..bytes.len() - 100]).unwrap();
    // Temp files of a killed writer (no process has PID i32::MAX: Linux's
    // pid_max is at most 2^22) and of a live one (this test process).
    let orphan =
        scratch
            .join("run")
            .join(format!(".{}.tmp-{}-0", checkpoint::file_name(8), i32::MAX));
    let live = scratch.join("run").join(format!(
        ".{}.tmp-{}-0",
        checkpoint::file_name(8),
        std::process::id()
    ));
    std::fs::write(&orphan, &bytes[..10]).unwrap();
    std::fs::write(&live, &bytes[..10]).unwrap();
    let lines = run_ok(&with(10, true));
    let said = |needle: &str| lines.iter().filter(|l| l.contains(needle)).count();
    let skipped: Vec<&String> = lines
        .iter()
        .filter(|l| l.contains("skipping a checkpoint"))
        .collect();
    assert_eq!(skipped.len(), 1, "{lines:#?}");
    assert!(
        skipped[0].contains(&*newest.to_string_lossy()),
        "{lines:#?}"
    );
    assert_eq!(said("at iteration 4"), 1, "{lines:#?}");
    assert_eq!(said(&orphan.to_string_lossy()), 1, "{lines:#?}");
    assert!(!orphan.exists());
    assert!(live.exists(), "a live writer's temp file is kept");
    let resumed = latest_checkpoint(&scratch.join("run"));
    assert_eq!(resumed.state.iteration, 10);
    assert_same_state(&resumed, &straight(&scratch, &[], 10));
}
