//! The `detumble` command line with the built-in designs ([`detumble::cli::main_with`]).

use std::process::ExitCode;

fn main() -> ExitCode {
    detumble::cli::main_with(detumble::Registry::default())
}
