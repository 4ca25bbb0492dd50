//! The launcher (`deeptrack demo`) as a user runs it: the whole pipeline as
//! child processes, stopped cleanly. What it does when a child dies or
//! freezes is the fault suite's (tests/faults.rs).

mod support;

use std::time::Duration;

use common::ipc::shm_files;
use support::Child;

/// `pid` of each "deeptrack demo: started NAME (pid PID)" line.
fn started_children(lines: &[String]) -> Vec<(String, u32)> {
    lines
        .iter()
        .filter_map(|l| l.strip_prefix("deeptrack demo: started "))
        .filter_map(|rest| {
            let (name, pid) = rest.split_once(" (pid ")?;
            Some((name.to_string(), pid.trim_end_matches(')').parse().ok()?))
        })
        .collect()
}

/// The demo reported the filter's summary, and it answered scans.
fn assert_filter_answered(lines: &[String]) {
    let summary = lines
        .iter()
        .find_map(|l| l.strip_prefix("deeptrack demo: filter_process summary: "))
        .unwrap_or_else(|| panic!("the filter's summary is reported: {lines:#?}"));
    let summary: common::summary::FilterSummary = serde_json::from_str(summary).unwrap();
    assert!(summary.steps > 0, "the filter answered scans: {summary:?}");
}

fn alive(pid: u32) -> bool {
    std::path::Path::new(&format!("/proc/{pid}")).exists()
}

fn demo_prefix(launcher: &Child) -> String {
    format!("dt_demo_{}_", launcher.process.pid())
}

#[test]
fn demo_for_3_seconds_stops_every_child_and_leaves_no_shared_memory() {
    let mut launcher = Child::spawn(
        "deeptrack",
        &[
            "demo".into(),
            "--seconds".into(),
            "3".into(),
            "--plain".into(),
            "--status-interval".into(),
            "0.5".into(),
        ],
    );
    let status = launcher
        .process
        .wait_timeout(Duration::from_secs(120))
        .unwrap()
        .expect("the demo ends by itself after --seconds 3");
    let lines = launcher.lines();
    assert!(status.success(), "demo failed: {lines:#?}");
    let children = started_children(&lines);
    let names: Vec<&str> = children.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["filter_process", "trainer_process", "sim_process"]);
    for (name, pid) in &children {
        assert!(!alive(*pid), "{name} (pid {pid}) outlived the demo");
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with(&format!("deeptrack demo: {name} exited with code 0"))),
            "{name} did not exit cleanly: {lines:#?}"
        );
    }
    assert_filter_answered(&lines);
    // The launcher's status line carries the filter's own health report
    // (the status topic), not only what the launcher sees of its answers.
    assert!(
        lines
            .iter()
            .any(|l| l.contains("health: ") && l.contains("filter running")),
        "no status line with the filter's health: {lines:#?}"
    );
    let left = shm_files(&demo_prefix(&launcher)).unwrap();
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

