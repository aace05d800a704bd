//! `detumble report <folder>... --out <dir>`: the comparison report of one or several
//! results folders (`detumble run`) or tune folders (`detumble tune`), as
//! `<dir>/report.html` (self-contained: figures as inline SVG, no network access),
//! `<dir>/report.md` and the Markdown's figures `<dir>/figures/*.svg`, each written
//! atomically ([`crate::report::assemble`] holds what it reports).
//!
//! Every folder is read and checked before anything is written. A partial folder (a study
//! still running, or some shards run) is reported over the runs it holds, under a banner
//! (`220 of 320 runs`). Exit 0: written; 2: a bad `--headline`; 4: a folder refused (not a
//! results or tune folder, no run, damaged, duplicate or foreign chunks; nothing
//! written); 1: I/O error.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::atomic_write;
use crate::report::assemble::{Folder, assemble, read_folder};
use crate::report::document::{Block, to_html, to_markdown};
use crate::report::headline::Choice;
use crate::study::{EXIT_OK, StudyError};

/// Arguments of `report`.
#[derive(clap::Args, Debug, Clone)]
pub struct ReportArgs {
    /// Results folders (`detumble run`) or tune folders (`detumble tune`), one or more.
    #[arg(required = true)]
    pub folders: Vec<PathBuf>,
    /// Output folder: `report.html`, `report.md`, `figures/`.
    #[arg(long)]
    pub out: PathBuf,
    /// The statistics the headline compares for a metric, `METRIC=STAT,…` with STAT one of
    /// `mean`, `max`, `p1` … `p99` (e.g. `--headline recovery_time_s=mean,p95,max`);
    /// repeatable. Without it: every headline metric with `mean,p95,max`.
    #[arg(long, value_name = "METRIC=STAT,…")]
    pub headline: Vec<String>,
}

fn write(path: PathBuf, bytes: &[u8]) -> Result<(), StudyError> {
    atomic_write::write_file(&path, bytes).map_err(|e| StudyError::Io { path, source: e })
}

/// Run the command; errors are printed here and mapped to exit codes.
pub fn run(args: &ReportArgs) -> anyhow::Result<ExitCode> {
    let r = (|| -> Result<u8, StudyError> {
        let choice = Choice::parse(&args.headline)?;
        let folders: Vec<Folder> = args.folders.iter().map(|f| read_folder(f)).collect::<Result<_, _>>()?;
        let blocks = assemble(&folders, &choice)?;
        let title = format!(
            "detumble report: {}",
            args.folders.iter().map(|f| f.display().to_string()).collect::<Vec<_>>().join(", ")
        );
        let figures = args.out.join("figures");
        std::fs::create_dir_all(&figures).map_err(|e| StudyError::Io { path: figures.clone(), source: e })?;
        for b in &blocks {
            if let Block::Figure(f) = b {
                write(figures.join(format!("{}.svg", f.name)), f.svg.as_bytes())?;
            }
        }
        write(args.out.join("report.md"), format!("# {title}\n\n{}", to_markdown(&blocks)).as_bytes())?;
        write(args.out.join("report.html"), to_html(&title, &blocks).as_bytes())?;
        let n = blocks.iter().filter(|b| matches!(b, Block::Figure(_))).count();
        let partial = blocks.iter().filter(|b| matches!(b, Block::Banner(_))).count();
        let partial = if partial > 0 { format!(" ({partial} partial)") } else { String::new() };
        eprintln!(
            "report of {} folder(s){partial}, {n} figures → {}",
            folders.len(),
            args.out.join("report.html").display()
        );
        Ok(EXIT_OK)
    })();
    Ok(super::exit_code(r))
}
