//! A tune job: the search over the training set, then the validation run, and what it
//! leaves in the output folder:
//! - `history.parquet`: every evaluation ([`super::history`]), rewritten atomically after
//!   each evaluated batch: the checkpoint a rerun of the same command replays;
//! - `best.toml`: the validation study with the tuned controller next to the starting
//!   one ([`TuneFile::best_study_text`]), a study file `detumble run` accepts unchanged;
//! - `validation/`: that study's results folder (the same code as `detumble run best.toml`)
//!   and `validation/summary/`;
//! - `tune.json`: start and best parameters, the objective on training and validation
//!   with 95 % CIs, the paired difference start − best on validation with its CI, the
//!   stopping reason and the evaluations used;
//!
//! The convergence plot is the command's (`crate::cli::tune`: figures are a layer above).
//!
//! A rerun of a finished tune replays its whole history (no evaluation), and finds its
//! validation folder complete (no run).

use std::path::Path;

use super::TuneError;
use super::evaluator::EngineEvaluator;
use super::file::{TuneFile, tuned_name};
use super::history::{HistoryLayout, read_history, write_history};
use super::objective::{Estimate, Evaluation, RunValues};
use super::search::{HistoryRow, TuneOutcome, Tuner};
use crate::atomic_write;
use crate::study::evaluate::thread_pool;
use crate::study::runner::{RunOptions, run_study};
use crate::study::spec::Study;
use crate::study::summary::{RunTable, summarize};
use crate::study::{Executor, StudyError};

/// What a finished tune found.
#[derive(Debug, Clone)]
pub struct TuneReport {
    /// The search.
    pub outcome: TuneOutcome,
    /// Evaluations replayed from an earlier run's history.
    pub replayed: usize,
    /// The validation comparison (None: no candidate was feasible).
    pub validation: Option<Comparison>,
}

/// Start and best on the validation set.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// J of the start.
    pub start: Estimate,
    /// J of the best.
    pub best: Estimate,
    /// J(start) − J(best), paired.
    pub difference: Estimate,
    /// The start's evaluation on the validation set: its constraint values and failures.
    pub start_check: Evaluation,
    /// The best's evaluation on the validation set: does it keep the constraints there?
    pub best_check: Evaluation,
}

/// Run the tune of `file` into `out` on `threads` workers; `progress` is called with the
/// history after every evaluated batch.
pub fn run_tune(
    file: &TuneFile,
    exec: &dyn Executor,
    out: &Path,
    threads: Option<usize>,
    progress: &mut dyn FnMut(&[HistoryRow]),
) -> Result<TuneReport, TuneError> {
    let pool = thread_pool(threads)?;
    let (outcome, replayed) = search(file, exec, out, &pool, progress)?;
    let Some(best) = outcome.best_row() else {
        write_json(out, &summary_json(file, &outcome, None, None))?;
        return Ok(TuneReport { outcome, replayed, validation: None });
    };
    let evaluator = EngineEvaluator::new(&file.training, exec, &file.spec, file.controller, &pool);
    let training = training_estimates(file, &evaluator, &best.parameters)?;
    let text = file.best_study_text(&best.parameters)?;
    write_file(&out.join("best.toml"), text.as_bytes())?;
    let validation = validate(file, exec, &text, &out.join("validation"), threads)?;
    write_json(out, &summary_json(file, &outcome, Some(training), Some(&validation)))?;
    Ok(TuneReport { outcome, replayed, validation: Some(validation) })
}

/// The search of a tune (no validation) into `out`'s `history.parquet`, resumed from it
/// when there: the outcome and the evaluations replayed.
pub fn search(
    file: &TuneFile,
    exec: &dyn Executor,
    out: &Path,
    pool: &rayon::ThreadPool,
    progress: &mut dyn FnMut(&[HistoryRow]),
) -> Result<(TuneOutcome, usize), TuneError> {
    std::fs::create_dir_all(out).map_err(|e| StudyError::io(out, e))?;
    let problem = format!("tune of {} on study {}", file.controller_name(), file.training.hash);
    let layout = HistoryLayout::of_problem(&file.spec, problem);
    let history = out.join("history.parquet");
    let recorded = if history.exists() { read_history(&history, &layout)? } else { Vec::new() };
    let replayed = recorded.len();
    let evaluator = EngineEvaluator::new(&file.training, exec, &file.spec, file.controller, pool);
    let outcome = Tuner::new(&file.spec, &evaluator).run(&file.start, recorded, &mut |rows| {
        write_history(&history, &layout, rows)?;
        progress(rows);
        Ok(())
    })?;
    write_history(&history, &layout, &outcome.history)?;
    Ok((outcome, replayed))
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), TuneError> {
    atomic_write::write_file(path, bytes).map_err(|e| TuneError::Study(StudyError::io(path, e)))
}

fn write_json(out: &Path, json: &serde_json::Value) -> Result<(), TuneError> {
    let text = serde_json::to_string_pretty(json).expect("JSON values serialise") + "\n";
    write_file(&out.join("tune.json"), text.as_bytes())
}

/// The bootstrap seed of the CIs: the search's.
fn ci_seed(file: &TuneFile) -> u64 {
    file.spec.search.seed
}

/// J on the training set, with its CI, of the start and of `best`.
fn training_estimates(
    file: &TuneFile,
    evaluator: &EngineEvaluator,
    best: &[f64],
) -> Result<(Estimate, Estimate), TuneError> {
    let estimate = |x: &[f64]| -> Result<Estimate, TuneError> {
        let runs = evaluator.runs(x)?.map_err(|r| TuneError::Solver(format!("candidate {x:?}: {r}")))?;
        estimate(file, &runs)
    };
    Ok((estimate(&file.start)?, estimate(best)?))
}