/// `cargo run --release` builds only the launcher, so role binaries beside it
/// are missing (a fresh clone) or left over from an older build: the demo
/// starts each role from its own executable (`deeptrack __role NAME …`),
/// still as separate processes, and never runs the leftovers (here, decoys
/// that fail).
#[test]
fn the_launcher_runs_every_role_from_its_own_executable_not_stale_role_binaries() {
    use std::os::unix::fs::PermissionsExt as _;
    let dir = support::ScratchDir::new("launcher_alone");
    let launcher = dir.join("deeptrack");
    std::fs::copy(support::binary("deeptrack").path, &launcher).unwrap();
    for stale in ["sim_process", "filter_process"] {
        let path = dir.join(stale);
        std::fs::write(&path, "#!/bin/sh\necho stale binary ran >&2\nexit 3\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let program = deeptrack::procs::Program::at(&launcher);
    let lines = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
    let sink = {
        let lines = std::sync::Arc::clone(&lines);
        std::sync::Arc::new(move |_: &str, line: &str| lines.lock().unwrap().push(line.to_string()))
    };
    let args = ["demo", "--seconds", "2", "--plain", "--no-trainer"].map(String::from);
    let mut demo = deeptrack::procs::Managed::spawn("deeptrack", &program, &args, sink).unwrap();
    let status = demo
        .wait_timeout(Duration::from_secs(120))
        .unwrap()
        .expect("ends after 2 s");
    let lines = lines.lock().unwrap().clone();
    assert!(status.success(), "{lines:#?}");
    assert!(
        !lines.iter().any(|l| l.contains("stale binary ran")),
        "{lines:#?}"
    );
    let children = started_children(&lines);
    assert_eq!(children.len(), 2, "{lines:#?}");
    assert_filter_answered(&lines);
}

#[test]
fn an_unknown_role_is_refused_with_the_list_of_roles() {
    let mut c = Child::spawn("deeptrack", &["__role".into(), "mapper".into()]);
    let status = c
        .process
        .wait_timeout(Duration::from_secs(30))
        .unwrap()
        .expect("exits");
    assert!(!status.success());
    let text = c.lines().join("\n");
    assert!(
        text.contains("Unable to run the role \"mapper\"") && text.contains("sim_process"),
        "{text}"
    );
}

#[test]
fn the_live_trainer_fine_tunes_with_the_weight_files_own_positive_weight() {
    let ipc = common::ipc::IpcConfig::default();
    let weight_after = |args: &[String]| {
        let at = args.iter().position(|a| a == "--positive-weight").unwrap();
        args[at + 1].clone()
    };
    // The shipped file's own settings (stage 5: weight 6, behind targets).
    let shipped = deeptrack::stages::live_trainer_args(&ipc, None).unwrap();
    let (_, meta) = network::weight_file::load_default().unwrap();
    assert_eq!(weight_after(&shipped), meta.positive_weight.to_string());
    assert_eq!(
        shipped.iter().any(|a| a == "--target-occupied"),
        meta.target_occupied.separate_targets(),
        "{shipped:?}"
    );
    // A file trained with the plain loss is fine-tuned with the plain loss.
    let dir = support::ScratchDir::new("live_trainer_weight");
    let plain = dir.join("plain.safetensors");
    support::write_untrained_weights(&plain, &common::geometry::GridSpec::default(), 3);
    let args = deeptrack::stages::live_trainer_args(&ipc, Some(&plain)).unwrap();
    assert_eq!(weight_after(&args), "1", "{args:?}");
    assert!(!args.iter().any(|a| a == "--target-occupied"), "{args:?}");
    // A file trained on behind targets is fine-tuned on them.
    let (params, meta) = network::weight_file::load(&plain).unwrap();
    let behind = dir.join("behind.safetensors");
    let meta = network::weight_file::WeightFileMeta {
        target_occupied: network::loss::TargetOccupied::Behind,
        positive_weight: 6.0,
        ..meta
    };
    network::weight_file::save(&behind, &params, &meta).unwrap();
    let args = deeptrack::stages::live_trainer_args(&ipc, Some(&behind)).unwrap();
    assert_eq!(weight_after(&args), "6", "{args:?}");
    let at = args.iter().position(|a| a == "--target-occupied").unwrap();
    assert_eq!(args[at + 1], "behind");
    assert_eq!(args.iter().filter(|a| *a == "--positive-weight").count(), 1);
    // A file that is not a weight file is named.
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, b"not weights").unwrap();
    let err = deeptrack::stages::live_trainer_args(&ipc, Some(&bad)).unwrap_err();
    assert!(format!("{err:#}").contains("bad.safetensors"), "{err:#}");
}

/// `deeptrack demo --world people-indoor`: the filter runs the built-in
/// people-indoor weights on their 80x80 grid and answers the simulator's
/// scans of that world, and the live trainer fine-tuning them starts on the
/// same grid (a trainer on another grid refuses the weights and exits with
/// an error, which the demo would report and restart).
#[test]
fn demo_in_the_people_indoor_world_answers_on_its_grid_with_the_trainer() {
    let mut launcher = Child::spawn(
        "deeptrack",
        &[
            "demo",
            "--world",
            "people-indoor",
            "--seconds",
            "4",
            "--plain",
        ]
        .map(String::from),
    );
    let status = launcher
        .process
        .wait_timeout(Duration::from_secs(120))
        .unwrap()
        .expect("the demo ends by itself after --seconds 4");
    let lines = launcher.lines();
    assert!(status.success(), "demo failed: {lines:#?}");
    let grid = simulator::PEOPLE_INDOOR_GRID;
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("[filter_process] filter: weights: ")
                && l.contains("built-in people-indoor weights")
                && l.ends_with(&format!("grid {}x{}", grid.width, grid.height))),
        "the filter runs the people-indoor weights on their grid: {lines:#?}"
    );
    let children = started_children(&lines);
    let names: Vec<&str> = children.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["filter_process", "trainer_process", "sim_process"]);
    for (name, _) in &children {
        let ends: Vec<&String> = lines
            .iter()
            .filter(|l| l.starts_with(&format!("deeptrack demo: {name} exited")))
            .collect();
        assert!(
            ends.len() == 1 && ends[0].contains("exited with code 0"),
            "{name} ran once and exited cleanly: {lines:#?}"
        );
    }
    assert_filter_answered(&lines);
    let left = shm_files(&demo_prefix(&launcher)).unwrap();
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

/// `deeptrack CMD…` as another terminal runs it: default flags, none of the
/// test's environment saying which pipeline (instance or prefix).
fn from_another_terminal(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_deeptrack"))
        .args(args)
        .env_remove("DEEPTRACK_IOX2_PREFIX")
        .env_remove("DEEPTRACK_INSTANCE")
        .output()
        .expect("deeptrack runs")
}

