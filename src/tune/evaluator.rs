//! The [`CandidateEvaluator`] of a tune over the study engine: a candidate is the training
//! study with the tuned controller's parameters set ([`Study::with_overrides`]), and its
//! runs are that controller's runs of the study (every candidate meets the same draws:
//! the runs' seeds are their scenarios'), executed in memory by [`evaluate`] on all
//! workers of the pool; a batch of candidates (a swarm's population) in one call. A robust
//! tune adds its worst-case scenarios as further run sets ([`EngineEvaluator::with_scenarios`]).
//!
//! A candidate whose document the executor refuses (a value out of its range, γ not
//! above its bound, …) or whose runs end `infeasible` is [`Evaluation::infeasible`] with
//! the reason; it is not an error of the tune.

use std::time::Instant;

use super::TuneError;
use super::analysis::{Analysis, with_norm};
use super::objective::{Evaluation, Objective, RunValues};
use super::search::CandidateEvaluator;
use super::space::{ParameterSpace, Setting};
use super::spec::TuneSpec;
use crate::study::evaluate::{Job, evaluate_jobs};
use crate::study::spec::{Study, value_at};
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

/// A tune's candidates evaluated on the training study and, in a robust tune, on each
/// worst-case scenario found so far (one study each): J is then the largest of the sets'
/// ([`Objective::evaluate_sets`]).
pub struct EngineEvaluator<'a> {
    sets: Vec<RunSet<'a>>,
    exec: &'a dyn Executor,
    spec: &'a TuneSpec,
    controller: usize,
    pool: &'a rayon::ThreadPool,
    analysis: Option<&'a Analysis>,
}

/// A study and the runs of the tuned controller in it.
struct RunSet<'a> {
    study: &'a Study,
    run_ids: Vec<u64>,
}

impl<'a> RunSet<'a> {
    fn new(study: &'a Study, controller: usize) -> Self {
        let run_ids = (0..study.n_runs()).filter(|&id| study.run_info(id).controller == controller).collect();
        RunSet { study, run_ids }
    }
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
        EngineEvaluator { sets: vec![RunSet::new(study, controller)], exec, spec, controller, pool, analysis: None }
    }

    /// The same, with the analysis metric of `analysis` (a tune file's `[tune.analysis]`).
    pub fn with_analysis(self, analysis: Option<&'a Analysis>) -> Self {
        EngineEvaluator { analysis, ..self }
    }

    /// The same, each candidate also run on every study of `scenarios` (of the same
    /// controllers: worst-case scenarios of the training study).
    pub fn with_scenarios(self, scenarios: &'a [Study]) -> Self {
        let mut sets = self.sets;
        sets.extend(scenarios.iter().map(|s| RunSet::new(s, self.controller)));
        EngineEvaluator { sets, ..self }
    }

    /// The runs of the candidate `x` on each set (the training set first), or why it
    /// cannot be built.
    pub fn runs(&self, x: &[f64]) -> Result<Result<Vec<RunValues>, String>, StudyError> {
        Ok(self.runs_of(&[x.to_vec()])?.pop().expect("one candidate"))
    }

    /// The runs of each candidate on each set, or why it cannot be built.
    fn runs_of(&self, xs: &[Vec<f64>]) -> Result<Vec<Result<Vec<RunValues>, String>>, StudyError> {
        let built: Vec<Result<Vec<Study>, String>> =
            xs.iter().map(|x| self.sets.iter().map(|set| self.candidate(set.study, x)).collect()).collect();
        // the analysis first: a candidate without a norm is not run
        let norms: Vec<Result<Option<f64>, String>> =
            self.pool.install(|| built.iter().map(|b| self.norm(b.as_ref()?)).collect());
        let built: Vec<Result<Vec<Study>, String>> =
            built.into_iter().zip(&norms).map(|(b, n)| n.clone().and(b)).collect();
        let run_ids: Vec<&[u64]> = self.sets.iter().map(|set| set.run_ids.as_slice()).collect();
        let runs = batch_runs(self.exec, self.pool, &built, &run_ids, self.controller)?;
        Ok(runs
            .into_iter()
            .zip(norms)
            .map(|(r, norm)| match norm {
                Ok(Some(norm)) => r.map(|sets| sets.into_iter().map(|set| with_norm(set, norm)).collect()),
                _ => r,
            })
            .collect())
    }

    /// The analysis metric of a built candidate (its training study first), if the tune
    /// has one, or why it has none.
    fn norm(&self, studies: &[Study]) -> Result<Option<f64>, String> {
        let name = &self.sets[0].study.controllers[self.controller];
        self.analysis.map(|a| a.norm(&studies[0], name)).transpose()
    }

    /// `study` with the candidate `x` set, or why the executor refuses it.
    fn candidate(&self, study: &Study, x: &[f64]) -> Result<Study, String> {
        let name = &study.controllers[self.controller];
        let set = overrides(&self.spec.space, &study.base, x, name, name);
        let set: Vec<(&str, toml::Value)> = set.iter().map(|(p, v)| (p.as_str(), v.clone())).collect();
        let candidate = study.with_overrides(&set).map_err(|e| e.to_string())?;
        for p in 0..candidate.design.n_points() as u64 {
            self.exec.validate(&candidate.resolved_doc(p)).map_err(|e| e.to_string())?;
        }
        Ok(candidate)
    }

    /// The number of runs of a candidate (over all sets).
    fn n_runs(&self) -> u64 {
        self.sets.iter().map(|set| set.run_ids.len() as u64).sum()
    }
}

