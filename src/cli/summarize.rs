//! `detumble summarize <results> [--out <dir>]`: statistics per controller and design
//! point, paired differences, read from the Parquet files of a results folder. Writes
//! `<out>/summary.parquet`, `<out>/paired_differences.parquet` and `<out>/summary.md`
//! (default `<results>/summary/`); the figures are `detumble report`'s.
//!
//! The row set is checked first ([`crate::study::store::check_row_set`]). Exit 0: every
//! run of the study summarized; 3: the folder is incomplete (`n of N runs`, said on
//! stderr and in `summary.md`; the summaries are over the runs present); 4: refused, a
//! chunk is damaged, duplicated or of another study (`detumble run` on the folder sets it
//! aside and reruns its runs), or not a results folder; 1: I/O error.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::study::{EXIT_OK, EXIT_RUNS_FAILED, StudyError, summary};

/// Arguments of `summarize` (exit 0: complete; 3: incomplete folder, summarized over the
/// runs present; 4: damaged, duplicate or foreign chunks, refused).
#[derive(clap::Args, Debug, Clone)]
pub struct SummarizeArgs {
    /// Results folder written by `detumble run`.
    pub results: PathBuf,
    /// Output folder (default: `<results>/summary`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Run the command; errors are printed here and mapped to exit codes.
pub fn run(args: &SummarizeArgs) -> anyhow::Result<ExitCode> {
    let out = args.out.clone().unwrap_or_else(|| args.results.join("summary"));
    let r = (|| -> Result<u8, StudyError> {
        let s = summary::summarize(&args.results, &out)?;
        eprintln!("summary of {} of {} runs → {}", s.n_rows, s.table.n_runs, out.display());
        Ok(match s.table.incompleteness() {
            Some(what) => {
                eprintln!("warning: the results folder is {what}; `detumble run` on it runs the missing ones");
                EXIT_RUNS_FAILED
            }
            None => EXIT_OK,
        })
    })();
    Ok(super::exit_code(r))
}
