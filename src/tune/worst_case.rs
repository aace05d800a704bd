//! Worst-case search: the scenario of a study's box where one controller does worst, found
//! by optimisation rather than sampling (falsification, as S-TaLiRo or Breach do it).
//!
//! A worst case is a tune whose candidates are scenarios: the coordinates are the study's
//! scenario factors (`plant.…`, `scenario.…`), each over its factor's range — `uniform` and
//! a grid's [min, max] on a linear scale, `log_uniform` on a log scale; a grid factor of one
//! value stays fixed. A candidate is the study file with every factor set to the
//! candidate's value and no `[[study.factors]]` ([`WorstCase::scenario_text`]): one design
//! point, its `replicates` kept, so every candidate meets the same noise seeds (common
//! random numbers); an integer key takes the value rounded. Its value is the maximum of the
//! metric over the controller's runs (the replicates); the solver's cost is minus that
//! ([`Objective`] with one term, weight −1, statistic `max`).
//!
//! The search ([`super::search::Tuner`]): particle swarm from the box's centre and
//! [`STARTS`] − 1 scrambled Sobol points, its population spending about
//! [`SWARM_SHARE`] of the budget, then a Nelder–Mead polish from the swarm's best with
//! what is left. It stops early at the first scenario that *breaks* the controller: a run
//! that does not end ok, a metric that is not finite, or, for a requirement
//! (`metric <= bound`), a value above the bound: the margin bound − value is negative.
//! The worst case of the search is the earliest breaking evaluation, else the one of least
//! cost. The command then evaluates an equal-budget Sobol sample of the box through the
//! same engine, and hands back the worse of the two ([`WorstCase::overall_worst`]): a
//! sample that happens to land worse than the search is never hidden.
//!
//! A candidate whose study the executor refuses (a scenario value outside what the plant
//! accepts) or whose controller cannot be built there is [`Evaluation::infeasible`]: not a
//! scenario, it costs 2·offset and is never the worst.

use std::path::Path;
use std::time::Instant;

use serde_json::json;

use super::TuneError;
use super::checkpoint::resumed;
use super::evaluator::{batch_runs, scores};
use super::history::HistoryLayout;
use super::objective::{Evaluation, Objective, Penalty, Statistic, Status, Term};
use super::search::{CandidateEvaluator, HistoryRow, TuneOutcome, Tuner};
use super::space::{Form, Parameter, ParameterSpace, Scale};
use super::spec::{Method, Polish, Search, TuneSpec};
use crate::atomic_write;
use crate::config_error::ConfigError;
use crate::study::design::{FactorKind, splitmix64};
use crate::study::evaluate::thread_pool;
use crate::study::spec::{Study, derived_name, set_path, toml_error};
use crate::study::{Executor, StudyError};

/// Swarm starts: the box's centre, then scrambled Sobol points.
pub const STARTS: usize = 2;
/// The share of the budget the swarm may spend (the polish gets the rest).
pub const SWARM_SHARE: f64 = 2.0 / 3.0;
/// Nelder–Mead polish: initial simplex edge, a fraction of the box.
pub const POLISH_STEP: f64 = 0.05;
/// Nelder–Mead polish: stop when the sd of the simplex's costs (metric units) is below this.
pub const POLISH_SD_TOLERANCE: f64 = 1e-12;

/// What the search maximises.
#[derive(Debug, Clone, PartialEq)]
pub enum Goal {
    /// The metric itself.
    Metric(String),
    /// The violation of `metric <= upper`: minimise the margin upper − metric, stop below 0.
    Requirement {
        /// Metric column.
        metric: String,
        /// Bound, in the metric's unit.
        upper: f64,
    },
}

impl Goal {
    /// A requirement `metric<=bound` (`--require`; spaces allowed).
    pub fn requirement(expr: &str) -> Result<Goal, StudyError> {
        let bad = |reason: String| StudyError::Arg { arg: "--require".into(), reason };
        let (metric, bound) = expr
            .split_once("<=")
            .ok_or_else(|| bad(format!("`{expr}` is not of the form metric<=bound (e.g. recovery_time_s<=10)")))?;
        let upper: f64 = bound.trim().parse().map_err(|_| bad(format!("bound `{}` is not a number", bound.trim())))?;
        if !upper.is_finite() {
            return Err(bad(format!("bound {upper} is not finite")));
        }
        Ok(Goal::Requirement { metric: metric.trim().to_string(), upper })
    }

