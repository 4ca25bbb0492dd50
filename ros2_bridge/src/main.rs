//! `deeptrack-ros2`: see the library ([`ros2_bridge::bridge`]) and `--help`.

use clap::Parser as _;

fn main() -> std::process::ExitCode {
    let args = ros2_bridge::bridge::Ros2Args::parse();
    match ros2_bridge::bridge::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            runtime::log_line!("deeptrack-ros2: error: {}", runtime::report::one_line(&*e));
            std::process::ExitCode::FAILURE
        }
    }
}
