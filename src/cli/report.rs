//! `detumble report` (being written).

use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `report`.
#[derive(clap::Args, Debug, Clone)]
pub struct ReportArgs {
    /// Results folders (or tune folders).
    pub folders: Vec<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

/// Run the command.
pub fn run(_args: &ReportArgs) -> anyhow::Result<ExitCode> {
    Ok(ExitCode::SUCCESS)
}