    /// The metric the goal is about.
    pub fn metric(&self) -> &str {
        match self {
            Goal::Metric(m) | Goal::Requirement { metric: m, .. } => m,
        }
    }

    /// The command-line argument that names the metric.
    fn arg(&self) -> &'static str {
        match self {
            Goal::Metric(_) => "--metric",
            Goal::Requirement { .. } => "--require",
        }
    }

    /// The requirement's bound, if any.
    pub fn upper(&self) -> Option<f64> {
        match self {
            Goal::Metric(_) => None,
            Goal::Requirement { upper, .. } => Some(*upper),
        }
    }
}

/// A validated worst-case problem: the study, its box, the controller and the goal.
#[derive(Debug, Clone)]
pub struct WorstCase {
    /// The study whose factors span the box.
    pub study: Study,
    /// Index of the controller into `study.controllers`.
    pub controller: usize,
    /// What is maximised.
    pub goal: Goal,
    /// The box, the cost (−metric) and the search settings.
    pub spec: TuneSpec,
    /// Factor index of each coordinate.
    coordinates: Vec<usize>,
}

/// The box of a study's scenario factors: per coordinate its factor's index and
/// parameter; errors name `study.factors[i]`.
fn scenario_box(study: &Study) -> Result<(Vec<usize>, Vec<Parameter>), StudyError> {
    let mut coordinates = Vec::new();
    let mut parameters = Vec::new();
    for (i, f) in study.factors.iter().enumerate() {
        let key = format!("study.factors[{i}]");
        let refuse = |reason: String| StudyError::Config(ConfigError::new(&key, reason));
        if !(f.path.starts_with("plant.") || f.path.starts_with("scenario.")) {
            return Err(refuse(format!(
                "`{}` is not a scenario factor: a worst-case box sweeps plant.… and scenario.… keys only",
                f.path
            )));
        }
        let (lower, upper, scale) = match &f.kind {
            FactorKind::Grid { values } => {
                let (lo, hi) =
                    values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)));
                (lo, hi, Scale::Linear)
            }
            FactorKind::Uniform { low, high } => (*low, *high, Scale::Linear),
            FactorKind::LogUniform { low, high } => (*low, *high, Scale::Log),
            FactorKind::Normal { .. } => {
                return Err(refuse(format!(
                    "`{}` is normal: it has no bounded range to search (give it uniform bounds)",
                    f.path
                )));
            }
        };
        if lower < upper {
            coordinates.push(i);
            parameters.push(Parameter { path: f.path.clone(), form: Form::Value, scale, lower, upper });
        }
    }
    if parameters.is_empty() {
        return Err(StudyError::Config(ConfigError::new(
            "study.factors",
            "no scenario factor with a range: a worst-case search needs a box (e.g. plant.eps uniform in [0, 1])",
        )));
    }
    Ok((coordinates, parameters))
}

/// The swarm and polish settings of a budget over d coordinates (module docs).
fn search_settings(budget: u64, seed: u64, d: usize) -> Search {
    let per_start = ((budget as f64 * SWARM_SHARE) as u64 / STARTS as u64).max(2);
    let particles = (4 + 4 * d as u64).min(per_start);
    Search {
        method: Method::ParticleSwarm { particles: particles as usize },
        budget,
        starts: STARTS,
        seed,
        max_iterations: (per_start / particles).saturating_sub(1).max(1),
        polish: Some(Polish { sd_tolerance: POLISH_SD_TOLERANCE, initial_step: POLISH_STEP, max_iterations: budget }),
    }
}

