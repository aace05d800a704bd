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
//! A robust tune ([`super::robust`]) searches in rounds, each in `round-<r>/`; its best is
//! the last round's, `best.toml` also holds the plain tune's best (round 0's), `tune.json`
//! gets a `robust` section (the per-round table, and the plain and robust designs' worst
//! over every worst case found) and `rounds.parquet` the per-round table.
//!
//! A rerun of a finished tune replays its whole history (no evaluation), and finds its
//! validation folder complete (no run). A tune continued with a larger budget extends its
//! history; when its best changed, the old best's `validation/` is moved aside, the new
//! best validated into a new one, the old one removed ([`TuneReport::revalidated`]), and
//! `best.toml` and `tune.json` rewritten.
//!
//! The folder is locked for the whole tune (`tune.lock`, an OS lock released however the
//! process ends: [`try_lock_pid_file`]): a second tune into it is refused at once (exit 4).
//! What can refuse the folder is checked before anything of it is rewritten: its lock and
//! history, and a `validation/` that is not a results folder.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use super::TuneError;
use super::checkpoint::search_over;
use super::evaluator::EngineEvaluator;
use super::file::{TuneFile, plain_name, tuned_name};
use super::objective::{Estimate, Evaluation, RunValues};
use super::robust::{Progress, RobustOutcome, Round, run_rounds, worst_over};
use super::search::{HistoryRow, TuneOutcome};
use crate::atomic_write;
use crate::study::evaluate::thread_pool;
use crate::study::runner::{RunOptions, run_in_folder};
use crate::study::spec::Study;
use crate::study::store::{FORMAT, ResultsFolder, ResumeState, Shard, read_manifest, try_lock_pid_file};
use crate::study::summary::{RunTable, summarize, write_parquet};
use crate::study::{Executor, StudyError};

/// What a finished tune found.
#[derive(Debug, Clone)]
pub struct TuneReport {
    /// The search (of a robust tune: its last round).
    pub outcome: TuneOutcome,
    /// Evaluations replayed from an earlier run's history (over all rounds).
    pub replayed: usize,
    /// The validation comparison (None: no candidate was feasible).
    pub validation: Option<Comparison>,
    /// The rounds of a robust tune.
    pub robust: Option<RobustOutcome>,
    /// Whether `validation/` held the validation of another best (a tune continued with a
    /// larger budget whose best changed), replaced by this best's.
    pub revalidated: bool,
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
    /// A robust tune's plain best (round 0's) on the validation set: J and its runs.
    pub plain: Option<(Estimate, RunValues)>,
    /// The best's runs.
    pub best_runs: RunValues,
}

/// Run the tune of `file` into `out` on `threads` workers; `progress` is called with the
/// history after every evaluated batch, and after each round of a robust tune.
pub fn run_tune(
    file: &TuneFile,
    exec: &dyn Executor,
    out: &Path,
    threads: Option<usize>,
    progress: &mut dyn FnMut(Progress),
) -> Result<TuneReport, TuneError> {
    let _lock = lock_folder(out)?;
    let validation_dir = out.join("validation");
    check_validation_folder(&validation_dir)?;
    let pool = thread_pool(threads)?;
    let (outcome, replayed, robust) = match &file.robust {
        None => {
            let (outcome, replayed) =
                search(file, exec, out, &pool, &mut |rows| progress(Progress::Evaluations { round: 0, rows }))?;
            (outcome, replayed, None)
        }
        Some(spec) => {
            let rounds = run_rounds(file, spec, exec, out, &pool, progress)?;
            let replayed = rounds.rounds.iter().map(|r| r.replayed).sum();
            (rounds.last().clone(), replayed, Some(rounds))
        }
    };
    let Some(best) = outcome.best_row() else {
        write_json(out, &summary_json(file, &outcome, None, None, None))?;
        return Ok(TuneReport { outcome, replayed, validation: None, robust, revalidated: false });
    };
    let evaluator = file.evaluator(exec, &pool);
    let training = training_estimates(file, &evaluator, &best.parameters)?;
    let plain = robust.as_ref().and_then(RobustOutcome::plain_best).map(|p| p.parameters.as_slice());
    let text = file.best_study_text(&best.parameters, plain)?;
    let study = Study::load(&text, exec)?;
    let stale = set_aside_stale_validation(out, &validation_dir, &study)?;
    let (folder, state) = ResultsFolder::open(&validation_dir, &study, Shard::ALL)?;
    write_file(&out.join("best.toml"), text.as_bytes())?;
    let validation = validate(file, exec, &study, (folder, state), threads, &best.parameters, plain)?;
    if let Some(stale) = &stale {
        std::fs::remove_dir_all(stale).map_err(|e| StudyError::io(stale, e))?;
    }
    let robust_json = match &robust {
        Some(r) => Some(robust_json(file, exec, &pool, r, &best.parameters, &validation, out)?),
        None => None,
    };
    write_json(out, &summary_json(file, &outcome, Some(training), Some(&validation), robust_json))?;
    Ok(TuneReport { outcome, replayed, validation: Some(validation), robust, revalidated: stale.is_some() })
}

