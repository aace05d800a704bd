//! `detumble summarize <results> [--out <dir>] [--no-plots]`: statistics per
//! controller and design point, paired differences, plots, read from the Parquet
//! files of a results folder. Writes `<out>/summary.parquet`,
//! `<out>/paired_differences.parquet`, `<out>/summary.md` and `<out>/plots/*.{png,svg}`
//! (default `<results>/summary/`). Exit 0, or 1/4 on error.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::study::{EXIT_OK, StudyError, summary};

/// Arguments of `summarize`.
#[derive(clap::Args, Debug, Clone)]
pub struct SummarizeArgs {
    /// Results folder written by `detumble run`.
    pub results: PathBuf,
    /// Output folder (default: `<results>/summary`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Skip the plots.
    #[arg(long)]
    pub no_plots: bool,
}

/// Run the command; errors are printed here and mapped to exit codes.
pub fn run(args: &SummarizeArgs) -> anyhow::Result<ExitCode> {
    let out = args.out.clone().unwrap_or_else(|| args.results.join("summary"));
    let r = (|| -> Result<(), StudyError> {
        let s = summary::summarize(&args.results, &out)?;
        if !args.no_plots {
            crate::report::summary_plots::plot_all(&args.results, &s, &out.join("plots"))?;
        }
        eprintln!("summary of {} rows → {}", s.n_rows, out.display());
        Ok(())
    })();
    Ok(super::exit_code(r.map(|()| EXIT_OK)))
}
