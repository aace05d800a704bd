// Temporary entry point for the `dynamics` command only (replaced on merge).
use clap::Parser;

#[derive(Parser)]
enum Cli {
    Dynamics(detumble::cli::dynamics::DynamicsArgs),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse() {
        Cli::Dynamics(a) => detumble::cli::dynamics::run(&a),
    }
}
