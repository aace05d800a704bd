//! detumble (temporary glue of the study branch).
use clap::{Parser, Subcommand};
use detumble::cli;

#[derive(Parser)]
#[command(name = "detumble", version, about = "Monte Carlo robustness studies of space-robot controllers")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a study into a results folder (resumes an unfinished one).
    Run(cli::run::RunArgs),
    /// Check a study and print its design table.
    Validate(cli::validate::ValidateArgs),
    /// Summarize a results folder.
    Summarize(cli::summarize::SummarizeArgs),
}

fn main() -> std::process::ExitCode {
    let r = match Cli::parse().command {
        Command::Run(a) => cli::run::run(&a),
        Command::Validate(a) => cli::validate::run(&a),
        Command::Summarize(a) => cli::summarize::run(&a),
    };
    r.unwrap_or_else(|e| {
        eprintln!("error: {e:#}");
        std::process::ExitCode::FAILURE
    })
}