/// A demo on `--instance NAME` is found by that name alone from other
/// processes (`view`, `topic list`, `list`), refuses a second demo on the
/// instance while it runs (naming itself), and once killed with SIGKILL is
/// no longer listed nor blocks the name.
#[test]
fn a_demo_is_found_by_its_instance_name_and_a_second_one_is_refused() {
    let name = support::Pipeline::new("found").ipc.instance.clone();
    let mut launcher = Child::spawn(
        "deeptrack",
        &["demo", "--instance", &name, "--plain", "--no-trainer"].map(String::from),
    );
    let found =
        launcher.wait_for_line("deeptrack demo: found as instance", Duration::from_secs(60));
    assert!(
        found.contains(&format!("`deeptrack view --instance {name}`")),
        "{found}"
    );
    launcher.wait_for_line("started sim_process", Duration::from_secs(60));
    let children = started_children(&launcher.lines());

    let view = from_another_terminal(&["view", "--instance", &name, "--plain", "--frames", "5"]);
    let out = String::from_utf8_lossy(&view.stdout);
    assert!(
        view.status.success(),
        "{out}{}",
        String::from_utf8_lossy(&view.stderr)
    );
    let last = out.lines().last().unwrap_or_default();
    assert!(
        last.contains("frames=5") && last.contains("truth=yes"),
        "{out}"
    );

    let topics = from_another_terminal(&["topic", "list", "--instance", &name]);
    let topics = String::from_utf8_lossy(&topics.stdout);
    for topic in ["scan", "occupancy", "truth", "status"] {
        assert!(
            topics.contains(&format!("deeptrack/{name}/{topic}\n")),
            "{topics}"
        );
    }

    let listed = from_another_terminal(&["list"]);
    let listed = String::from_utf8_lossy(&listed.stdout).into_owned();
    let ours: Vec<&str> = listed
        .lines()
        .skip_while(|l| !l.starts_with(&format!("{name}  ")))
        .take_while(|l| l.starts_with(&name) || l.starts_with("  "))
        .collect();
    let launcher_pid = launcher.process.pid();
    assert!(
        ours.first()
            .is_some_and(|l| l.contains(&format!("launcher pid {launcher_pid},"))),
        "{listed}"
    );
    for (role, pid) in &children {
        assert!(
            ours.iter()
                .any(|l| l.starts_with(&format!("  {role}  pid {pid}  nodes "))),
            "{role} (pid {pid}) not listed: {listed}"
        );
    }

    let second = from_another_terminal(&["demo", "--instance", &name, "--plain", "--seconds", "1"]);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "Unable to start the instance \"{name}\" since it is running: pid {launcher_pid} started it"
        )),
        "{stderr}"
    );
    assert!(!stderr.contains("started filter_process"), "{stderr}");

    // Killed without any cleanup: its registration and nodes are dead.
    launcher.process.signal(libc::SIGKILL).unwrap();
    launcher
        .process
        .wait_timeout(Duration::from_secs(30))
        .unwrap()
        .expect("the launcher dies");
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while children.iter().any(|(_, pid)| alive(*pid)) {
        assert!(
            std::time::Instant::now() < deadline,
            "children outlived the launcher"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let listed = from_another_terminal(&["list"]);
    let listed = String::from_utf8_lossy(&listed.stdout);
    assert!(!listed.contains(&name), "{listed}");
    let next = from_another_terminal(&[
        "demo",
        "--instance",
        &name,
        "--plain",
        "--seconds",
        "1",
        "--no-trainer",
    ]);
    assert!(
        next.status.success(),
        "{}",
        String::from_utf8_lossy(&next.stderr)
    );
}

/// `demo --plain` prints the view's status line, with the live occluded
/// F1, on stdout every `--status-interval`.
#[test]
fn the_plain_demo_prints_the_live_f1() {
    let mut launcher = Child::spawn(
        "deeptrack",
        &[
            "demo",
            "--seconds",
            "3",
            "--plain",
            "--no-trainer",
            "--status-interval",
            "0.5",
        ]
        .map(String::from),
    );
    let status = launcher
        .process
        .wait_timeout(Duration::from_secs(120))
        .unwrap()
        .expect("the demo ends by itself after --seconds 3");
    assert!(status.success(), "{:#?}", launcher.lines());
    let stdout = launcher.process.stdout();
    let figures: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("view: ") && l.contains("truth=yes"))
        .collect();
    assert!(figures.len() >= 2, "{stdout}");
    let f1 = figures
        .last()
        .unwrap()
        .split_whitespace()
        .find_map(|kv| kv.strip_prefix("occluded_f1="))
        .and_then(|v| v.parse::<f64>().ok())
        .unwrap_or_else(|| panic!("no F1: {stdout}"));
    assert!((0.0..=1.0).contains(&f1), "{stdout}");
}
