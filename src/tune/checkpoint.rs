//! A search resumed from its checkpoint: its history written to `dir/history.parquet`
//! after every evaluated batch, and replayed from it when a killed job is rerun (the
//! history must record the same problem: [`HistoryLayout::problem`]). The tune's searches
//! and the worst-case searches run through [`resumed`].

use std::path::Path;

use super::TuneError;
use super::evaluator::EngineEvaluator;
use super::history::{HistoryLayout, read_history, write_history};
use super::search::{Checkpoint, HistoryRow, TuneOutcome, Tuner};
use super::spec::TuneSpec;
use crate::study::StudyError;

/// Run `search` (given the recorded rows and the checkpoint) with its history in `dir`,
/// of layout `layout`: the outcome and the evaluations replayed.
pub fn resumed(
    dir: &Path,
    layout: &HistoryLayout,
    progress: &mut dyn FnMut(&[HistoryRow]),
    search: impl FnOnce(Vec<HistoryRow>, &mut Checkpoint<'_>) -> Result<TuneOutcome, TuneError>,
) -> Result<(TuneOutcome, usize), TuneError> {
    std::fs::create_dir_all(dir).map_err(|e| StudyError::io(dir, e))?;
    let history = dir.join("history.parquet");
    let recorded = if history.exists() { read_history(&history, layout)? } else { Vec::new() };
    let replayed = recorded.len();
    let outcome = search(recorded, &mut |rows| {
        write_history(&history, layout, rows)?;
        progress(rows);
        Ok(())
    })?;
    write_history(&history, layout, &outcome.history)?;
    Ok((outcome, replayed))
}

/// The tune of `spec` by `evaluator` from `start`, resumed in `dir` when its history
/// records the same `problem`.
pub fn search_over(
    spec: &TuneSpec,
    evaluator: &EngineEvaluator,
    problem: String,
    dir: &Path,
    start: &[f64],
    progress: &mut dyn FnMut(&[HistoryRow]),
) -> Result<(TuneOutcome, usize), TuneError> {
    let layout = HistoryLayout::of_problem(spec, problem);
    resumed(dir, &layout, progress, |recorded, checkpoint| Tuner::new(spec, evaluator).run(start, recorded, checkpoint))
}
