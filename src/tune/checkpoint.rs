//! A search resumed from its checkpoint: the tune of a tune file by an evaluator, its
//! history written to `history.parquet` after every evaluated batch and replayed from it
//! when a killed job is rerun (the history must record the same problem).

use std::path::Path;

use super::TuneError;
use super::evaluator::EngineEvaluator;
use super::file::TuneFile;
use super::history::{HistoryLayout, read_history, write_history};
use super::search::{HistoryRow, TuneOutcome, Tuner};
use crate::study::StudyError;

/// The search of `file`'s tune by `evaluator` from `start` into `dir`'s
/// `history.parquet`, resumed from it when it records the same `problem`.
pub fn search_over(
    file: &TuneFile,
    evaluator: &EngineEvaluator,
    problem: String,
    dir: &Path,
    start: &[f64],
    progress: &mut dyn FnMut(&[HistoryRow]),
) -> Result<(TuneOutcome, usize), TuneError> {
    std::fs::create_dir_all(dir).map_err(|e| StudyError::io(dir, e))?;
    let layout = HistoryLayout::of_problem(&file.spec, problem);
    let history = dir.join("history.parquet");
    let recorded = if history.exists() { read_history(&history, &layout)? } else { Vec::new() };
    let replayed = recorded.len();
    let outcome = Tuner::new(&file.spec, evaluator).run(start, recorded, &mut |rows| {
        write_history(&history, &layout, rows)?;
        progress(rows);
        Ok(())
    })?;
    write_history(&history, &layout, &outcome.history)?;
    Ok((outcome, replayed))
}
