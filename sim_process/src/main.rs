//! `sim_process`: see the library ([`sim_process::main_from`]) and `--help`.

fn main() -> std::process::ExitCode {
    sim_process::main_from(std::env::args())
}