impl WorstCase {
    /// Check the controller (`--controller`), the metric (`--metric` / `--require`), the
    /// budget (`--budget` ≥ 1) and the box (`study.factors`).
    pub fn new(study: Study, controller: &str, goal: Goal, budget: u64, seed: u64) -> Result<Self, StudyError> {
        let arg = |arg: &str, reason: String| StudyError::Arg { arg: arg.into(), reason };
        let controller = study.controllers.iter().position(|c| c == controller).ok_or_else(|| {
            arg("--controller", format!("`{controller}` is not in the study (it has {})", study.controllers.join(", ")))
        })?;
        if !study.metric_names.iter().any(|m| m == goal.metric()) {
            let known = study.metric_names.join(", ");
            return Err(arg(goal.arg(), format!("unknown metric `{}` (the study's: {known})", goal.metric())));
        }
        if budget == 0 {
            return Err(arg("--budget", "must be ≥ 1 evaluation (got 0)".into()));
        }
        let (coordinates, parameters) = scenario_box(&study)?;
        let space = ParameterSpace::new(parameters).map_err(StudyError::Config)?;
        let term = Term { metric: goal.metric().to_string(), statistic: Statistic::Max, weight: -1.0 };
        let objective = Objective::new(vec![term], Vec::new(), 0.0, Penalty::default()).map_err(StudyError::Config)?;
        let search = search_settings(budget, seed, space.dim());
        Ok(WorstCase { study, controller, goal, spec: TuneSpec { space, objective, search }, coordinates })
    }

    /// The controller's name.
    pub fn controller_name(&self) -> &str {
        &self.study.controllers[self.controller]
    }

    /// The centre of the box (the first start), physical.
    pub fn centre(&self) -> Vec<f64> {
        self.spec.space.physical(&vec![0.5; self.spec.space.dim()])
    }

    /// The metric's value of an evaluation (the maximum over the replicates), if scored.
    pub fn value(&self, e: &Evaluation) -> Option<f64> {
        (e.status == Status::Scored).then(|| -e.objective)
    }

