//! `detumble sensitivity <results> [--out <dir>]`: first-order and total Sobol indices with
//! bootstrap 95 % CIs ([`crate::study::sensitivity`]), per sampled factor, metric and
//! controller, of a results folder of a Saltelli design. Writes `<out>/sensitivity.parquet`
//! (default `<results>/summary/`) and prints the indices as a table.
//!
//! Exit 0: every run of the study taken; 2: the study is not a Saltelli design; 3: the
//! folder is incomplete (the indices are over the rows whose runs are all present);
//! 4: refused (not a results folder, damaged, duplicate or foreign chunks); 1: I/O error.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::study::sensitivity::{sensitivity, write_sensitivity};
use crate::study::summary::RunTable;
use crate::study::{EXIT_OK, EXIT_RUNS_FAILED, StudyError};

/// Arguments of `sensitivity`.
#[derive(clap::Args, Debug, Clone)]
pub struct SensitivityArgs {
    /// Results folder of a Saltelli study (`design = "saltelli"`), written by `detumble run`.
    pub results: PathBuf,
    /// Output folder (default: `<results>/summary`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Run the command; errors are printed here and mapped to exit codes.
pub fn run(args: &SensitivityArgs) -> anyhow::Result<ExitCode> {
    let out = args.out.clone().unwrap_or_else(|| args.results.join("summary"));
    let r = (|| -> Result<u8, StudyError> {
        let t = RunTable::read(&args.results)?;
        let s = sensitivity(&t)?;
        std::fs::create_dir_all(&out).map_err(|e| StudyError::Io { path: out.clone(), source: e })?;
        let path = out.join("sensitivity.parquet");
        write_sensitivity(&path, &t, &s)?;
        println!("controller\tgrid_point\tfactor\tmetric\tn\ts1\ts1_ci95\tst\tst_ci95");
        for x in &s {
            let (f, tot) = (x.first_order, x.total);
            println!(
                "{}\t{}\t{}\t{}\t{}\t{:.4}\t[{:.4}, {:.4}]\t{:.4}\t[{:.4}, {:.4}]",
                t.controllers[x.controller],
                x.grid_point,
                t.factors[x.factor],
                t.metrics[x.metric],
                x.n,
                f.value,
                f.ci95_low,
                f.ci95_high,
                tot.value,
                tot.ci95_low,
                tot.ci95_high
            );
        }
        eprintln!("Sobol indices of {} of {} runs → {}", t.len(), t.n_runs, path.display());
        Ok(match t.incompleteness() {
            Some(what) => {
                eprintln!("warning: the results folder is {what}; `detumble run` on it runs the missing ones");
                EXIT_RUNS_FAILED
            }
            None => EXIT_OK,
        })
    })();
    Ok(super::exit_code(r))
}
