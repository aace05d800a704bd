//! Commands of the `detumble` binary; the only place that prints or uses `anyhow`.
//!
//! Exit codes: 0 success; 1 a study finished with failed runs; 2 bad input or I/O error.

pub mod dynamics;
pub mod input;
pub mod simulate;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Robustness studies of space-robot controllers (H∞ sliding mode, backstepping + FTISMDO).
#[derive(Debug, Parser)]
#[command(name = "detumble", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// One closed-loop run per controller: time history (Parquet), metrics (JSON), figures.
    Simulate(simulate::SimulateArgs),
    /// Model inspection (mass matrix, Jacobians, momentum) as JSON, for checking against other tools.
    Dynamics(dynamics::DynamicsArgs),
}

/// Run a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Simulate(a) => simulate::run(&a),
        Command::Dynamics(a) => dynamics::run(&a).map(|()| ExitCode::SUCCESS),
    }
}
