//! The [`CandidateEvaluator`] of a tune over the study engine: a candidate is the training
//! study with the tuned controller's parameters set ([`Study::with_overrides`]), and its
//! runs are that controller's runs of the study (every candidate meets the same draws:
//! the runs' seeds are their scenarios'), executed in memory by [`evaluate`] on all
//! workers of the pool; a batch of candidates (a swarm's population) in one call.
//!
//! A candidate whose document the executor refuses (a value out of its range, γ not
//! above its bound, …) or whose runs end `infeasible` is [`Evaluation::infeasible`] with
//! the reason; it is not an error of the tune.

use std::time::Instant;

use super::TuneError;
use super::objective::{Evaluation, Objective, RunValues};
use super::search::CandidateEvaluator;
use super::space::{ParameterSpace, Setting};
use super::spec::TuneSpec;
use crate::study::evaluate::{Job, evaluate_jobs};
use crate::study::spec::Study;
use crate::study::store::RunRow;
use crate::study::{Executor, RunStatus, StudyError};

/// The TOML value a setting puts at its path, `base` being the value the study file holds
/// there (scaled by a [`Setting::Multiple`]).
pub fn setting_value(base: &toml::Value, setting: &Setting) -> toml::Value {
    match setting {
        Setting::Value(v) => toml::Value::Float(*v),
        Setting::Diagonal(d) => toml::Value::Array(d.iter().map(|&v| toml::Value::Float(v)).collect()),
        Setting::Multiple(s) => scaled(base, *s),
    }
}

/// Every number of `v` (a number, a list, a list of rows) times `s`.
fn scaled(v: &toml::Value, s: f64) -> toml::Value {
    match v {
        toml::Value::Float(x) => toml::Value::Float(s * x),
        toml::Value::Integer(x) => toml::Value::Float(s * *x as f64),
        toml::Value::Array(a) => toml::Value::Array(a.iter().map(|x| scaled(x, s)).collect()),
        other => other.clone(),
    }
}

/// The value at a dotted path of a document, if any.
pub fn value_at<'a>(doc: &'a toml::Table, path: &str) -> Option<&'a toml::Value> {
    let (head, rest) = path.split_once('.').unwrap_or((path, ""));
    let v = doc.get(head)?;
    if rest.is_empty() { Some(v) } else { value_at(v.as_table()?, rest) }
}

/// The (path, value) overrides of the candidate at physical coordinates `x`, the paths
/// re-rooted from `controllers.<from>.` to `controllers.<to>.`.
pub fn overrides(
    space: &ParameterSpace,
    base: &toml::Table,
    x: &[f64],
    from: &str,
    to: &str,
) -> Vec<(String, toml::Value)> {
    let (old, new) = (format!("controllers.{from}."), format!("controllers.{to}."));
    space
        .assignments(x)
        .into_iter()
        .map(|a| {
            let original = value_at(base, a.path).expect("a tuned path holds a value (checked by the tune file)");
            (a.path.replacen(&old, &new, 1), setting_value(original, &a.setting))
        })
        .collect()
}

/// The runs of controller `controller` among `rows` (in run order) as the objective
/// takes them.
pub fn run_values(study: &Study, rows: &[RunRow], controller: usize) -> RunValues {
    let mine: Vec<&RunRow> = rows.iter().filter(|r| r.controller == controller).collect();
    let metrics = study
        .metric_names
        .iter()
        .enumerate()
        .map(|(m, name)| (name.clone(), mine.iter().map(|r| r.metrics[m]).collect()))
        .collect();
    RunValues { ok: mine.iter().map(|r| r.status == RunStatus::Ok).collect(), metrics }
}

/// A tune's candidates evaluated on the training study.
pub struct EngineEvaluator<'a> {
    study: &'a Study,
    exec: &'a dyn Executor,
    spec: &'a TuneSpec,
    controller: usize,
    run_ids: Vec<u64>,
    pool: &'a rayon::ThreadPool,
}

impl<'a> EngineEvaluator<'a> {
    /// Candidates of `spec` for controller number `controller` of `study`, run on `pool`.
    pub fn new(
        study: &'a Study,
        exec: &'a dyn Executor,
        spec: &'a TuneSpec,
        controller: usize,
        pool: &'a rayon::ThreadPool,
    ) -> Self {
        let run_ids = (0..study.n_runs()).filter(|&id| study.run_info(id).controller == controller).collect();
        EngineEvaluator { study, exec, spec, controller, run_ids, pool }
    }

    /// The training runs of the candidate `x`, or why it cannot be built.
    pub fn runs(&self, x: &[f64]) -> Result<Result<RunValues, String>, StudyError> {
        Ok(self.runs_of(&[x.to_vec()])?.pop().expect("one candidate"))
    }

