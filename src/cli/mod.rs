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

use crate::Registry;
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

/// Most worker threads per CPU: more only adds threads that wait (and thousands hang).
const THREADS_PER_CPU: usize = 4;

/// The most threads (or `serve` workers) a command starts: [`THREADS_PER_CPU`] × the CPUs,
/// and the CPUs.
fn thread_cap() -> (usize, usize) {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    (THREADS_PER_CPU * cpus, cpus)
}

/// `--threads` of `run`, `tune` and `worst-case`: at least 1, capped at [`thread_cap`]
/// with a warning.
fn threads_arg(threads: Option<usize>) -> Result<Option<usize>, StudyError> {
    let Some(threads) = threads else { return Ok(None) };
    if threads == 0 {
        return Err(StudyError::Arg { arg: "--threads".into(), reason: "must be ≥ 1".into() });
    }
    let (cap, cpus) = thread_cap();
    if threads > cap {
        eprintln!("warning: --threads {threads} capped at {cap} ({THREADS_PER_CPU} × {cpus} CPUs)");
    }
    Ok(Some(threads.min(cap)))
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

/// The whole command line of a binary, with the designs of `registry` besides the built-in
/// ones: `fn main() -> ExitCode { detumble::cli::main_with(Registry::default().with_controller::<MyPd>("my_pd")) }`
/// (see docs/custom-controller.md). Parses the arguments, runs the command, prints an
/// error and maps it to the exit code.
///
/// # Panics
/// If a registry was installed already in this process.
pub fn main_with(registry: Registry) -> ExitCode {
    // .cargo/config.toml builds for x86-64-v3: say so rather than die of SIGILL
    #[cfg(all(target_arch = "x86_64", target_feature = "fma"))]
    if !(std::arch::is_x86_feature_detected!("fma") && std::arch::is_x86_feature_detected!("avx2")) {
        eprintln!(
            "error: this build targets x86-64-v3 (AVX2, FMA), which this CPU lacks; rebuild without \
             the rustflags in .cargo/config.toml (results are the same to the bit, only slower)"
        );
        return ExitCode::from(1);
    }
    registry.install().expect("one registry per process");
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(failure) => {
            eprintln!("error: {:#}", failure.error);
            ExitCode::from(failure.code)
        }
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