    /// The worst of the search's and the Sobol sample's worst (`report`): one that breaks
    /// the controller, else the one of least cost; the search's when neither is worse.
    pub fn overall_worst<'a>(&self, report: &'a WorstCaseReport) -> Option<(FoundBy, &'a HistoryRow)> {
        let search = report.worst.map(|i| &report.outcome.history[i]);
        let sobol = report.sobol_worst.map(|i| &report.sobol[i]);
        match (search, sobol) {
            (Some(w), Some(s)) if self.worse(s, w) => Some((FoundBy::Sobol, s)),
            (Some(w), _) => Some((FoundBy::Search, w)),
            (None, s) => s.map(|s| (FoundBy::Sobol, s)),
        }
    }

    /// Whether `a` is a worse case than `b`: it breaks the controller and `b` does not, or
    /// neither does and it costs less (a larger value).
    fn worse(&self, a: &HistoryRow, b: &HistoryRow) -> bool {
        match (self.breaks(&a.evaluation), self.breaks(&b.evaluation)) {
            (true, false) => true,
            (false, false) => a.cost < b.cost,
            _ => false,
        }
    }

    /// Whether the scenario breaks the controller: a run not ok, no finite metric, or the
    /// requirement violated (module docs).
    pub fn breaks(&self, e: &Evaluation) -> bool {
        match &e.status {
            Status::Infeasible { .. } => false,
            Status::Failed { .. } => true,
            Status::Scored => e.failed_runs > 0 || self.margin(e).is_some_and(|m| m < 0.0),
        }
    }

    /// The requirement's margin bound − value (None: no requirement, or not scored).
    pub fn margin(&self, e: &Evaluation) -> Option<f64> {
        Some(self.goal.upper()? - self.value(e)?)
    }

    /// The worst of `rows`: the earliest that breaks the controller, else the scored one
    /// of least cost (the earliest among equals).
    pub fn worst(&self, rows: &[HistoryRow]) -> Option<usize> {
        rows.iter()
            .position(|r| self.breaks(&r.evaluation))
            .or_else(|| super::search::best_feasible(rows, &self.spec.objective))
    }

    /// The study file of the scenario at physical coordinates `x`: the study's text with
    /// every factor set to its value (rounded for an integer key), no factors, design or
    /// samples in `[study]`, and `name` when given.
    pub fn scenario_text(&self, x: &[f64], name: Option<&str>) -> Result<String, StudyError> {
        let text = &self.study.text;
        let mut doc: toml::Table = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
        if let Some(section) = doc.get_mut("study").and_then(toml::Value::as_table_mut) {
            for key in ["factors", "design", "samples"] {
                section.remove(key);
            }
            if let Some(name) = name {
                section.insert("name".into(), toml::Value::String(name.into()));
            }
        }
        for (i, f) in self.study.factors.iter().enumerate() {
            let v = match self.coordinates.iter().position(|&c| c == i) {
                Some(k) => x[k],
                None => self.study.design.point(0)[i],
            };
            let value = if f.integer { toml::Value::Integer(v.round() as i64) } else { toml::Value::Float(v) };
            set_path(&mut doc, &f.path, value);
        }
        toml::to_string(&doc).map_err(|e| StudyError::Toml(e.to_string()))
    }

    /// The search from the box's centre, replaying `recorded` first; `checkpoint` gets
    /// the history after every evaluated batch.
    pub fn search(
        &self,
        exec: &dyn Executor,
        pool: &rayon::ThreadPool,
        recorded: Vec<HistoryRow>,
        checkpoint: &mut super::search::Checkpoint<'_>,
    ) -> Result<TuneOutcome, TuneError> {
        let evaluator = ScenarioEvaluator { problem: self, exec, pool };
        let rule = |row: &HistoryRow| self.breaks(&row.evaluation);
        Tuner::new(&self.spec, &evaluator).stopping_at(&rule).run(&self.centre(), recorded, checkpoint)
    }

    /// `n` scrambled Sobol points of the box (seeded by the search's seed), evaluated
    /// through the same engine as the search: the rows of an equal-budget sample.
    pub fn sobol_sample(
        &self,
        exec: &dyn Executor,
        pool: &rayon::ThreadPool,
        n: u64,
    ) -> Result<Vec<HistoryRow>, TuneError> {
        let seed32 = (splitmix64(splitmix64(self.spec.search.seed) ^ 0x5_0b01) >> 32) as u32;
        let d = self.spec.space.dim();
        let points: Vec<Vec<f64>> = (0..n as u32)
            .map(|i| {
                let u: Vec<f64> = (0..d).map(|k| f64::from(sobol_burley::sample(i, k as u32, seed32))).collect();
                self.spec.space.physical(&u)
            })
            .collect();
        let evaluations = ScenarioEvaluator { problem: self, exec, pool }.evaluate(&points)?;
        Ok(points
            .into_iter()
            .zip(evaluations)
            .enumerate()
            .map(|(i, (parameters, evaluation))| {
                let cost = self.spec.objective.cost(&evaluation);
                HistoryRow { index: i as u64, start: 0, iteration: 0, parameters, evaluation, cost }
            })
            .collect())
    }
}

/// A worst-case problem's scenarios evaluated on the study engine, a batch in one
/// parallel call.
pub struct ScenarioEvaluator<'a> {
    problem: &'a WorstCase,
    exec: &'a dyn Executor,
    pool: &'a rayon::ThreadPool,
}

impl ScenarioEvaluator<'_> {
    /// The study of the scenario `x`, or why it is not one.
    fn candidate(&self, x: &[f64]) -> Result<Result<Study, String>, StudyError> {
        let text = self.problem.scenario_text(x, None)?;
        Ok(Study::load(&text, self.exec).map_err(|e| e.to_string()).and_then(|study| {
            match study.infeasible.get(&(0, self.problem.controller)) {
                Some(reason) => Err(reason.clone()),
                None => Ok(study),
            }
        }))
    }
}

