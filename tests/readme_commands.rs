//! Every command line the README shows is accepted by the real command-line
//! definitions (the launcher's and each role's clap parser), so an example a
//! user copies is never rejected with exit 2 (as the hand-deploy trainer
//! line once was, passing `--positive-weight` twice).
//!
//! The lines come from the README's fenced `sh` blocks: `cargo run --release
//! [-- ARGS]`, `deeptrack ...`, `filter_process ...`, `trainer_process ...`,
//! `sim_process ...` and `target/release/NAME ...`, joined across
//! backslash-continued lines, with `# comments` and a trailing `&` removed.
//! Placeholders are read as a reader would:
//! * an optional part in brackets (`[--weights FILE]`) is checked both left
//!   out and put in, one bracket at a time, each `a|b` alternative in turn;
//! * an upper-case value (`FILE`, `N`, `NAME`) stands for a sample value
//!   from [`PLACEHOLDERS`];
//! * `...` as the first argument stands for the arguments of the README's
//!   previous line for the same program (`trainer_process ... --resume`).
//!
//! Parsing stops at clap: what the roles check after parsing (files that
//! exist, grids that fit) needs a real run and is tested elsewhere.

use std::collections::BTreeSet;
use std::path::Path;

/// Sample values for the README's upper-case placeholders.
const PLACEHOLDERS: &[(&str, &str)] = &[
    ("FILE", "weights/default.safetensors"),
    ("N", "2"),
    ("NAME", "readme"),
];

/// Programs a README line may run that are not parsed here: the examples
/// are user programs built with `--examples` (their flags are exercised by
/// tests/scanner_example.rs and tests/broken_pipes.rs), and the cargo
/// commands other than `cargo run` (build, test and CI's checks) are cargo's
/// own.
const NOT_PARSED: &[&str] = &[
    "examples/scanner_publisher",
    "examples/occupancy_consumer",
    "cargo build",
    "cargo test",
    "cargo fmt",
    "cargo clippy",
    "cargo doc",
];

/// One command line from the README, ready to parse.
#[derive(Debug, Clone)]
struct Line {
    /// The README line (joined) it came from, for error messages.
    source: String,
    /// `deeptrack`, `filter_process`, `trainer_process` or `sim_process`.
    program: String,
    /// The arguments after the program name, brackets still in.
    args: Vec<String>,
}

/// The command lines of the fenced `sh` blocks of `readme`, continuation
/// lines joined, comments and `&` removed, `...` expanded; lines that run
/// nothing this test parses (output shown in a block, [`NOT_PARSED`]) are
/// left out.
fn command_lines(readme: &str) -> Vec<Line> {
    let mut joined = Vec::new();
    let mut in_sh = false;
    let mut pending = String::new();
    for raw in readme.lines() {
        let fence = raw.trim_start();
        if fence.starts_with("```") {
            in_sh = !in_sh && fence.trim_end() == "```sh";
            continue;
        }
        if !in_sh {
            continue;
        }
        let code = strip_comment(raw).trim_end();
        match code.strip_suffix('\\') {
            Some(head) => {
                pending.push_str(head);
                pending.push(' ');
            }
            None => {
                pending.push_str(code);
                joined.push(std::mem::take(&mut pending));
            }
        }
    }
    let mut lines: Vec<Line> = Vec::new();
    for text in joined {
        let mut tokens: Vec<String> = text.split_whitespace().map(str::to_owned).collect();
        if tokens.last().is_some_and(|t| t == "&") {
            tokens.pop();
        }
        let Some((program, args)) = program_and_args(&tokens) else {
            continue;
        };
        let args = if args.first().is_some_and(|a| a == "...") {
            let previous = lines
                .iter()
                .rev()
                .find(|l| l.program == program)
                .unwrap_or_else(|| panic!("`...` in {text:?} has no earlier {program} line"));
            previous.args.iter().chain(&args[1..]).cloned().collect()
        } else {
            args
        };
        lines.push(Line {
            source: text.trim().to_owned(),
            program,
            args,
        });
    }
    lines
}

/// `line` up to a `#` that starts a shell comment (at the start or after
/// whitespace).
fn strip_comment(line: &str) -> &str {
    let bytes = line.as_bytes();
    let at = (0..bytes.len())
        .find(|&i| bytes[i] == b'#' && (i == 0 || bytes[i - 1].is_ascii_whitespace()));
    &line[..at.unwrap_or(line.len())]
}

/// The program a README line runs and its arguments, or `None` for a line
/// that runs nothing parsed here.
fn program_and_args(tokens: &[String]) -> Option<(String, Vec<String>)> {
    let first = tokens.first()?.as_str();
    let rest = |n: usize| tokens[n.min(tokens.len())..].to_vec();
    match first {
        "cargo" => {
            let words: Vec<&str> = tokens.iter().map(String::as_str).collect();
            match words.as_slice() {
                ["cargo", "run", "--release"] => Some(("deeptrack".into(), vec![])),
                ["cargo", "run", "--release", "--", ..] => Some(("deeptrack".into(), rest(4))),
                [_, sub, ..] if NOT_PARSED.contains(&format!("cargo {sub}").as_str()) => None,
                _ => panic!("a README cargo line this test does not know: {tokens:?}"),
            }
        }
        "deeptrack" | "filter_process" | "trainer_process" | "sim_process" => {
            Some((first.to_owned(), rest(1)))
        }
        _ => {
            let name = first.strip_prefix("target/release/")?;
            if NOT_PARSED.contains(&name) {
                return None;
            }
            Some((name.to_owned(), rest(1)))
        }
    }
}

