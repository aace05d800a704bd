//! Commands of the `detumble` binary; the only place that prints or uses `anyhow`.
//!
//! Exit codes (see [`crate::study`]): 0 success; 1 I/O or internal error; 2 bad input (the
//! message names the key; nothing is written); 3 a study finished with failed runs; 4 a
//! results folder refused (another study's).

pub mod completions;
pub mod dynamics;
pub mod paper;
pub mod report;
pub mod run;
pub mod sensitivity;
pub mod serve;
pub mod simulate;
pub mod studies;
pub mod summarize;
pub mod synth;
pub mod tune;
pub mod validate;
pub mod worst_case;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::study::{EXIT_INTERNAL, EXIT_INVALID, StudyError};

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
    /// A Monte Carlo / sweep study into a results folder (resumes an unfinished one).
    Run(run::RunArgs),
    /// Check a study and print its design table.
    Validate(validate::ValidateArgs),
    /// Statistics per controller and design point of a results folder.
    Summarize(summarize::SummarizeArgs),
    /// Sobol sensitivity indices (first order, total, bootstrap CIs) of a Saltelli study's results.
    Sensitivity(sensitivity::SensitivityArgs),
    /// The comparison report (HTML + Markdown) of one or several results or tune folders.
    Report(report::ReportArgs),
    /// Model inspection (mass matrix, Jacobians, momentum) as JSON, for checking against other tools.
    Dynamics(dynamics::DynamicsArgs),
    /// List the shipped studies (names usable wherever a study file is).
    Studies(studies::StudiesArgs),
    /// Every simulation figure of the paper from the shipped studies, and a comparison with its claims.
    Paper(paper::PaperArgs),
    /// Tune a controller's gains or weights on a tune file's training set, then validate the best.
    Tune(tune::TuneArgs),
    /// Search a study's scenario box for the scenario where a controller does worst.
    WorstCase(worst_case::WorstCaseArgs),
    /// Polytopic state-feedback H∞ synthesis by LMIs: synth.json and the gain as TOML.
    Synth(synth::SynthArgs),
    /// Serve a queue of studies and tunes (HTTP JSON API, live page) that survives restarts.
    Serve(serve::ServeArgs),
    /// Submit a study or tune file to a `detumble serve`.
    Submit(serve::SubmitArgs),
    /// List a `detumble serve`'s jobs, or show, wait for or cancel one.
    Jobs(serve::JobsArgs),
    /// Print a shell's completion script (`source <(detumble completions bash)`).
    Completions(completions::CompletionsArgs),
}

/// The exit code of a study command: its own code on success; on error, the message on
/// stderr and the error's code (see [`crate::study::StudyError::exit_code`]).
fn exit_code(r: Result<u8, StudyError>) -> ExitCode {
    match r {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

/// `--json` of the commands that end with a final line (`run`, `tune`, `worst-case`, `synth`).
#[derive(clap::Args, Debug, Clone)]
pub struct JsonArg {
    /// Also print the final line's content as one JSON object on stdout (the line stays on stderr).
    #[arg(long)]
    pub json: bool,
}

impl JsonArg {
    /// Print the final line `line` on stderr and, with `--json`, `value()` as one line of JSON on stdout.
    pub fn final_line(&self, line: &str, value: impl FnOnce() -> serde_json::Value) {
        eprintln!("{line}");
        if self.json {
            println!("{}", value());
        }
    }
}

/// A failed command: what went wrong and the exit code it maps to.
#[derive(Debug)]
pub struct Failure {
    /// The process exit code (see the module docs).
    pub code: u8,
    /// What went wrong, with its context.
    pub error: anyhow::Error,
}

impl Failure {
    /// Bad input (exit 2): a study, model or case file, or an argument; nothing written.
    pub fn input(error: impl Into<anyhow::Error>) -> Self {
        Failure { code: EXIT_INVALID, error: error.into() }
    }

    /// A file could not be read or written, or an internal error (exit 1).
    pub fn io(error: impl Into<anyhow::Error>) -> Self {
        Failure { code: EXIT_INTERNAL, error: error.into() }
    }
}

impl From<StudyError> for Failure {
    fn from(e: StudyError) -> Self {
        Failure { code: e.exit_code(), error: e.into() }
    }
}

/// Run a parsed command line. The study commands map their own errors to exit codes;
/// an error that escapes them is internal.
pub fn run(cli: Cli) -> Result<ExitCode, Failure> {
    match cli.command {
        Command::Simulate(a) => simulate::run(&a),
        Command::Run(a) => run::run(&a).map_err(Failure::io),
        Command::Validate(a) => validate::run(&a).map_err(Failure::io),
        Command::Summarize(a) => summarize::run(&a).map_err(Failure::io),
        Command::Sensitivity(a) => sensitivity::run(&a).map_err(Failure::io),
        Command::Report(a) => report::run(&a).map_err(Failure::io),
        Command::Dynamics(a) => dynamics::run(&a).map(|()| ExitCode::SUCCESS),
        Command::Studies(a) => studies::run(&a).map_err(Failure::io),
        Command::Tune(a) => tune::run(&a).map_err(Failure::io),
        Command::Paper(a) => paper::run(&a),
        Command::WorstCase(a) => worst_case::run(&a).map_err(Failure::io),
        Command::Synth(a) => synth::run(&a),
        Command::Serve(a) => serve::run_serve(&a),
        Command::Submit(a) => serve::run_submit(&a),
        Command::Jobs(a) => serve::run_jobs(&a),
        Command::Completions(a) => Ok(completions::run(&a)),
    }
}
