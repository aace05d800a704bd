//! `detumble sensitivity <results> [--metric M] [--out <dir>]`: first-order and total Sobol
//! indices with bootstrap 95 % CIs ([`crate::study::sensitivity`]), per sampled factor (and
//! the scenario seed), metric and controller, of a results folder of a Saltelli design, and
//! the second-order indices when the design has them. Writes `<out>/sensitivity.parquet`
//! and `<out>/sensitivity_s2.parquet` (default `<results>/summary/`), prints the
//! [`TOP`] largest indices as a table and the warnings (sample size, wide CIs) on stderr.
//!
//! Exit 0: every run of the study taken; 2: the study is not a Saltelli design, or no
//! metric M; 3: the folder is incomplete (the indices are over the rows whose runs are
//! all present); 4: refused (not a results folder, damaged, duplicate or foreign chunks);
//! 1: I/O error.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::number::num;
use crate::study::sensitivity::{SobolIndices, factor_name, sensitivity, write_sensitivity};
use crate::study::summary::RunTable;
use crate::study::{EXIT_OK, EXIT_RUNS_FAILED, StudyError};

/// Rows of the printed table.
pub const TOP: usize = 12;

/// Arguments of `sensitivity`.
#[derive(clap::Args, Debug, Clone)]
pub struct SensitivityArgs {
    /// Results folder of a Saltelli study (`design = "saltelli"`), written by `detumble run`.
    pub results: PathBuf,
    /// Only this metric (a metric column of `runs.parquet`).
    #[arg(long)]
    pub metric: Option<String>,
    /// Output folder (default: `<results>/summary`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The ranking key of an index: its larger finite estimate of S1 and ST.
fn size(x: &SobolIndices) -> f64 {
    [x.first_order.value, x.total.value].into_iter().filter(|v| v.is_finite()).fold(f64::NEG_INFINITY, f64::max)
}

/// Run the command; errors are printed here and mapped to exit codes.
pub fn run(args: &SensitivityArgs) -> anyhow::Result<ExitCode> {
    let out = args.out.clone().unwrap_or_else(|| args.results.join("summary"));
    let r = (|| -> Result<u8, StudyError> {
        let t = RunTable::read(&args.results)?;
        let metric = match &args.metric {
            None => None,
            Some(m) => Some(t.metrics.iter().position(|x| x == m).ok_or_else(|| StudyError::Arg {
                arg: "--metric".into(),
                reason: format!("no metric `{m}` in this study; its metrics: {}", t.metrics.join(", ")),
            })?),
        };
        let s = sensitivity(&t, metric)?;
        std::fs::create_dir_all(&out).map_err(|e| StudyError::Io { path: out.clone(), source: e })?;
        write_sensitivity(&out, &t, &s)?;
        let mut ranked: Vec<&SobolIndices> = s.indices.iter().collect();
        ranked.sort_by(|a, b| size(b).total_cmp(&size(a)));
        let interval = |i: crate::study::sensitivity::Interval| {
            if i.value.is_nan() {
                "—".to_string()
            } else {
                format!("{} [{}, {}]", num(i.value), num(i.ci95_low), num(i.ci95_high))
            }
        };
        println!("controller\tgrid_point\tmetric\tfactor\tn\tS1 [95 % CI]\tST [95 % CI]");
        for x in ranked.iter().take(TOP) {
            println!(
                "{}\t{}\t{}\t{}\t{}\t{}\t{}",
                t.controllers[x.controller],
                x.grid_point,
                t.metrics[x.metric],
                factor_name(&t, x.factor),
                x.n,
                interval(x.first_order),
                interval(x.total)
            );
        }
        let path = out.join("sensitivity.parquet");
        if ranked.len() > TOP {
            println!("… {} more rows in {}", ranked.len() - TOP, path.display());
        }
        for note in &s.notes {
            eprintln!("warning: {note}");
        }
        let wide = s.indices.iter().filter(|x| x.warnings.len() > s.notes.len()).count()
            + s.second_order.iter().filter(|x| x.warnings.len() > s.notes.len()).count();
        if wide > 0 {
            eprintln!(
                "warning: {wide} indices have a CI wider than 1, the range of an index (column `warning`): more \
                 samples needed"
            );
        }
        let s2 = if s.second_order.is_empty() { String::new() } else { " and sensitivity_s2.parquet".to_string() };
        eprintln!("Sobol indices of {} of {} runs → {}{s2}", t.len(), t.n_runs, path.display());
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