impl CandidateEvaluator for ScenarioEvaluator<'_> {
    /// All scenarios' runs of the controller at once; each evaluation's wall time is the
    /// batch's shared out evenly.
    fn evaluate(&self, candidates: &[Vec<f64>]) -> Result<Vec<Evaluation>, TuneError> {
        let t0 = Instant::now();
        let built: Vec<Result<Vec<Study>, String>> =
            candidates.iter().map(|x| Ok(self.candidate(x)?.map(|s| vec![s]))).collect::<Result<_, StudyError>>()?;
        let c = self.problem.controller;
        let run_ids: Vec<u64> =
            (0..self.problem.study.replicates).map(|r| r * self.problem.study.n_controllers() + c as u64).collect();
        let runs = batch_runs(self.exec, self.pool, &built, &[&run_ids], c)?;
        Ok(scores(&self.problem.spec.objective, runs, run_ids.len() as u64, t0))
    }
}

/// Which evaluations found the worst case.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FoundBy {
    /// The search (its history).
    Search,
    /// The equal-budget Sobol sample.
    Sobol,
}

impl FoundBy {
    /// `search` or `sobol` (the `found_by` of `worst_case.json`).
    pub fn as_str(self) -> &'static str {
        match self {
            FoundBy::Search => "search",
            FoundBy::Sobol => "sobol",
        }
    }
}

/// What a finished worst-case search found.
#[derive(Debug, Clone)]
pub struct WorstCaseReport {
    /// The search.
    pub outcome: TuneOutcome,
    /// Evaluations replayed from an earlier run's history.
    pub replayed: usize,
    /// Index of the worst evaluation of the search (None: no scenario was scored).
    pub worst: Option<usize>,
    /// The equal-budget Sobol sample.
    pub sobol: Vec<HistoryRow>,
    /// Index of its worst.
    pub sobol_worst: Option<usize>,
}

/// Run the search of `problem` into `out` on `threads` workers, resumed from `out`'s
/// `history.parquet` when there, then its Sobol comparison; write `worst.toml` (when a
/// scenario was scored or broke the controller), `history.parquet` and `worst_case.json`,
/// each atomically. `progress` gets the history after every evaluated batch.
pub fn run_worst_case(
    problem: &WorstCase,
    exec: &dyn Executor,
    out: &Path,
    threads: Option<usize>,
    progress: &mut dyn FnMut(&[HistoryRow]),
) -> Result<WorstCaseReport, TuneError> {
    let pool = thread_pool(threads)?;
    let (outcome, replayed) = search_into(problem, exec, out, &pool, progress)?;
    let sobol = problem.sobol_sample(exec, &pool, outcome.history.len() as u64)?;
    let sobol_worst = problem.worst(&sobol);
    let report = WorstCaseReport { worst: problem.worst(&outcome.history), outcome, replayed, sobol, sobol_worst };
    write_outputs(problem, &report, out)?;
    Ok(report)
}

/// The search of `problem` into `out`'s `history.parquet` (resumed from it when there):
/// the outcome and the evaluations replayed.
pub fn search_into(
    problem: &WorstCase,
    exec: &dyn Executor,
    out: &Path,
    pool: &rayon::ThreadPool,
    progress: &mut dyn FnMut(&[HistoryRow]),
) -> Result<(TuneOutcome, usize), TuneError> {
    let name = &problem.study.controllers[problem.controller];
    let fingerprint = format!("worst case of {name} for {:?} on study {}", problem.goal, problem.study.hash);
    let layout = HistoryLayout::of_problem(&problem.spec, fingerprint);
    resumed(out, &layout, progress, |recorded, checkpoint| problem.search(exec, pool, recorded, checkpoint))
}

/// `worst.toml` (when there is a worst scenario: [`WorstCase::overall_worst`]) and
/// `worst_case.json` of `report`.
pub fn write_outputs(problem: &WorstCase, report: &WorstCaseReport, out: &Path) -> Result<(), TuneError> {
    if let Some((_, w)) = problem.overall_worst(report) {
        let name = derived_name(&problem.study.section.name, &format!("worst_case_{}", problem.controller_name()));
        let text = problem.scenario_text(&w.parameters, Some(&name))?;
        write_file(&out.join("worst.toml"), text.as_bytes())?;
    }
    let json = serde_json::to_string_pretty(&problem.report_json(report)).expect("JSON values serialise") + "\n";
    write_file(&out.join("worst_case.json"), json.as_bytes())
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), TuneError> {
    atomic_write::write_file(path, bytes).map_err(|e| TuneError::Study(StudyError::io(path, e)))
}

