//! The deployment configuration file (`--config FILE`, common::config):
//! every role and the launcher read it, flags win over it and it over the
//! defaults, its values go through each flag's own validation, unknown keys
//! are errors naming the file, the key and the line, the launcher hands it
//! to the roles it starts, and the documented example
//! (docs/deploy/real-scanner.toml) is a file every role accepts.

mod support;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::config::{self, Role};
use support::{Child, Pipeline, ScratchDir};

/// A bound against hanging, never waited out when the expected line comes.
const PATIENCE: Duration = Duration::from_secs(60);

/// The documented example for a real-scanner deployment.
fn example() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/deploy/real-scanner.toml")
}

/// Parses `args` after the program name as `P` would with `role`'s file.
fn parse<P: clap::Parser>(program: &str, args: &[&str], role: Role) -> P {
    config::parse::<P>(std::iter::once(program).chain(args.iter().copied()), role)
        .unwrap_or_else(|e| panic!("{program} {args:?}: {e}"))
}

#[test]
fn every_role_reads_the_documented_example() {
    let file = example();
    let file = file.to_str().unwrap();
    let text = std::fs::read_to_string(file).unwrap();
    let c = config::DeploymentConfig::from_toml(&text).unwrap();
    let filter: filter_process::cli::Cli =
        parse("filter_process", &["--config", file], Role::Filter);
    let run = &filter.run;
    assert_eq!(run.ipc.instance, c.pipeline.instance.clone().unwrap());
    assert_eq!(
        run.weights.as_deref(),
        c.pipeline.weights.as_deref().map(Path::new)
    );
    assert_eq!(run.core.core, c.filter.core);
    assert_eq!(Some(run.budget_ms), c.filter.budget_ms);
    assert_eq!(run.grid.grid_width, c.grid.width);
    assert_eq!(run.grid.robot_row, c.grid.robot_row);
    // The file's grid is the weights' (the filter refuses other cell counts).
    let plan = run.plan().unwrap();
    assert_eq!((plan.grid.width, plan.grid.height), (80, 80));

    let trainer: trainer_process::cli::Cli =
        parse("trainer_process", &["--config", file], Role::Trainer);
    let train = &trainer.train;
    assert_eq!(train.core.core, c.trainer.core);
    assert_eq!(Some(train.core.core_optional), c.trainer.core_optional);
    assert_eq!(
        train.init_weights.as_deref(),
        c.pipeline.weights.as_deref().map(Path::new)
    );
    assert_eq!(Some(train.grid.grid_height), c.grid.height);

    let sim: sim_process::cli::Cli = parse("sim_process", &["--config", file], Role::Sim);
    assert_eq!(sim.rate_hz, c.scanner.rate_hz);
    assert_eq!(Some(sim.grid.resolution), c.grid.resolution);

    let launcher: deeptrack::cli::Cli = parse("deeptrack", &["demo", "--config", file], Role::Demo);
    let Some(deeptrack::cli::Command::Demo(demo)) = launcher.command else {
        panic!("not the demo")
    };
    assert_eq!(demo.rate_hz, c.scanner.rate_hz);
    assert_eq!(
        demo.weights.as_deref(),
        c.pipeline.weights.as_deref().map(Path::new)
    );
}

#[test]
fn flags_win_over_the_file_and_the_file_over_the_defaults() {
    let dir = ScratchDir::new("config_precedence");
    let file = dir.join("d.toml");
    std::fs::write(&file, "[filter]\nbudget-ms = 25\nwait = \"spin\"\n").unwrap();
    let file = file.to_str().unwrap();
    let from_file: filter_process::cli::Cli =
        parse("filter_process", &["--config", file], Role::Filter);
    assert_eq!(from_file.run.budget_ms, 25.0);
    assert_eq!(from_file.run.wait, filter_process::cli::WaitMode::Spin);
    let flag: filter_process::cli::Cli = parse(
        "filter_process",
        &["--budget-ms", "7", "--config", file],
        Role::Filter,
    );
    assert_eq!(
        (flag.run.budget_ms, flag.run.wait),
        (7.0, filter_process::cli::WaitMode::Spin)
    );
    let none: filter_process::cli::Cli = parse("filter_process", &[], Role::Filter);
    assert_eq!(
        (none.run.budget_ms, none.run.wait),
        (100.0, filter_process::cli::WaitMode::Block)
    );
}

/// Runs `name` with `args` until it exits; its status and stderr lines.
fn exit_of(name: &str, args: &[String]) -> (Option<i32>, Vec<String>) {
    let mut child = Child::spawn(name, args);
    let status = child
        .process
        .wait_timeout(PATIENCE)
        .unwrap()
        .unwrap_or_else(|| panic!("{name} {args:?} still ran after {PATIENCE:?}"));
    (status.code(), child.lines())
}

