//! Stand-in for the `bench` subcommand until the CLI exists: prints one
//! [`trainer_process::bench::BenchResult`] as JSON.
//!
//! `cargo run --release -p trainer_process --example bench_iter -- BATCH SEQ_LEN ITERATIONS`
fn main() -> anyhow::Result<()> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse())
        .collect::<Result<_, _>>()?;
    let [batch, seq_len, iterations] = args[..] else {
        anyhow::bail!("usage: bench_iter BATCH SEQ_LEN ITERATIONS");
    };
    let result = trainer_process::bench::bench_iterations(batch, seq_len, iterations)?;
    println!("{}", serde_json::to_string(&result)?);
    Ok(())
}