/// The lock of a tune's folder `out`, held for the whole tune (see the module docs).
pub const LOCK_FILE: &str = "tune.lock";

/// Create `out` and take its lock, refusing (exit 4) while another process holds it.
fn lock_folder(out: &Path) -> Result<File, TuneError> {
    std::fs::create_dir_all(out).map_err(|e| StudyError::io(out, e))?;
    let refuse = |pid: Option<String>| StudyError::Folder {
        path: out.to_path_buf(),
        reason: format!(
            "another `detumble tune` is writing it (PID {}); wait for it to end or stop it, then run again",
            pid.as_deref().unwrap_or("unknown")
        ),
    };
    Ok(try_lock_pid_file(&out.join(LOCK_FILE))?.map_err(refuse)?)
}

/// Refuse (exit 4), before the tune writes anything, a `validation/` folder that `detumble
/// run` would refuse: one neither absent, empty, nor a results folder.
fn check_validation_folder(dir: &Path) -> Result<(), TuneError> {
    let empty = match std::fs::read_dir(dir) {
        Ok(mut entries) => entries.next().is_none(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => true,
        Err(e) => return Err(StudyError::io(dir, e).into()),
    };
    if empty || read_manifest(dir).ok().is_some_and(|m| m["format"] == FORMAT) {
        return Ok(());
    }
    Err(StudyError::Folder {
        path: dir.to_path_buf(),
        reason: "not a detumble results folder (no detumble manifest.json) and not empty: the tune's validation \
                 folder cannot be written; move it away"
            .into(),
    }
    .into())
}

/// Move `dir`, the validation folder of another best (an earlier run of this tune, whose
/// best has changed since), to `out/.validation-old-best` (a leftover of a killed tune
/// removed first): its path, or None when `dir` holds no other study's results.
fn set_aside_stale_validation(out: &Path, dir: &Path, study: &Study) -> Result<Option<std::path::PathBuf>, TuneError> {
    if !dir.join("manifest.json").exists() || read_manifest(dir)?["study_hash"] == study.hash.as_str() {
        return Ok(None);
    }
    let stale = out.join(".validation-old-best");
    if stale.exists() {
        std::fs::remove_dir_all(&stale).map_err(|e| StudyError::io(&stale, e))?;
    }
    std::fs::rename(dir, &stale).map_err(|e| StudyError::io(dir, e))?;
    Ok(Some(stale))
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
    let problem = format!("tune of {} on study {}", file.controller_name(), file.training.hash);
    let evaluator = file.evaluator(exec, pool);
    search_over(&file.spec, &evaluator, problem, out, &file.start, progress)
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
        estimate(file, &runs[0])
    };
    Ok((estimate(&file.start)?, estimate(best)?))
}

fn estimate(file: &TuneFile, runs: &RunValues) -> Result<Estimate, TuneError> {
    file.spec.objective.estimate(runs, ci_seed(file)).map_err(TuneError::Solver)
}

/// Run the study of `best.toml` into its opened results folder (resumed if there),
/// summarize it, and compare the starting and the tuned controller (at `best`) on it, and
/// a robust tune's `plain` best.
fn validate(
    file: &TuneFile,
    exec: &dyn Executor,
    study: &Study,
    (results, state): (ResultsFolder, ResumeState),
    threads: Option<usize>,
    best: &[f64],
    plain: Option<&[f64]>,
) -> Result<Comparison, TuneError> {
    let folder = results.root.clone();
    run_in_folder(study, exec, results, state, &RunOptions { threads, ..RunOptions::default() })?;
    let folder = folder.as_path();
    let summary = summarize(folder, &folder.join("summary"))?;
    let name = file.controller_name();
    let runs = |controller: &str, x: &[f64]| file.with_analysis(table_values(&summary.table, controller)?, x);
    let (start, best) = (runs(name, &file.start)?, runs(&tuned_name(name), best)?);
    let plain = match plain {
        Some(x) => {
            let runs = runs(&plain_name(name), x)?;
            Some((estimate(file, &runs)?, runs))
        }
        None => None,
    };
    let objective = &file.spec.objective;
    Ok(Comparison {
        start: estimate(file, &start)?,
        best: estimate(file, &best)?,
        difference: objective.paired_difference(&start, &best, ci_seed(file)).map_err(TuneError::Solver)?,
        start_check: objective.evaluate(&start, 0.0),
        best_check: objective.evaluate(&best, 0.0),
        plain,
        best_runs: best,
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
    robust: Option<serde_json::Value>,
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
        "robust": robust,
    })
}

/// The mean of `metric` over the ok runs (NaN: none ok).
fn ok_mean(runs: &RunValues, metric: &str) -> f64 {
    let v: Vec<f64> = runs.ok.iter().zip(&runs.metrics[metric]).filter(|(ok, _)| **ok).map(|(_, v)| *v).collect();
    v.iter().sum::<f64>() / v.len() as f64
}