#[test]
fn a_bad_file_is_refused_naming_the_file_the_key_and_the_line() {
    let dir = ScratchDir::new("config_errors");
    let pipeline = Pipeline::new("config_errors");
    let cases = [
        (
            "[pipeline]\ninstance = \"x\"\n\n[filter]\ncore = 0\nbudget = 5\n",
            "filter.budget (line 6) is invalid: unknown field `budget`, expected one of",
        ),
        (
            "[filtre]\ncore = 0\n",
            "filtre (line 1) is invalid: unknown field `filtre`",
        ),
        (
            "[filter]\ncore = \"zero\"\n",
            "filter.core (line 2) is invalid: invalid type: string \"zero\", expected",
        ),
    ];
    for (i, (text, reason)) in cases.into_iter().enumerate() {
        let file = dir.join(&format!("bad{i}.toml"));
        std::fs::write(&file, text).unwrap();
        let expected = format!(
            "Unable to use the configuration file {} since {reason}",
            file.display()
        );
        for (name, lead) in [
            ("filter_process", "filter_process: error: "),
            ("sim_process", "sim_process: error: "),
            ("trainer_process", "trainer_process: error: "),
        ] {
            let mut args = pipeline.args();
            args.extend(["--config".to_string(), file.display().to_string()]);
            let (code, lines) = exit_of(name, &args);
            assert_eq!(code, Some(1), "{name}: {lines:#?}");
            let line = lines
                .iter()
                .find_map(|l| l.strip_prefix(lead))
                .unwrap_or_else(|| panic!("{name}: no error line in {lines:#?}"));
            assert!(
                line.starts_with(&expected),
                "{name}: {line}\nexpected: {expected}"
            );
        }
    }
    let missing = dir.join("missing.toml");
    let (code, lines) = exit_of(
        "deeptrack",
        &[
            "demo".into(),
            "--plain".into(),
            "--config".into(),
            missing.display().to_string(),
        ],
    );
    assert_eq!(code, Some(1), "{lines:#?}");
    assert!(
        lines.iter().any(|l| l.starts_with(&format!(
            "deeptrack: error: Unable to read the configuration file {} since",
            missing.display()
        ))),
        "{lines:#?}"
    );
}

#[test]
fn the_files_values_go_through_the_flags_validation_and_the_flag_wins() {
    let dir = ScratchDir::new("config_validation");
    let pipeline = Pipeline::new("config_validation");
    let file = dir.join("d.toml");
    std::fs::write(&file, "[filter]\nbudget-ms = -1\ncore = 4095\n").unwrap();
    let with = |extra: &[&str]| {
        let mut args = support::filter_args(&pipeline, extra);
        // support::filter_args passes --budget-ms itself; drop it so the file's counts.
        let at = args.iter().position(|a| a == "--budget-ms").unwrap();
        args.drain(at..at + 2);
        args.extend(["--config".to_string(), file.display().to_string()]);
        args
    };
    let (code, lines) = exit_of("filter_process", &with(&["--budget-ms", "1000"]));
    assert_eq!(code, Some(1), "{lines:#?}");
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("filter_process: error: Unable to pin to --core 4095 since")),
        "{lines:#?}"
    );
    let (code, lines) = exit_of("filter_process", &with(&["--core", "0"]));
    assert_eq!(code, Some(1), "{lines:#?}");
    assert!(
        lines.iter().any(|l| l
            == "filter_process: error: Unable to use --budget-ms -1 since it must be a positive number"),
        "{lines:#?}"
    );
    // Both flags given: the file changes nothing, and the filter starts.
    let filter = Child::spawn(
        "filter_process",
        &with(&["--core", "0", "--budget-ms", "1000"]),
    );
    filter.wait_for_line(filter_process::READY_LINE, PATIENCE);
}

#[test]
fn the_demo_hands_its_file_to_the_roles_it_starts() {
    let dir = ScratchDir::new("config_demo");
    let pipeline = Pipeline::new("config_demo");
    let file = dir.join("d.toml");
    // Only the filter reads [filter]: its failure, reported by the
    // supervisor, shows the file reached it.
    std::fs::write(&file, "[filter]\nbudget-ms = -1\n").unwrap();
    let args: Vec<String> = [
        "demo",
        "--plain",
        "--no-trainer",
        "--instance",
        &pipeline.ipc.instance,
        "--max-restarts",
        "0",
        "--config",
        file.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec();
    let (code, lines) = exit_of("deeptrack", &args);
    assert_eq!(code, Some(1), "{lines:#?}");
    let error = lines
        .iter()
        .find(|l| l.starts_with("deeptrack: error: "))
        .unwrap_or_else(|| panic!("no error line: {lines:#?}"));
    assert!(
        error.contains("filter_process") && error.contains("Unable to use --budget-ms -1"),
        "{error}"
    );
}
