//! `filter_process`: see the library ([`filter_process::main_from`]) and `--help`.

fn main() -> std::process::ExitCode {
    filter_process::main_from(std::env::args())
}
