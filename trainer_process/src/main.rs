//! `trainer_process`: trains the network (see `--help`) or, with `bench`,
//! measures how fast it trains.

fn main() -> std::process::ExitCode {
    trainer_process::main_from(std::env::args())
}