/// A number for JSON: null when not finite.
fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The `robust` section of `tune.json`, and `rounds.parquet`: the per-round table; the
/// plain (round 0's) and the robust (last round's) bests' worst over every worst case
/// found, and their objective and `metric` mean on the validation set.
fn robust_json(
    file: &TuneFile,
    exec: &dyn Executor,
    pool: &rayon::ThreadPool,
    rounds: &RobustOutcome,
    best: &[f64],
    validation: &Comparison,
    out: &Path,
) -> Result<serde_json::Value, TuneError> {
    let spec = file.robust.as_ref().expect("a robust tune");
    write_rounds(&out.join("rounds.parquet"), rounds)?;
    let table: Vec<serde_json::Value> = rounds.rounds.iter().map(|r| round_json(rounds, r)).collect();
    let plain = rounds.plain_best().expect("a robust tune with a best has a plain best");
    let worst = |x: &[f64]| worst_over(file, spec, exec, pool, &rounds.found, x);
    let (plain_worst, robust_worst) = (worst(&plain.parameters)?, worst(best)?);
    let (plain_j, plain_runs) = validation.plain.as_ref().expect("a robust tune's validation has the plain best");
    let (plain_mean, robust_mean) = (ok_mean(plain_runs, &spec.metric), ok_mean(&validation.best_runs, &spec.metric));
    let design = |w: &super::robust::SetWorst, j: &Estimate, mean: f64| {
        serde_json::json!({
            "worst_over_found": finite(w.value),
            "failed_runs_over_found": w.failed_runs,
            "validation_objective": estimate_json(j),
            "validation_mean": finite(mean),
        })
    };
    Ok(serde_json::json!({
        "metric": spec.metric,
        "tolerance": spec.tolerance,
        "rounds_max": spec.rounds,
        "worst_case_budget": spec.budget,
        "stop": rounds.stop,
        "rounds": table,
        "worst_cases_found": rounds.found.len(),
        "plain": design(&plain_worst, plain_j, plain_mean),
        "robust": design(&robust_worst, &validation.best, robust_mean),
        "validation_mean_ratio": finite(robust_mean / plain_mean),
    }))
}

/// One row of the per-round table.
fn round_json(rounds: &RobustOutcome, r: &Round) -> serde_json::Value {
    let best = r.tune.best_row();
    let scenario: serde_json::Map<String, serde_json::Value> =
        rounds.factors.iter().zip(&r.scenario).map(|(n, v)| (n.clone(), serde_json::json!(v))).collect();
    serde_json::json!({
        "round": r.round,
        "scenarios_in_set": r.scenarios,
        "tune_evaluations": r.tune.history.len(),
        "objective": best.map(|b| b.evaluation.objective),
        "set_worst": finite(r.set_worst),
        "worst_case": finite(r.found.unwrap_or(f64::NAN)),
        "worst_case_evaluations": r.worst_case.as_ref().map(|w| w.outcome.history.len()),
        "breaks": r.breaks,
        "gap": if r.gap == f64::INFINITY { serde_json::json!("inf") } else { serde_json::json!(finite(r.gap)) },
        "scenario": scenario,
        "added": r.added,
    })
}

/// `rounds.parquet`: one row per round (the columns of [`round_json`], the scenario's
/// factors by path).
fn write_rounds(path: &Path, rounds: &RobustOutcome) -> Result<(), TuneError> {
    use arrow_array::{ArrayRef, BooleanArray, Float64Array, RecordBatch, UInt32Array, UInt64Array};
    let rs = &rounds.rounds;
    let f64s = |f: &dyn Fn(&Round) -> f64| {
        Arc::new(Float64Array::from_iter(rs.iter().map(|r| Some(f(r)).filter(|v| !v.is_nan())))) as ArrayRef
    };
    let mut columns: Vec<(String, ArrayRef)> = vec![
        ("round".into(), Arc::new(UInt32Array::from_iter_values(rs.iter().map(|r| r.round)))),
        ("scenarios_in_set".into(), Arc::new(UInt64Array::from_iter_values(rs.iter().map(|r| r.scenarios as u64)))),
        (
            "tune_evaluations".into(),
            Arc::new(UInt64Array::from_iter_values(rs.iter().map(|r| r.tune.history.len() as u64))),
        ),
        ("objective".into(), f64s(&|r| r.tune.best_row().map_or(f64::NAN, |b| b.evaluation.objective))),
        ("set_worst".into(), f64s(&|r| r.set_worst)),
        ("worst_case".into(), f64s(&|r| r.found.unwrap_or(f64::NAN))),
        ("gap".into(), f64s(&|r| r.gap)),
        ("breaks".into(), Arc::new(BooleanArray::from_iter(rs.iter().map(|r| Some(r.breaks))))),
        ("added".into(), Arc::new(BooleanArray::from_iter(rs.iter().map(|r| Some(r.added))))),
    ];
    for (k, name) in rounds.factors.iter().enumerate() {
        columns.push((name.clone(), f64s(&|r| r.scenario.get(k).copied().unwrap_or(f64::NAN))));
    }
    let batch = RecordBatch::try_from_iter(columns).map_err(|e| TuneError::Solver(format!("rounds table: {e}")))?;
    Ok(write_parquet(path, &batch)?)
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