    /// The training runs of each candidate, or why it cannot be built.
    fn runs_of(&self, xs: &[Vec<f64>]) -> Result<Vec<Result<RunValues, String>>, StudyError> {
        let built: Vec<Result<Study, String>> = xs.iter().map(|x| self.candidate(x)).collect();
        batch_runs(self.exec, self.pool, &built, &self.run_ids, self.controller)
    }

    /// The training study with the candidate `x` set, or why the executor refuses it.
    fn candidate(&self, x: &[f64]) -> Result<Study, String> {
        let name = &self.study.controllers[self.controller];
        let set = overrides(&self.spec.space, &self.study.base, x, name, name);
        let set: Vec<(&str, toml::Value)> = set.iter().map(|(p, v)| (p.as_str(), v.clone())).collect();
        let candidate = self.study.with_overrides(&set).map_err(|e| e.to_string())?;
        for p in 0..candidate.design.n_points() as u64 {
            self.exec.validate(&candidate.resolved_doc(p)).map_err(|e| e.to_string())?;
        }
        Ok(candidate)
    }
}

impl CandidateEvaluator for EngineEvaluator<'_> {
    /// All candidates' runs at once on all workers; each evaluation's wall time is the
    /// batch's shared out evenly.
    fn evaluate(&self, candidates: &[Vec<f64>]) -> Result<Vec<Evaluation>, TuneError> {
        let t0 = Instant::now();
        let runs = self.runs_of(candidates)?;
        Ok(scores(&self.spec.objective, runs, self.run_ids.len() as u64, t0))
    }
}

/// The runs `run_ids` of controller `controller` of each built candidate study, all in one
/// parallel call ([`evaluate_jobs`]); a candidate that could not be built keeps its reason,
/// one with an `infeasible` run takes that run's.
pub fn batch_runs(
    exec: &dyn Executor,
    pool: &rayon::ThreadPool,
    built: &[Result<Study, String>],
    run_ids: &[u64],
    controller: usize,
) -> Result<Vec<Result<RunValues, String>>, StudyError> {
    let jobs: Vec<Job> = built.iter().flatten().map(|study| Job { study, run_ids }).collect();
    let mut rows = evaluate_jobs(exec, &jobs, pool)?.into_iter();
    Ok(built
        .iter()
        .map(|b| {
            let (study, rows) = (b.as_ref().map_err(Clone::clone)?, rows.next().expect("a job per built candidate"));
            match rows.iter().find(|r| r.status == RunStatus::Infeasible) {
                Some(r) => Err(r.fail_reason.clone().unwrap_or_else(|| "infeasible".into())),
                None => Ok(run_values(study, &rows, controller)),
            }
        })
        .collect())
}

/// The evaluation of each candidate's runs (of `n_runs` each) by `objective`, the wall time
/// since `t0` shared out evenly.
pub fn scores(
    objective: &Objective,
    runs: Vec<Result<RunValues, String>>,
    n_runs: u64,
    t0: Instant,
) -> Vec<Evaluation> {
    let wall_s = t0.elapsed().as_secs_f64() / runs.len().max(1) as f64;
    runs.into_iter()
        .map(|r| match r {
            Ok(values) => objective.evaluate(&values, wall_s),
            Err(reason) => Evaluation::infeasible(reason, n_runs, wall_s),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value(text: &str) -> toml::Value {
        text.parse::<toml::Table>().unwrap()["v"].clone()
    }

    #[test]
    fn a_multiple_scales_every_entry_and_a_diagonal_is_written_as_a_list() {
        let rows = value("v = [[1.0, 2], [3.0, 4.0]]");
        assert_eq!(setting_value(&rows, &Setting::Multiple(2.0)), value("v = [[2.0, 4.0], [6.0, 8.0]]"));
        assert_eq!(setting_value(&value("v = 900"), &Setting::Multiple(0.5)), value("v = 450.0"));
        assert_eq!(setting_value(&rows, &Setting::Diagonal(vec![5.0, 6.0])), value("v = [5.0, 6.0]"));
        assert_eq!(setting_value(&rows, &Setting::Value(1.5)), value("v = 1.5"));
    }

    #[test]
    fn overrides_are_re_rooted_to_the_tuned_copy() {
        use crate::tune::space::{Form, Parameter, Scale};
        let base: toml::Table = "[controllers.h]\nr = [[1.0, 0.0], [0.0, 2.0]]\ngamma = 1.9\n".parse().unwrap();
        let p = |path: &str, form| Parameter { path: path.into(), form, scale: Scale::Log, lower: 0.1, upper: 10.0 };
        let space =
            ParameterSpace::new(vec![p("controllers.h.r", Form::Multiple), p("controllers.h.gamma", Form::Value)])
                .unwrap();
        let set = overrides(&space, &base, &[3.0, 2.5], "h", "h_tuned");
        assert_eq!(
            set,
            vec![
                ("controllers.h_tuned.r".to_string(), value("v = [[3.0, 0.0], [0.0, 6.0]]")),
                ("controllers.h_tuned.gamma".to_string(), value("v = 2.5")),
            ]
        );
    }
}