impl CandidateEvaluator for EngineEvaluator<'_> {
    /// All candidates' runs at once on all workers; each evaluation's wall time is the
    /// batch's shared out evenly.
    fn evaluate(&self, candidates: &[Vec<f64>]) -> Result<Vec<Evaluation>, TuneError> {
        let t0 = Instant::now();
        let runs = self.runs_of(candidates)?;
        Ok(scores(&self.spec.objective, runs, self.n_runs(), t0))
    }
}

/// For each built candidate (one study per run set), the runs `run_ids[k]` of controller
/// `controller` of its k-th study, all in one parallel call ([`evaluate_jobs`]); a
/// candidate that could not be built keeps its reason, one with an `infeasible` run takes
/// that run's.
pub fn batch_runs(
    exec: &dyn Executor,
    pool: &rayon::ThreadPool,
    built: &[Result<Vec<Study>, String>],
    run_ids: &[&[u64]],
    controller: usize,
) -> Result<Vec<Result<Vec<RunValues>, String>>, StudyError> {
    let jobs: Vec<Job> = built
        .iter()
        .flatten()
        .flat_map(|studies| studies.iter().zip(run_ids).map(|(study, &ids)| Job { study, run_ids: ids }))
        .collect();
    let mut rows = evaluate_jobs(exec, &jobs, pool)?.into_iter();
    Ok(built
        .iter()
        .map(|b| {
            let studies = b.as_ref().map_err(Clone::clone)?;
            let sets: Vec<Vec<RunRow>> = rows.by_ref().take(studies.len()).collect();
            if let Some(r) = sets.iter().flatten().find(|r| r.status == RunStatus::Infeasible) {
                return Err(r.fail_reason.clone().unwrap_or_else(|| "infeasible".into()));
            }
            Ok(studies.iter().zip(&sets).map(|(study, rows)| run_values(study, rows, controller)).collect())
        })
        .collect())
}

/// The evaluation of each candidate's run sets (of `n_runs` runs in all) by `objective`,
/// the wall time since `t0` shared out evenly.
pub fn scores(
    objective: &Objective,
    runs: Vec<Result<Vec<RunValues>, String>>,
    n_runs: u64,
    t0: Instant,
) -> Vec<Evaluation> {
    let wall_s = t0.elapsed().as_secs_f64() / runs.len().max(1) as f64;
    runs.into_iter()
        .map(|r| match r {
            Ok(sets) => objective.evaluate_sets(&sets, wall_s),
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