impl WorstCase {
    /// `worst_case.json`: the box, the goal, the worst scenario (of the search and the
    /// Sobol sample) and its value with which found it, the budget used, the search's worst
    /// and the Sobol sample's.
    pub fn report_json(&self, report: &WorstCaseReport) -> serde_json::Value {
        let bounds: Vec<serde_json::Value> = self
            .spec
            .space
            .parameters()
            .iter()
            .map(|p| json!({ "path": p.path, "lower": p.lower, "upper": p.upper, "scale": format!("{:?}", p.scale).to_lowercase() }))
            .collect();
        let sobol_worst = report.sobol_worst.map(|i| &report.sobol[i]);
        let worst = report.worst.map(|i| &report.outcome.history[i]);
        let overall = self.overall_worst(report).map(|(by, r)| {
            let mut j = self.row_json(r);
            j["found_by"] = json!(by.as_str());
            j
        });
        let value = |r: Option<&HistoryRow>| r.and_then(|r| self.value(&r.evaluation));
        let beats_sobol = match (worst, sobol_worst) {
            (Some(w), Some(s)) => Some((self.breaks(&w.evaluation) && !self.breaks(&s.evaluation)) || w.cost < s.cost),
            _ => None,
        };
        json!({
            "study": self.study.section.name,
            "controller": self.controller_name(),
            "metric": self.goal.metric(),
            "statistic": "max over the replicates",
            "replicates": self.study.replicates,
            "requirement": self.goal.upper().map(|upper| json!({ "metric": self.goal.metric(), "upper": upper })),
            "box": bounds,
            "worst": overall,
            "search": json!({ "worst": worst.map(|r| self.row_json(r)) }),
            "budget": self.spec.search.budget,
            "evaluations": report.outcome.history.len(),
            "replayed": report.replayed,
            "stop": report.outcome.stop.to_string(),
            "sobol": json!({ "evaluations": report.sobol.len(), "worst": sobol_worst.map(|r| self.row_json(r)) }),
            "worst_minus_sobol": value(worst).zip(value(sobol_worst)).map(|(w, s)| w - s),
            "beats_sobol": beats_sobol,
        })
    }

    /// One evaluated scenario: its index, factor values, status, metric value, failed
    /// runs, whether it breaks the controller and, for a requirement, the margin.
    fn row_json(&self, r: &HistoryRow) -> serde_json::Value {
        let names = self.spec.space.coordinate_names();
        let scenario: serde_json::Map<String, serde_json::Value> =
            names.into_iter().zip(&r.parameters).map(|(n, v)| (n, json!(v))).collect();
        let e = &r.evaluation;
        json!({
            "index": r.index,
            "scenario": scenario,
            "status": e.status.label(),
            "reason": e.status.reason(),
            "value": self.value(e),
            "failed_runs": e.failed_runs,
            "runs": e.runs,
            "breaks": self.breaks(e),
            "margin": self.margin(e),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_requirement_is_metric_le_bound_and_anything_else_names_require() {
        let goal = Goal::requirement(" recovery_time_s <= 10 ").unwrap();
        assert_eq!(goal, Goal::Requirement { metric: "recovery_time_s".into(), upper: 10.0 });
        for bad in ["recovery_time_s<10", "recovery_time_s<=ten", "recovery_time_s<=inf"] {
            let e = Goal::requirement(bad).unwrap_err();
            assert!(matches!(e, StudyError::Arg { ref arg, .. } if arg == "--require"), "{bad}: {e}");
        }
    }

    #[test]
    fn the_swarm_leaves_about_a_third_of_the_budget_to_the_polish() {
        let s = search_settings(300, 0, 3);
        let Method::ParticleSwarm { particles } = s.method else { panic!("{s:?}") };
        let swarm = STARTS as u64 * particles as u64 * (s.max_iterations + 1);
        assert_eq!((particles, s.max_iterations), (16, 5));
        assert!(swarm <= 200 && swarm > 150, "{swarm}");
        assert!(s.polish.is_some());
    }
}
