//! `deeptrack eval` and `deeptrack render` as a user runs them: the real
//! binary, a weight file this test writes, a few held-out sequences.

mod support;

use std::process::{Command, Output};

use common::geometry::GridSpec;
use deeptrack::eval::plot::PLOT_SIZE;
use deeptrack::eval::{EvalConfig, Protocol, evaluate_weights};
use deeptrack::panels::{LEGEND, ROBOT, UNSEEN};
use deeptrack::render::{FrameLayout, GIF_FILE, SWATCH, frame_file};
use serde_json::Value;
use simulator::EVAL_SEED_BASE;
use support::{ScratchDir, write_untrained_weights};

fn deeptrack(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_deeptrack"))
        .args(args)
        .output()
        .expect("the deeptrack binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The command failed and its stderr says `why`.
fn assert_refused(o: &Output, why: &str) {
    assert!(!o.status.success(), "{}", stderr(o));
    assert!(stderr(o).contains(why), "{}", stderr(o));
}

#[test]
fn eval_json_holds_every_figure_and_matches_the_in_process_evaluation() {
    let dir = ScratchDir::new("eval-json");
    let weights = dir.join("w.safetensors");
    write_untrained_weights(&weights, &GridSpec::default(), 7);
    let plot = dir.join("horizon.png");
    let seeds = format!("{EVAL_SEED_BASE}..{}", EVAL_SEED_BASE + 2);
    let out = deeptrack(&[
        "eval",
        "--weights",
        weights.to_str().unwrap(),
        "--seeds",
        &seeds,
        "--steps",
        "45",
        "--json",
        "--plot",
        plot.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");

    let scenario = &json["scenario"];
    assert_eq!(scenario["seeds"]["start"], EVAL_SEED_BASE);
    assert_eq!(scenario["seeds"]["end"], EVAL_SEED_BASE + 2);
    assert_eq!(scenario["steps"], 45);
    assert_eq!(scenario["warmup"], 20);
    assert_eq!(scenario["shape"], "circle");
    assert_eq!(scenario["noise"], 0.0);
    assert_eq!(scenario["weights"]["path"], weights.to_str().unwrap());
    assert_eq!(scenario["weights"]["seed"], 7);
    assert_eq!(scenario["weights"]["iteration"], 0);

    let unit = |v: &Value, what: &str| {
        let x = v
            .as_f64()
            .unwrap_or_else(|| panic!("{what} is a number: {v}"));
        assert!((0.0..=1.0).contains(&x), "{what} = {x}");
        x
    };
    for system in ["model", "observation_only", "last_seen"] {
        let s = &json[system];
        assert!(s["bce"].as_f64().unwrap() > 0.0, "{system}");
        for split in ["visible", "occluded", "blind"] {
            let v = &s[split];
            for figure in ["precision", "recall", "f1"] {
                unit(&v[figure], &format!("{system}.{split}.{figure}"));
            }
            for count in ["tp", "fp", "fn"] {
                assert!(v[count].is_u64(), "{system}.{split}.{count}: {v}");
            }
        }
        let blind: Vec<f64> = s["blind_f1_by_k"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| unit(v, "blind_f1_by_k"))
            .collect();
        assert_eq!(blind.len(), 10, "{system}");
        // The same frames with their precision, recall and counts.
        let by_k = s["blind_by_k"].as_array().unwrap();
        assert_eq!(by_k.len(), 10, "{system}");
        for (k, (split, f1)) in by_k.iter().zip(&blind).enumerate() {
            assert_eq!(split["f1"].as_f64().unwrap(), *f1, "{system} k={}", k + 1);
            unit(&split["precision"], "blind_by_k.precision");
            unit(&split["recall"], "blind_by_k.recall");
        }
        let horizon = s["horizon_f1"].as_array().unwrap();
        assert_eq!(horizon.len(), 11, "{system}");
        unit(&s["hidden_object_recall"], "hidden_object_recall");
        // Every predictor is scored on the same cells.
        for split in ["visible", "occluded", "blind"] {
            assert_eq!(
                s[split]["cells"], json["model"][split]["cells"],
                "{system}.{split}"
            );
        }
    }
    // 2 sequences × 25 scored frames: 15 shown (20–29, 40–44), 10 blanked.
    assert_eq!(json["model"]["blind"]["cells"], 2 * 10 * 2500);
    // Observation only sees nothing in blind frames.
    assert_eq!(json["observation_only"]["blind"]["f1"], 0.0);

    // The in-process helper gives the same numbers.
    let config = EvalConfig {
        seeds: EVAL_SEED_BASE..EVAL_SEED_BASE + 2,
        steps: 45,
        protocol: Protocol::default(),
        ..EvalConfig::default()
    };
    let (report, source) = evaluate_weights(Some(&weights), &config).unwrap();
    assert_eq!(source.path.as_deref(), Some(weights.as_path()));
    assert_eq!(
        json["model"]["occluded"]["f1"].as_f64().unwrap(),
        report.model.occluded.f1()
    );
    assert_eq!(
        json["last_seen"]["blind_f1_by_k"][0].as_f64().unwrap(),
        report.last_seen.blind_f1_by_k()[0]
    );
    assert_eq!(
        json["model"]["bce"].as_f64().unwrap(),
        report.model.all.bce()
    );

    let png = image::open(&plot).expect("the plot is a PNG").to_rgb8();
    assert_eq!(png.dimensions(), PLOT_SIZE);
}

#[test]
fn eval_table_names_every_system_and_refuses_training_seeds() {
    let dir = ScratchDir::new("eval-table");
    let weights = dir.join("w.safetensors");
    write_untrained_weights(&weights, &GridSpec::default(), 1);
    let seeds = format!("{EVAL_SEED_BASE}..{}", EVAL_SEED_BASE + 1);
    let out = deeptrack(&[
        "eval",
        "--weights",
        weights.to_str().unwrap(),
        "--seeds",
        &seeds,
        "--steps",
        "25",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8(out.stdout).unwrap();
    for needle in [
        "model",
        "observation_only",
        "last_seen",
        "occluded",
        "blind F1, k =",
        "horizon F1, n =",
    ] {
        assert!(table.contains(needle), "{needle:?} missing from\n{table}");
    }

    let out = deeptrack(&[
        "eval",
        "--weights",
        weights.to_str().unwrap(),
        "--seeds",
        "0..4",
    ]);
    assert_refused(&out, "reserved for training");

    let missing = dir.join("missing.safetensors");
    let out = deeptrack(&["eval", "--weights", missing.to_str().unwrap()]);
    assert_refused(&out, "missing.safetensors");
}

#[test]
fn render_writes_decodable_frames_and_a_gif_of_the_layouts_size() {
    let dir = ScratchDir::new("render");
    let weights = dir.join("w.safetensors");
    let grid = GridSpec::default();
    write_untrained_weights(&weights, &grid, 3);
    let out_dir = dir.join("frames");
    let steps = 12;
    let out = deeptrack(&[
        "render",
        "--weights",
        weights.to_str().unwrap(),
        "--steps",
        &steps.to_string(),
        "--scale",
        "3",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let layout = FrameLayout::new(&grid, 3).unwrap();
    let size = layout.size();

    let frames: Vec<image::RgbImage> = (0..steps)
        .map(|t| {
            image::open(out_dir.join(frame_file(t)))
                .unwrap_or_else(|e| panic!("frame {t}: {e}"))
                .to_rgb8()
        })
        .collect();
    assert!(frames.iter().all(|f| f.dimensions() == size));
    assert!(!out_dir.join(frame_file(steps)).exists());

    // Frame 10 is the first dropped one: its observation panel is all unseen;
    // frame 9's is not (the scanner sees most of the grid).
    let (x0, y0) = layout.panel_origin(0);
    let observation = |f: &image::RgbImage| {
        (0..layout.panel.1)
            .flat_map(|y| (0..layout.panel.0).map(move |x| (x, y)))
            .map(|(x, y)| f.get_pixel(x0 + x, y0 + y).0)
            .collect::<Vec<_>>()
    };
    // (The robot's marker aside.)
    assert!(
        observation(&frames[10])
            .iter()
            .all(|&px| px == UNSEEN || px == ROBOT)
    );
    assert!(
        observation(&frames[9])
            .iter()
            .any(|&px| px != UNSEEN && px != ROBOT)
    );
    // Every frame marks the robot on each panel and has the legend: a
    // swatch of each colour, the words beside it (text pixels) and the
    // scale bar.
    for f in [&frames[0], &frames[10]] {
        for i in 0..3 {
            let (x, y) = layout.robot_centre(&grid, i);
            assert_eq!(f.get_pixel(x, y).0, ROBOT, "panel {i}");
            // Its cell's neighbours three cells away are not the marker.
            assert_ne!(f.get_pixel(x + 9, y).0, ROBOT, "panel {i}");
        }
        for ((colour, words), &(x, y)) in LEGEND.iter().zip(&layout.legend) {
            assert_eq!(
                f.get_pixel(x + SWATCH / 2, y + 3 + SWATCH / 2).0,
                *colour,
                "{words}"
            );
            let text = (x + SWATCH + 4..x + SWATCH + 40)
                .flat_map(|x| (y..y + 18).map(move |y| (x, y)))
                .filter(|&(x, y)| f.get_pixel(x, y).0[0] > 150)
                .count();
            assert!(text > 10, "no words beside the {words} swatch");
        }
        let &(bar_x, bar_y) = layout.legend.last().unwrap();
        let bar = layout.scale_bar.1;
        // Paper grid of 1 m cells at 3 px a cell: a 20 m bar of 60 px.
        assert_eq!(layout.scale_bar, (20.0, 60));
        let lit = (bar_x..bar_x + bar)
            .filter(|&x| f.get_pixel(x, bar_y + 9).0 == [220; 3])
            .count();
        assert_eq!(lit as u32, bar);
    }

    use image::AnimationDecoder;
    let gif = std::fs::File::open(out_dir.join(GIF_FILE)).unwrap();
    let decoded: Vec<image::Frame> =
        image::codecs::gif::GifDecoder::new(std::io::BufReader::new(gif))
            .unwrap()
            .into_frames()
            .collect::<Result<_, _>>()
            .unwrap();
    assert_eq!(decoded.len(), steps);
    for (f, png) in decoded.iter().zip(&frames) {
        assert_eq!(f.buffer().dimensions(), size);
        // The fixed palette keeps the panels' colours exact.
        let (x, y) = (x0 + 1, y0 + 1);
        let [r, g, b, _] = f.buffer().get_pixel(x, y).0;
        assert_eq!([r, g, b], png.get_pixel(x, y).0);
    }
}

#[test]
fn render_of_a_driving_robot_moves_the_belief_unless_ego_motion_is_off() {
    let dir = ScratchDir::new("render_drive");
    let steps = 40;
    let render = |name: &str, extra: &[&str]| {
        let out_dir = dir.join(name);
        let out = deeptrack(
            &[
                &[
                    "render",
                    "--weights",
                    "people-indoor",
                    "--world",
                    "people-indoor",
                    "--steps",
                    &steps.to_string(),
                    "--scale",
                    "1",
                    "--out",
                    out_dir.to_str().unwrap(),
                ][..],
                extra,
            ]
            .concat(),
        );
        assert!(out.status.success(), "{}", stderr(&out));
        (0..steps)
            .map(|t| std::fs::read(out_dir.join(frame_file(t))).unwrap())
            .collect::<Vec<_>>()
    };
    let drive = ["--robot-motion", "drive"];
    let on = render("on", &drive);
    let off = render("off", &[&drive[..], &["--ego-motion", "off"]].concat());
    // The first frame has no motion yet; later ones differ by the warp.
    assert_eq!(on[0], off[0]);
    assert!(on[1..].iter().zip(&off[1..]).any(|(a, b)| a != b));
    // Standing still, the flag changes nothing.
    assert_eq!(
        render("still_on", &[]),
        render("still_off", &["--ego-motion", "off"])
    );
}

/// The robot driving through the paper's world (`--robot-motion drive`
/// without `--world`): eval scores the shipped weights with and without
/// ego-motion, as the in-process evaluation does, and render warps the
/// belief unless ego-motion is off.
#[test]
fn eval_and_render_drive_through_the_papers_world() {
    let seeds = format!("{EVAL_SEED_BASE}..{}", EVAL_SEED_BASE + 2);
    let drive = ["--robot-motion", "drive"];
    let out = deeptrack(
        &[
            &["eval", "--seeds", &seeds, "--steps", "45", "--json"][..],
            &drive,
        ]
        .concat(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let json: Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    let config = EvalConfig {
        sim: simulator::SimConfig {
            robot: simulator::RobotMotion::Drive(simulator::DriveConfig::paper(1.0)),
            ..simulator::SimConfig::default()
        },
        seeds: EVAL_SEED_BASE..EVAL_SEED_BASE + 2,
        steps: 45,
        ..EvalConfig::default()
    };
    let (report, _) = evaluate_weights(None, &config).unwrap();
    let uncompensated = report.model_uncompensated.as_ref().expect("it drives");
    for (key, scores) in [
        ("model", &report.model),
        ("model_no_ego_motion", uncompensated),
        ("last_seen", &report.last_seen),
    ] {
        assert_eq!(json[key]["blind"]["cells"], 2 * 10 * 2500, "{key}");
        assert_eq!(
            json[key]["occluded"]["f1"].as_f64().unwrap(),
            scores.occluded.f1(),
            "{key}"
        );
    }
    // Compensating changes what the weights predict.
    assert_ne!(report.model.occluded.f1(), uncompensated.occluded.f1());

    let dir = ScratchDir::new("render_paper_drive");
    let steps = 12;
    // The episode's robot drives off at once (that of the first evaluation
    // seed stops for its first 42 steps).
    let seed = (EVAL_SEED_BASE + 1).to_string();
    let render = |name: &str, extra: &[&str]| {
        let out_dir = dir.join(name);
        let out = deeptrack(
            &[
                &[
                    "render",
                    "--seed",
                    &seed,
                    "--steps",
                    &steps.to_string(),
                    "--scale",
                    "1",
                    "--out",
                    out_dir.to_str().unwrap(),
                ][..],
                &drive,
                extra,
            ]
            .concat(),
        );
        assert!(out.status.success(), "{}", stderr(&out));
        (0..steps)
            .map(|t| std::fs::read(out_dir.join(frame_file(t))).unwrap())
            .collect::<Vec<_>>()
    };
    let on = render("on", &[]);
    let off = render("off", &["--ego-motion", "off"]);
    assert_eq!(on[0], off[0]);
    assert!(on[1..].iter().zip(&off[1..]).any(|(a, b)| a != b));
}

/// `deeptrack validate` over a run directory as the trainer leaves it: the
/// shipped checkpoint beside one the trainer writes after 3 iterations.
#[test]
fn validate_scores_each_checkpoint_and_picks_by_the_rule() {
    let dir = ScratchDir::new("validate");
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    // The one checkpoint shipped beside the default weights, whichever it is.
    let shipped_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/checkpoint");
    let shipped = std::fs::read_dir(&shipped_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .expect("a shipped checkpoint");
    let shipped_iteration = trainer_process::checkpoint::load(&shipped)
        .unwrap()
        .state
        .iteration;
    std::fs::copy(&shipped, run.join(shipped.file_name().unwrap())).unwrap();
    let train = deeptrack(&[
        "__role",
        "trainer_process",
        "--source",
        "sim",
        "--iterations",
        "3",
        "--batch",
        "1",
        "--seq-len",
        "10",
        "--publish-every",
        "0",
        "--checkpoint-dir",
        run.to_str().unwrap(),
    ]);
    assert!(train.status.success(), "{}", stderr(&train));

    let plot = dir.join("curves.png");
    let seeds = "1000100000..1000100002";
    let base = [
        "validate",
        run.to_str().unwrap(),
        "--seeds",
        seeds,
        "--steps",
        "60",
    ];
    let out = deeptrack(
        &[
            &base[..],
            &["--every", "0", "--json", "--plot", plot.to_str().unwrap()],
        ]
        .concat(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let v: Value = serde_json::from_slice(&out.stdout).expect("--json prints one JSON object");
    let rows = v["checkpoints"].as_array().unwrap();
    let iterations: Vec<u64> = rows
        .iter()
        .map(|r| r["iteration"].as_u64().unwrap())
        .collect();
    assert_eq!(
        iterations,
        [3, shipped_iteration],
        "every checkpoint, in iteration order"
    );
    let needed = v["rule"]["occluded_f1_needed"].as_f64().unwrap();
    let last_seen = v["last_seen"]["occluded"]["f1"].as_f64().unwrap();
    assert!((needed - (last_seen + 0.05)).abs() < 1e-12, "{v}");
    assert_eq!(v["rule"]["k"], 5);
    assert_eq!(v["rule"]["targets"]["occluded_f1"], 0.6);
    for (row, qualifies) in rows.iter().zip([false, true]) {
        let occluded = row["scores"]["occluded"]["f1"].as_f64().unwrap();
        assert_eq!(row["qualifies"], qualifies, "{row}");
        assert_eq!(occluded >= needed, qualifies, "{row}");
        assert_eq!(row["scores"]["blind_f1_by_k"].as_array().unwrap().len(), 10);
        assert!(row["targets_met"].as_u64().is_some_and(|t| t <= 2), "{row}");
    }
    assert_eq!(v["selected"]["iteration"], shipped_iteration, "{v}");
    assert_eq!(v["scenario"]["seeds"]["count"], 2);
    let png = image::open(&plot).expect("the plot is a PNG").to_rgb8();
    assert_eq!(png.dimensions(), PLOT_SIZE);

    // --every keeps the kept checkpoints only; a bar nobody reaches selects none.
    let every = shipped_iteration.to_string();
    let out = deeptrack(&[&base[..], &["--every", &every, "--margin", "0.5"]].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(
        table.contains(&format!("\n{shipped_iteration} ")) && !table.contains("\n3 "),
        "{table}"
    );
    assert!(table.contains("selected: none"), "{table}");

    // --every that matches nothing says so.
    let out = deeptrack(&[&base[..], &["--every", "7"]].concat());
    assert_refused(&out, "no checkpoint at a multiple of 7");

    // A damaged checkpoint is named, and nothing is printed for the rest.
    let damaged = run.join("checkpoint-0000002000.safetensors");
    std::fs::write(&damaged, b"not a checkpoint").unwrap();
    let out = deeptrack(&base);
    assert_refused(&out, "checkpoint-0000002000");
    assert!(out.stdout.is_empty());
}