fn estimate(file: &TuneFile, runs: &RunValues) -> Result<Estimate, TuneError> {
    file.spec.objective.estimate(runs, ci_seed(file)).map_err(TuneError::Solver)
}

/// Run `best.toml` into `folder` (resumed if there), summarize it, and compare the
/// starting and the tuned controller on it.
fn validate(
    file: &TuneFile,
    exec: &dyn Executor,
    text: &str,
    folder: &Path,
    threads: Option<usize>,
) -> Result<Comparison, TuneError> {
    let study = Study::load(text, exec)?;
    run_study(&study, exec, folder, &RunOptions { threads, ..RunOptions::default() })?;
    let summary = summarize(folder, &folder.join("summary"))?;
    let name = file.controller_name();
    let (start, best) = (table_values(&summary.table, name)?, table_values(&summary.table, &tuned_name(name))?);
    let objective = &file.spec.objective;
    Ok(Comparison {
        start: estimate(file, &start)?,
        best: estimate(file, &best)?,
        difference: objective.paired_difference(&start, &best, ci_seed(file)).map_err(TuneError::Solver)?,
        start_check: objective.evaluate(&start, 0.0),
        best_check: objective.evaluate(&best, 0.0),
    })
}

/// The runs of a controller of a results folder's table, in scenario order.
fn table_values(table: &RunTable, controller: &str) -> Result<RunValues, TuneError> {
    let c = table
        .controllers
        .iter()
        .position(|n| n == controller)
        .ok_or_else(|| TuneError::Solver(format!("the validation folder has no controller {controller}")))?;
    let rows: Vec<usize> = (0..table.len()).filter(|&i| table.controller[i] == c).collect();
    let metrics = table
        .metrics
        .iter()
        .zip(&table.metric_values)
        .map(|(m, v)| (m.clone(), rows.iter().map(|&i| v[i]).collect()))
        .collect();
    Ok(RunValues { ok: rows.iter().map(|&i| table.ok[i]).collect(), metrics })
}

fn estimate_json(e: &Estimate) -> serde_json::Value {
    serde_json::json!({ "value": e.value, "ci95": [e.ci95.low, e.ci95.high] })
}

fn parameters_json(file: &TuneFile, x: &[f64]) -> serde_json::Value {
    let names = file.spec.space.coordinate_names();
    serde_json::Value::Object(names.into_iter().zip(x).map(|(n, v)| (n, serde_json::json!(v))).collect())
}

/// `tune.json`.
fn summary_json(
    file: &TuneFile,
    outcome: &TuneOutcome,
    training: Option<(Estimate, Estimate)>,
    validation: Option<&Comparison>,
) -> serde_json::Value {
    let best = outcome.best_row();
    let bounds: Vec<serde_json::Value> = file
        .spec
        .space
        .parameters()
        .iter()
        .map(|p| serde_json::json!({ "path": p.path, "lower": p.lower, "upper": p.upper }))
        .collect();
    serde_json::json!({
        "controller": file.controller_name(),
        "tuned_controller": tuned_name(file.controller_name()),
        "parameters": bounds,
        "start": parameters_json(file, &file.start),
        "best": best.map(|b| parameters_json(file, &b.parameters)),
        "best_index": best.map(|b| b.index),
        "at_bound": best.map(|b| at_bounds(file, &b.parameters)),
        "training": training.map(|(s, b)| serde_json::json!({
            "runs": best.map(|b| b.evaluation.runs),
            "start": estimate_json(&s),
            "best": estimate_json(&b),
        })),
        "validation": validation.map(|v| serde_json::json!({
            "seed": file.validation.seed,
            "start": estimate_json(&v.start),
            "best": estimate_json(&v.best),
            "start_minus_best": estimate_json(&v.difference),
            "failed_runs": { "start": v.start_check.failed_runs, "best": v.best_check.failed_runs },
            "constraints": constraints_json(file, v),
            "best_feasible": file.spec.objective.feasible(&v.best_check),
        })),
        "stop": outcome.stop.to_string(),
        "evaluations": outcome.history.len(),
        "budget": file.spec.search.budget,
    })
}

/// Each constraint's statistic on the validation set, for the start and the best.
fn constraints_json(file: &TuneFile, v: &Comparison) -> serde_json::Value {
    let constraints = file.spec.objective.constraints();
    let value = |e: &Evaluation, i: usize| e.constraints.get(i).copied();
    serde_json::Value::Array(
        constraints
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let best = value(&v.best_check, i);
                serde_json::json!({
                    "metric": c.metric,
                    "statistic": c.statistic.label(),
                    "upper": c.upper,
                    "start": value(&v.start_check, i),
                    "best": best,
                    "met_by_best": best.is_some_and(|b| b <= c.upper),
                })
            })
            .collect(),
    )
}

/// How close to a face a coordinate counts as at the bound: a fraction of its box (in
/// unit coordinates, so of the log range on a log scale).
const AT_BOUND: f64 = 1e-3;

/// Per coordinate: "lower", "upper" or null (within [`AT_BOUND`] of the box).
fn at_bounds(file: &TuneFile, x: &[f64]) -> serde_json::Value {
    let u = file.spec.space.unit(x).unwrap_or_default();
    let names = file.spec.space.coordinate_names();
    serde_json::Value::Object(
        names
            .into_iter()
            .zip(u)
            .map(|(n, u)| {
                let at = if u <= AT_BOUND {
                    Some("lower")
                } else if u >= 1.0 - AT_BOUND {
                    Some("upper")
                } else {
                    None
                };
                (n, serde_json::json!(at))
            })
            .collect(),
    )
}