/// The argument lists `args` stands for: the brackets left out, then each
/// bracket put in alone with each of its `a|b` alternatives; placeholders
/// replaced.
fn variants(args: &[String]) -> Vec<Vec<String>> {
    // (token, index of its bracket group or None)
    let mut tagged: Vec<(String, Option<usize>)> = Vec::new();
    let mut groups = 0;
    let mut open = None;
    for token in args {
        let mut t = token.as_str();
        if let Some(inner) = t.strip_prefix('[') {
            assert!(open.is_none(), "nested brackets in {args:?}");
            open = Some(groups);
            groups += 1;
            t = inner;
        }
        let closes = t.ends_with(']');
        let t = t.strip_suffix(']').unwrap_or(t);
        tagged.push((t.to_owned(), open));
        if closes {
            assert!(open.is_some(), "a `]` without `[` in {args:?}");
            open = None;
        }
    }
    assert!(open.is_none(), "an unclosed `[` in {args:?}");
    let without = |chosen: Option<usize>| -> Vec<Vec<String>> {
        let picked: Vec<&String> = tagged
            .iter()
            .filter(|(_, g)| g.is_none() || *g == chosen)
            .map(|(t, _)| t)
            .collect();
        let alternatives = picked
            .iter()
            .filter(|t| t.contains('|'))
            .map(|t| t.split('|').count())
            .max()
            .unwrap_or(1);
        (0..alternatives)
            .map(|k| {
                picked
                    .iter()
                    .map(|t| match t.split('|').collect::<Vec<_>>().as_slice() {
                        [one] => placeholder(one),
                        alts => alts[k.min(alts.len() - 1)].to_owned(),
                    })
                    .collect()
            })
            .collect()
    };
    let mut all = without(None);
    for g in 0..groups {
        all.extend(without(Some(g)));
    }
    all
}

/// `token`, or the sample value of the placeholder it is.
fn placeholder(token: &str) -> String {
    let is_placeholder = !token.is_empty() && token.chars().all(|c| c.is_ascii_uppercase());
    if !is_placeholder {
        return token.to_owned();
    }
    PLACEHOLDERS
        .iter()
        .find(|(name, _)| *name == token)
        .map(|(_, value)| (*value).to_owned())
        .unwrap_or_else(|| panic!("README placeholder {token} has no sample value in PLACEHOLDERS"))
}

/// The real clap definition of `program`.
fn command(program: &str) -> clap::Command {
    use clap::CommandFactory;
    match program {
        "deeptrack" => deeptrack::cli::Cli::command(),
        "filter_process" => filter_process::cli::Cli::command(),
        "trainer_process" => trainer_process::cli::Cli::command(),
        "sim_process" => sim_process::cli::Cli::command(),
        other => panic!("a README line runs {other}, which this test cannot parse"),
    }
}

/// Every rejection of `lines`' variants, as "`line` (as ARGS): clap's error".
fn rejections(lines: &[Line]) -> Vec<String> {
    let mut failures = Vec::new();
    for line in lines {
        for args in variants(&line.args) {
            let argv = std::iter::once(line.program.clone()).chain(args.iter().cloned());
            if let Err(e) = command(&line.program).try_get_matches_from(argv) {
                failures.push(format!(
                    "`{}` (as {} {}): {}",
                    line.source,
                    line.program,
                    args.join(" "),
                    e.render()
                ));
            }
        }
    }
    failures
}

#[test]
fn every_readme_command_line_parses() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md");
    let readme = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("Unable to read {} since {e}", path.display()));
    let lines = command_lines(&readme);
    let programs: BTreeSet<&str> = lines.iter().map(|l| l.program.as_str()).collect();
    assert_eq!(
        programs,
        BTreeSet::from([
            "deeptrack",
            "filter_process",
            "sim_process",
            "trainer_process"
        ]),
        "the README shows every program's command line: {lines:#?}"
    );
    let failures = rejections(&lines);
    assert!(
        failures.is_empty(),
        "{} README command line(s) rejected:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn a_rejected_line_is_reported_with_its_source() {
    // The hand-deploy trainer line as it once was (a flag given twice), and
    // an optional part whose alternative is not a value of the flag.
    let readme = "\
text
```sh
trainer_process --source live --positive-weight 6 \\
  --positive-weight 3   # twice
filter_process --core 0 [--wait block|poll]
```
";
    let lines = command_lines(readme);
    assert_eq!(lines.len(), 2, "{lines:#?}");
    let failures = rejections(&lines);
    assert_eq!(failures.len(), 2, "{failures:#?}");
    assert!(failures[0].starts_with("`trainer_process --source live --positive-weight 6"));
    assert!(failures[0].contains("--positive-weight"), "{}", failures[0]);
    assert!(
        failures[1].contains("(as filter_process --core 0 --wait poll)"),
        "{}",
        failures[1]
    );
}

#[test]
fn placeholders_and_ellipses_are_read_as_a_reader_would() {
    let readme = "\
```sh
cargo run --release -- view [--instance NAME]
sim_process --rate-hz 10
sim_process ... --seed 3 &
cargo build --release --workspace
seq 27 age 0.46 ms
```
```text
deeptrack not-a-command
```
";
    let lines = command_lines(readme);
    let shown: Vec<(String, Vec<Vec<String>>)> = lines
        .iter()
        .map(|l| (l.program.clone(), variants(&l.args)))
        .collect();
    let s = |v: &[&str]| v.iter().map(|t| t.to_string()).collect::<Vec<_>>();
    assert_eq!(
        shown,
        vec![
            (
                "deeptrack".to_owned(),
                vec![s(&["view"]), s(&["view", "--instance", "readme"])]
            ),
            ("sim_process".to_owned(), vec![s(&["--rate-hz", "10"])]),
            (
                "sim_process".to_owned(),
                vec![s(&["--rate-hz", "10", "--seed", "3"])]
            ),
        ]
    );
    assert!(rejections(&lines).is_empty());
}
