//! Stand-in for the `bench` subcommand until the CLI exists: prints one
//! [`common::summary::TrainingIterations`] as JSON.
//!
//! `cargo run --release -p trainer_process --example bench_iter -- BATCH SEQ_LEN ITERATIONS [PATH]`
//! (PATH: portable, avx2 or avx512; default the fastest this CPU runs).
use network::kernels::KernelPath;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (numbers, path) = match args.len() {
        3 => (&args[..], KernelPath::detect()),
        4 => (&args[..3], args[3].parse()?),
        _ => anyhow::bail!("usage: bench_iter BATCH SEQ_LEN ITERATIONS [PATH]"),
    };
    let n: Vec<usize> = numbers
        .iter()
        .map(|a| a.parse())
        .collect::<Result<_, _>>()?;
    let result = trainer_process::bench::bench_iterations_on(path, n[0], n[1], n[2], 1)?;
    println!("{}", serde_json::to_string(&result)?);
    Ok(())
}
