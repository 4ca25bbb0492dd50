//! `deeptrack-bridge`: see the library ([`zenoh_bridge`]) and `--help`.

use std::process::ExitCode;

use clap::Parser as _;
use zenoh_bridge::cli::BridgeArgs;

fn main() -> ExitCode {
    let args = BridgeArgs::parse();
    let plan = match args.plan() {
        Ok(p) => p,
        Err(e) => {
            runtime::log_line!("deeptrack-bridge: error: {e}");
            return ExitCode::from(2);
        }
    };
    match zenoh_bridge::bridge::run(&args, plan) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            runtime::log_line!(
                "deeptrack-bridge: error: {}",
                runtime::report::one_line(&*e)
            );
            ExitCode::FAILURE
        }
    }
}
