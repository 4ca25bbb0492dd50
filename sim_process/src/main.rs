//! `sim_process`: see the library ([`sim_process::run`]) and `--help`.

use clap::Parser;

fn main() {
    let args = sim_process::Args::parse();
    if let Err(e) = sim_process::run(args) {
        // One line, the whole cause chain: "Unable to X since Y: Z".
        eprintln!("sim_process: error: {e:#}");
        std::process::exit(1);
    }
}
