//! The trainer's command line against the real binary: bad flags, unusable
//! directories and files are refused before training with one clear line,
//! and SIGTERM stops a run cleanly with a final checkpoint.

mod support;

use common::geometry::GridSpec;
use network::model::Params;
use network::weight_file::{self, WeightFileMeta};
use support::*;

#[test]
fn bad_flags_are_named() {
    // clap's own checks (exit code 2, usage on stderr).
    for (args, flag) in [
        (vec!["--optimizer", "rmsprop"], "--optimizer"),
        (vec!["--seq-len", "ten"], "--seq-len"),
        (vec!["--resume"], "--checkpoint-dir"),
        (vec!["--no-such-flag"], "--no-such-flag"),
    ] {
        let (status, lines) = run(&args.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        assert_eq!(status.code(), Some(2), "{args:?}: {lines:#?}");
        assert!(
            lines.iter().any(|l| l.contains(flag)),
            "{args:?} should name {flag}: {lines:#?}"
        );
    }
    // The trainer's own checks: one line naming the flag.
    for (args, flag) in [
        (vec!["--batch", "0"], "--batch"),
        (vec!["--lr", "-0.5"], "--lr"),
        (vec!["--dataset-size", "2000000000"], "--dataset-size"),
        (vec!["--noise", "1.5"], "--noise"),
        (vec!["--max-objects", "40"], "--max-objects"),
    ] {
        let line = run_err(&tiny_with(&args));
        assert!(line.contains(flag), "{args:?}: {line}");
    }
}

#[test]
fn an_unwritable_checkpoint_dir_is_refused_before_training() {
    let scratch = ScratchDir::new("unwritable");
    std::fs::write(scratch.join("plain-file"), b"x").unwrap();
    // A directory below a regular file can be neither created nor written,
    // whoever runs the test (root included).
    let dir = scratch.arg("plain-file/checkpoints");
    let line = run_err(&tiny_with(&["--checkpoint-dir", &dir, "--iterations", "3"]));
    assert!(line.contains("checkpoint directory"), "{line}");
    assert!(line.contains(&dir), "{line}");
    // The same for --out.
    let out = scratch.arg("plain-file/w.safetensors");
    let line = run_err(&tiny_with(&["--out", &out, "--iterations", "3"]));
    assert!(line.contains("--out"), "{line}");
}

#[test]
fn resume_skips_damaged_checkpoints_and_refuses_only_when_none_loads() {
    let scratch = ScratchDir::new("corrupt");
    let dir = scratch.arg("ckpt");
    run_ok(&tiny_with(&["--iterations", "2", "--checkpoint-dir", &dir]));
    let written = scratch.join("ckpt/checkpoint-0000000002.safetensors");
    let bytes = std::fs::read(&written).unwrap();
    // A newer checkpoint that was cut short, and a newer one still of garbage.
    let cut = scratch.join("ckpt/checkpoint-0000000004.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let garbage = scratch.join("ckpt/checkpoint-0000000005.safetensors");
    std::fs::write(&garbage, b"not a checkpoint at all").unwrap();
    let resume = tiny_with(&["--iterations", "6", "--checkpoint-dir", &dir, "--resume"]);
    let lines = run_ok(&resume);
    let skipped: Vec<&String> = lines.iter().filter(|l| l.contains("skipping")).collect();
    assert_eq!(skipped.len(), 2, "{lines:#?}");
    // Newest first, each named with the reason.
    for (line, path) in skipped.iter().zip([&garbage, &cut]) {
        assert!(line.contains(&*path.to_string_lossy()), "{line}");
        assert!(line.contains("not a valid safetensors file"), "{line}");
    }
    assert!(
        lines
            .iter()
            .any(|l| l.contains("resuming from") && l.contains("at iteration 2")),
        "{lines:#?}"
    );
    assert_eq!(latest_checkpoint(&scratch.join("ckpt")).state.iteration, 6);
    // When no checkpoint loads, resuming is refused rather than starting over.
    for (i, _) in trainer_process::checkpoint::list(&scratch.join("ckpt")).unwrap() {
        std::fs::write(
            scratch.join(&format!(
                "ckpt/{}",
                trainer_process::checkpoint::file_name(i)
            )),
            b"damaged",
        )
        .unwrap();
    }
    let line = run_err(&resume);
    assert!(line.contains("none of its"), "{line}");
    assert!(line.contains("checkpoints loads"), "{line}");
    assert!(line.contains(&dir), "{line}");
}

#[test]
fn weights_and_checkpoints_of_another_grid_are_refused() {
    let scratch = ScratchDir::new("geometry");
    let other = GridSpec {
        width: 12,
        height: 12,
        resolution: 1.0,
        robot_row: 10,
        robot_col: 6,
    };
    let path = scratch.join("other.safetensors");
    let meta = WeightFileMeta {
        iteration: 0,
        loss: 0.0,
        seed: 0,
        positive_weight: 1.0,
        target_occupied: network::loss::TargetOccupied::Official,
        grid: other,
        note: String::new(),
    };
    weight_file::save(&path, &Params::init(&other, 1), &meta).unwrap();
    let line = run_err(&tiny_with(&[
        "--init-weights",
        &path.to_string_lossy(),
        "--iterations",
        "2",
    ]));
    assert!(line.contains("12x12") && line.contains("16x16"), "{line}");
    assert!(line.contains("--grid-width"), "{line}");
    // A checkpoint of the 16x16 grid, resumed with other grid flags.
    let dir = scratch.arg("ckpt");
    run_ok(&tiny_with(&["--iterations", "1", "--checkpoint-dir", &dir]));
    let mut args = tiny_with(&["--iterations", "2", "--checkpoint-dir", &dir, "--resume"]);
    let col = args.iter().position(|a| a == "--robot-col").unwrap();
    args[col + 1] = "7".into();
    let line = run_err(&args);
    assert!(
        line.contains("checkpoint") && line.contains("--robot-col"),
        "{line}"
    );
}

/// `--init-weights NAME` loads the built-in weights of that name (no file
/// of that name exists here): on the tiny 16x16 grid each is refused for
/// its own grid, named as given.
#[test]
fn init_weights_takes_the_built_in_names() {
    for built_in in weight_file::BUILT_IN {
        let grid = built_in.load().unwrap().1.grid;
        let line = run_err(&tiny_with(&[
            "--init-weights",
            built_in.name,
            "--iterations",
            "1",
        ]));
        assert!(
            line.contains(&format!("--init-weights {} since", built_in.name))
                && line.contains(&format!("for a {}x{} grid", grid.width, grid.height)),
            "{line}"
        );
    }
}

#[test]
fn resuming_with_another_recipe_names_the_flag() {
    let scratch = ScratchDir::new("recipe");
    let dir = scratch.arg("ckpt");
    run_ok(&tiny_with(&["--iterations", "1", "--checkpoint-dir", &dir]));
    let line = run_err(&tiny_with(&[
        "--iterations",
        "2",
        "--checkpoint-dir",
        &dir,
        "--resume",
        "--lr",
        "0.02",
    ]));
    assert!(line.contains("--lr 0.01, not 0.02"), "{line}");
    let line = run_err(&tiny_with(&[
        "--iterations",
        "2",
        "--checkpoint-dir",
        &dir,
        "--resume",
        "--optimizer",
        "adam",
    ]));
    assert!(line.contains("--optimizer adagrad, not adam"), "{line}");
}

#[test]
fn sigterm_stops_after_the_iteration_with_a_final_checkpoint() {
    let scratch = ScratchDir::new("sigterm");
    let dir = scratch.arg("ckpt");
    let out = scratch.arg("final.safetensors");
    let mut trainer = Running::spawn(&tiny_with(&[
        "--iterations",
        "0",
        "--checkpoint-dir",
        &dir,
        "--checkpoint-every",
        "0",
        "--out",
        &out,
    ]));
    trainer.wait_line("iteration 1 ");
    trainer.signal(libc::SIGTERM);
    let (status, lines) = trainer.finish();
    assert!(status.success(), "{status}: {lines:#?}");
    let done = lines
        .iter()
        .find(|l| l.contains("done iteration="))
        .expect("a summary line");
    assert!(done.contains("reason=signal"), "{done}");
    let c = latest_checkpoint(&scratch.join("ckpt"));
    assert!(c.state.iteration >= 1);
    assert!(
        done.contains(&format!("done iteration={} ", c.state.iteration)),
        "{done}"
    );
    // The final weights are the checkpoint's.
    let (params, meta) = weight_file::load(&scratch.join("final.safetensors")).unwrap();
    assert_bit_identical(&params, &c.params, "final weights vs final checkpoint");
    assert_eq!(meta.iteration, c.state.iteration);
    assert!(meta.note.contains("--iterations 0"), "{}", meta.note);
}

#[test]
fn weight_files_carry_their_positive_weight_and_a_fine_tune_with_another_says_so() {
    let scratch = ScratchDir::new("positive_weight");
    let first = scratch.arg("first.safetensors");
    run_ok(&tiny_with(&[
        "--iterations",
        "1",
        "--positive-weight",
        "2.5",
        "--out",
        &first,
    ]));
    let (_, meta) = weight_file::load(&scratch.join("first.safetensors")).unwrap();
    assert_eq!(meta.positive_weight, 2.5);
    // Fine-tuned with the plain loss: said once, and recorded as 1.
    let second = scratch.arg("second.safetensors");
    let lines = run_ok(&tiny_with(&[
        "--iterations",
        "1",
        "--init-weights",
        &first,
        "--out",
        &second,
    ]));
    let notes: Vec<_> = lines
        .iter()
        .filter(|l| l.contains("was trained with --positive-weight 2.5, this run uses 1"))
        .collect();
    assert_eq!(notes.len(), 1, "{lines:#?}");
    let (_, meta) = weight_file::load(&scratch.join("second.safetensors")).unwrap();
    assert_eq!(meta.positive_weight, 1.0);
    // With the same weight there is nothing to say.
    let lines = run_ok(&tiny_with(&[
        "--iterations",
        "1",
        "--init-weights",
        &first,
        "--positive-weight",
        "2.5",
    ]));
    assert!(
        lines.iter().all(|l| !l.contains("was trained with")),
        "{lines:#?}"
    );
}

/// A FIFO at `path` (nobody writes to it: reading it would block).
fn make_fifo(path: &std::path::Path) {
    let c_path = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0);
}

#[test]
fn fifos_devices_directories_and_huge_files_are_refused_as_weights_and_checkpoints() {
    let scratch = ScratchDir::new("special");
    let fifo = scratch.join("fifo.safetensors");
    make_fifo(&fifo);
    // Sparse: its size is claimed, not written.
    let huge = scratch.join("huge.safetensors");
    std::fs::File::create(&huge)
        .unwrap()
        .set_len(trainer_process::checkpoint::MAX_FILE_BYTES as u64 + 1)
        .unwrap();
    let cases = [
        (fifo.clone(), "it is a FIFO, not a regular file"),
        (
            std::path::PathBuf::from("/dev/zero"),
            "it is a character device, not a regular file",
        ),
        (
            scratch.path.clone(),
            "it is a directory, not a regular file",
        ),
        (huge.clone(), "more than the limit of"),
    ];
    for (path, why) in &cases {
        let path = path.to_string_lossy().into_owned();
        let line = run_err(&tiny_with(&["--iterations", "1", "--init-weights", &path]));
        assert!(line.contains(&path) && line.contains(why), "{line}");
        let out = scratch.arg("out.safetensors");
        let line = run_err(&["export", &path, "--out", &out].map(String::from));
        assert!(line.contains(&path) && line.contains(why), "{line}");
    }
}
