//! What a candidate costs: statistics of cost metrics over its runs, constraints, the
//! penalty that folds them into one number for the solver, and 95 % confidence intervals.
//!
//! A candidate's runs come in a fixed order (the training draws, the same for every
//! candidate). Metric statistics are taken over the runs that ended `ok`; runs that
//! failed count through the failure-rate constraint. Statistics of n values:
//! - `mean`: Σx/n, summed in run order;
//! - `quantile` q ∈ (0, 1): linear interpolation between order statistics ("type 7");
//! - `cvar` α ∈ (0, 1): the mean of the worst (upper) 1 − α tail of the empirical
//!   distribution, m = (1 − α)·n values, the boundary value weighted by its fraction:
//!   CVaR = (x₍ₙ₋ₖ₊₁₎ + … + x₍ₙ₎ + (m − k)·x₍ₙ₋ₖ₎)/m with k = ⌊m⌋ (the Rockafellar–Uryasev
//!   CVaR of the sample; the maximum when m < 1);
//! - `max`.
//!
//! The objective is J = Σ wᵢ·statᵢ(metricᵢ). A constraint is statⱼ(metricⱼ) ≤ bⱼ, with
//! normalised violation gⱼ = (statⱼ − bⱼ)/sⱼ, sⱼ = |bⱼ| (1 when bⱼ = 0); the failure rate
//! adds g_f = failed/runs − max_failure_rate. With V = Σ max(0, g)², the solver's cost is
//! - J, when every g ≤ 0 (feasible);
//! - J + offset + ρ·V, when a constraint is violated;
//! - 2·offset, when the candidate has no J (its runs cannot be built: `infeasible`; or
//!   no run ended ok, or a metric is not finite: `failed`).
//!
//! A scored candidate needs |J| < offset/2 (else it is `failed`, the reason says to raise
//! `tune.penalty.offset`), so every violating or unscored candidate costs more than
//! offset/2 and ranks worse than every feasible one; no cost is infinite. Violating
//! candidates rank among themselves by V (and J).
//!
//! Over several run sets (a robust tune: the training set and each worst-case scenario,
//! [`Objective::evaluate_sets`]), J is the largest of the sets' J (minimax), while the
//! constraints and the failure rate are taken over all their runs together.
//!
//! CIs (95 %): Student's t for an objective that is one `mean` term; otherwise a
//! percentile bootstrap over runs ([`BOOTSTRAP_RESAMPLES`] resamples, a seeded ChaCha8
//! RNG, so the interval is deterministic). A paired difference resamples the same run
//! indices on both sides.

use std::collections::BTreeMap;

use crate::config_error::ConfigError;
use crate::study::summary::{self, percentile, student_t_quantile};

/// Number of bootstrap resamples of a CI.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// A statistic over the per-run values of a metric.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Statistic {
    /// The mean.
    Mean,
    /// The q-quantile, q ∈ (0, 1).
    Quantile(f64),
    /// The mean of the upper 1 − α tail, α ∈ (0, 1).
    Cvar(f64),
    /// The maximum.
    Max,
}

/// One term of the objective: weight × statistic of a metric.
#[derive(Debug, Clone, PartialEq)]
pub struct Term {
    /// Metric column of the run records.
    pub metric: String,
    /// Statistic over the runs.
    pub statistic: Statistic,
    /// Weight (finite, non-zero).
    pub weight: f64,
}

/// A constraint: statistic of a metric ≤ upper.
#[derive(Debug, Clone, PartialEq)]
pub struct Constraint {
    /// Metric column of the run records.
    pub metric: String,
    /// Statistic over the runs.
    pub statistic: Statistic,
    /// Bound, in the metric's unit.
    pub upper: f64,
}

/// The penalty constants (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Penalty {
    /// ρ, the weight of the squared violations (> 0; default 1e3).
    pub rho: f64,
    /// The offset that ranks infeasible candidates last (> 0; default 1e9).
    pub offset: f64,
}

impl Default for Penalty {
    fn default() -> Self {
        Penalty { rho: 1e3, offset: 1e9 }
    }
}

/// The objective, constraints and penalty of a tune, checked by [`Objective::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct Objective {
    terms: Vec<Term>,
    constraints: Vec<Constraint>,
    max_failure_rate: f64,
    penalty: Penalty,
}

/// The runs of one candidate, in the fixed order of the draws.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunValues {
    /// Whether run i ended `ok`.
    pub ok: Vec<bool>,
    /// Per metric, run i's value (any value where the run did not end ok).
    pub metrics: BTreeMap<String, Vec<f64>>,
}

impl RunValues {
    /// The runs of `sets` one after the other (each set holds the same metrics).
    pub fn concat(sets: &[RunValues]) -> RunValues {
        let mut all = RunValues::default();
        for set in sets {
            all.ok.extend(&set.ok);
            for (name, values) in &set.metrics {
                all.metrics.entry(name.clone()).or_default().extend(values);
            }
        }
        all
    }
}

/// The outcome of a candidate. Not an error: a status.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    /// Objective and constraints computed (constraints may be violated).
    Scored,
    /// The controller cannot be built from the candidate's values.
    Infeasible { reason: String },
    /// Built, but no objective: no run ended ok, or a metric is not finite.
    Failed { reason: String },
}

/// One evaluated candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Scored, infeasible or failed.
    pub status: Status,
    /// J (NaN unless scored).
    pub objective: f64,
    /// Each constraint's statistic, in constraint order (empty unless scored).
    pub constraints: Vec<f64>,
    /// Number of runs.
    pub runs: u64,
    /// Runs that did not end ok.
    pub failed_runs: u64,
    /// Wall-clock time of the evaluation, s (the one non-deterministic value).
    pub wall_time_s: f64,
}

/// A 95 % confidence interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    /// Lower end.
    pub low: f64,
    /// Upper end.
    pub high: f64,
}

/// A point estimate with its 95 % CI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The estimate.
    pub value: f64,
    /// Its 95 % CI.
    pub ci95: Interval,
}

impl Statistic {
    /// The statistic of `values` (NaN when empty).
    pub fn of(&self, values: &[f64]) -> f64 {
        if values.is_empty() {
            return f64::NAN;
        }
        match *self {
            Statistic::Mean => values.iter().sum::<f64>() / values.len() as f64,
            Statistic::Max => values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            Statistic::Quantile(q) => percentile(&sorted(values), q),
            Statistic::Cvar(alpha) => upper_tail_mean(&sorted(values), alpha),
        }
    }

    /// Short name: `mean`, `q0.95`, `cvar0.9`, `max`.
    pub fn label(&self) -> String {
        match self {
            Statistic::Mean => "mean".into(),
            Statistic::Quantile(q) => format!("q{q}"),
            Statistic::Cvar(a) => format!("cvar{a}"),
            Statistic::Max => "max".into(),
        }
    }

    /// Check the level: q or α in (0, 1), named `<key>.q` or `<key>.alpha`.
    pub fn validate(&self, key: &str) -> Result<(), ConfigError> {
        let (name, level) = match *self {
            Statistic::Quantile(q) => ("q", q),
            Statistic::Cvar(a) => ("alpha", a),
            Statistic::Mean | Statistic::Max => return Ok(()),
        };
        if level > 0.0 && level < 1.0 {
            Ok(())
        } else {
            Err(ConfigError::new(format!("{key}.{name}"), format!("must be in (0, 1) (got {level})")))
        }
    }
}

fn sorted(values: &[f64]) -> Vec<f64> {
    let mut s = values.to_vec();
    s.sort_by(f64::total_cmp);
    s
}

/// CVaR_α of sorted values (module docs).
fn upper_tail_mean(sorted: &[f64], alpha: f64) -> f64 {
    let n = sorted.len();
    let m = (1.0 - alpha) * n as f64;
    let k = (m.floor() as usize).min(n - 1);
    let tail: f64 = sorted[n - k..].iter().sum();
    (tail + (m - k as f64) * sorted[n - k - 1]) / m
}

impl Status {
    /// The history's status column: `ok`, `infeasible`, `failed`.
    pub fn label(&self) -> &'static str {
        match self {
            Status::Scored => "ok",
            Status::Infeasible { .. } => "infeasible",
            Status::Failed { .. } => "failed",
        }
    }

    /// Why the candidate has no objective.
    pub fn reason(&self) -> Option<&str> {
        match self {
            Status::Scored => None,
            Status::Infeasible { reason } | Status::Failed { reason } => Some(reason),
        }
    }
}

impl Evaluation {
    /// A candidate whose runs cannot be built, for `reason` (e.g. the smallest feasible γ).
    pub fn infeasible(reason: impl Into<String>, runs: u64, wall_time_s: f64) -> Self {
        Evaluation {
            status: Status::Infeasible { reason: reason.into() },
            objective: f64::NAN,
            constraints: Vec::new(),
            runs,
            failed_runs: runs,
            wall_time_s,
        }
    }
}

/// The 95 % Student-t interval of the mean of `values` (NaN ends for fewer than 2).
pub fn mean_ci95(values: &[f64]) -> Interval {
    let n = values.len();
    if n < 2 {
        return Interval { low: f64::NAN, high: f64::NAN };
    }
    let mean = Statistic::Mean.of(values);
    let var = values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let half = student_t_quantile(0.975, (n - 1) as f64) * (var / n as f64).sqrt();
    Interval { low: mean - half, high: mean + half }
}

/// The 95 % percentile-bootstrap interval of `stat` over n runs ([`BOOTSTRAP_RESAMPLES`]
/// resamples, [`summary::bootstrap_ci95`]): `stat` gets the run indices of one resample
/// (with replacement) and may decline (None) a resample.
pub fn bootstrap_ci95(n: usize, seed: u64, stat: impl Fn(&[usize]) -> Option<f64>) -> Interval {
    let ci = summary::bootstrap_ci95(n, BOOTSTRAP_RESAMPLES, seed, |idx| stat(idx).map(|v| vec![v]));
    let (low, high) = ci.first().copied().unwrap_or((f64::NAN, f64::NAN));
    Interval { low, high }
}

impl Objective {
    /// Check the terms (`tune.objective[i]`), constraints (`tune.constraints[j]`), the
    /// failure rate (`tune.max_failure_rate` ∈ [0, 1)) and the penalty (`tune.penalty`).
    pub fn new(
        terms: Vec<Term>,
        constraints: Vec<Constraint>,
        max_failure_rate: f64,
        penalty: Penalty,
    ) -> Result<Self, ConfigError> {
        if terms.is_empty() {
            return Err(ConfigError::new("tune.objective", "at least one term is needed"));
        }
        for (i, t) in terms.iter().enumerate() {
            let key = format!("tune.objective[{i}]");
            t.statistic.validate(&key)?;
            if !(t.weight.is_finite() && t.weight != 0.0) {
                return Err(ConfigError::new(
                    format!("{key}.weight"),
                    format!("must be finite and ≠ 0 (got {})", t.weight),
                ));
            }
        }
        for (j, c) in constraints.iter().enumerate() {
            let key = format!("tune.constraints[{j}]");
            c.statistic.validate(&key)?;
            if !c.upper.is_finite() {
                return Err(ConfigError::new(format!("{key}.upper"), format!("must be finite (got {})", c.upper)));
            }
        }
        if !(0.0..1.0).contains(&max_failure_rate) {
            return Err(ConfigError::new(
                "tune.max_failure_rate",
                format!("must be in [0, 1) (got {max_failure_rate})"),
            ));
        }
        for (name, x) in [("rho", penalty.rho), ("offset", penalty.offset)] {
            if !(x.is_finite() && x > 0.0) {
                return Err(ConfigError::new(
                    format!("tune.penalty.{name}"),
                    format!("must be > 0 and finite (got {x})"),
                ));
            }
        }
        Ok(Objective { terms, constraints, max_failure_rate, penalty })
    }

    /// The terms of J.
    pub fn terms(&self) -> &[Term] {
        &self.terms
    }

    /// The constraints.
    pub fn constraints(&self) -> &[Constraint] {
        &self.constraints
    }

    /// One name per constraint: `<statistic>(<metric>)` (the history's column names).
    pub fn constraint_names(&self) -> Vec<String> {
        self.constraints.iter().map(|c| format!("{}({})", c.statistic.label(), c.metric)).collect()
    }

    /// Score a candidate from its runs.
    pub fn evaluate(&self, runs: &RunValues, wall_time_s: f64) -> Evaluation {
        let all: Vec<usize> = (0..runs.ok.len()).collect();
        let failed_runs = runs.ok.iter().filter(|ok| !**ok).count() as u64;
        let scored = self.objective_on(runs, &all).and_then(|j| {
            let c = self.constraints.iter().map(|c| ok_values(runs, &c.metric, &all).map(|v| c.statistic.of(&v)));
            Ok((j, c.collect::<Result<Vec<f64>, String>>()?))
        });
        let (status, objective, constraints) = match scored {
            Ok((j, c)) => (Status::Scored, j, c),
            Err(reason) => (Status::Failed { reason }, f64::NAN, Vec::new()),
        };
        Evaluation { status, objective, constraints, runs: runs.ok.len() as u64, failed_runs, wall_time_s }
    }

    /// Score a candidate from several run sets (module docs): J the largest of the sets'
    /// (a set whose J cannot be computed, for want of a run ended ok, counts through the
    /// failure rate only), the constraints and the failure rate over all runs.
    pub fn evaluate_sets(&self, sets: &[RunValues], wall_time_s: f64) -> Evaluation {
        let mut e = self.evaluate(&RunValues::concat(sets), wall_time_s);
        if e.status != Status::Scored || sets.len() < 2 {
            return e;
        }
        let mut worst = f64::NEG_INFINITY;
        for set in sets.iter().filter(|set| set.ok.contains(&true)) {
            let all: Vec<usize> = (0..set.ok.len()).collect();
            match self.objective_on(set, &all) {
                Ok(j) => worst = worst.max(j),
                Err(reason) => {
                    (e.status, e.objective, e.constraints) = (Status::Failed { reason }, f64::NAN, Vec::new());
                    return e;
                }
            }
        }
        e.objective = worst;
        e
    }

    /// J over the runs `idx` (a resample may repeat runs), or why it has none.
    fn objective_on(&self, runs: &RunValues, idx: &[usize]) -> Result<f64, String> {
        let mut j = 0.0;
        for t in &self.terms {
            j += t.weight * t.statistic.of(&ok_values(runs, &t.metric, idx)?);
        }
        if !(j.abs() < 0.5 * self.penalty.offset) {
            return Err(format!(
                "objective {j} not below offset/2 = {} (raise tune.penalty.offset)",
                0.5 * self.penalty.offset
            ));
        }
        Ok(j)
    }

    /// V = Σ max(0, g)² over the constraints and the failure rate (module docs).
    pub fn violation(&self, e: &Evaluation) -> f64 {
        let rate = if e.runs == 0 { 1.0 } else { e.failed_runs as f64 / e.runs as f64 };
        let failures = (rate - self.max_failure_rate).max(0.0).powi(2);
        let bounds = self.constraints.iter().zip(&e.constraints).map(|(c, v)| {
            let scale = if c.upper == 0.0 { 1.0 } else { c.upper.abs() };
            ((v - c.upper) / scale).max(0.0).powi(2)
        });
        failures + bounds.sum::<f64>()
    }

    /// Scored and no constraint violated: a candidate that may be returned as the best.
    pub fn feasible(&self, e: &Evaluation) -> bool {
        e.status == Status::Scored && self.violation(e) == 0.0
    }

    /// The solver's cost of an evaluation: J, J + offset + ρ·V, or 2·offset (module docs).
    pub fn cost(&self, e: &Evaluation) -> f64 {
        let Penalty { rho, offset } = self.penalty;
        if e.status != Status::Scored {
            return 2.0 * offset;
        }
        match self.violation(e) {
            v if v > 0.0 => e.objective + offset + rho * v,
            _ => e.objective,
        }
    }

    /// J over a set of runs with its 95 % CI (`seed` drives the bootstrap).
    pub fn estimate(&self, runs: &RunValues, seed: u64) -> Result<Estimate, String> {
        let all: Vec<usize> = (0..runs.ok.len()).collect();
        let value = self.objective_on(runs, &all)?;
        let ci95 = match self.single_mean() {
            Some(t) => mean_ci95(&scaled(&ok_values(runs, &t.metric, &all)?, t.weight)),
            None => bootstrap_ci95(all.len(), seed, |idx| self.objective_on(runs, idx).ok()),
        };
        Ok(Estimate { value, ci95 })
    }

    /// J(a) − J(b) for two candidates on the same draws (run i of a and of b met the same
    /// scenario), with its 95 % CI: t over the paired differences of the runs ok in both
    /// for one `mean` term (the estimate is then their mean), else a paired bootstrap.
    pub fn paired_difference(&self, a: &RunValues, b: &RunValues, seed: u64) -> Result<Estimate, String> {
        if a.ok.len() != b.ok.len() {
            return Err(format!("paired runs differ in number ({} and {})", a.ok.len(), b.ok.len()));
        }
        let all: Vec<usize> = (0..a.ok.len()).collect();
        if let Some(t) = self.single_mean() {
            let both: Vec<usize> = all.iter().copied().filter(|&i| a.ok[i] && b.ok[i]).collect();
            let (va, vb) = (ok_values(a, &t.metric, &both)?, ok_values(b, &t.metric, &both)?);
            let d: Vec<f64> = va.iter().zip(&vb).map(|(x, y)| t.weight * (x - y)).collect();
            return Ok(Estimate { value: Statistic::Mean.of(&d), ci95: mean_ci95(&d) });
        }
        let value = self.objective_on(a, &all)? - self.objective_on(b, &all)?;
        let ci95 = bootstrap_ci95(all.len(), seed, |idx| {
            Some(self.objective_on(a, idx).ok()? - self.objective_on(b, idx).ok()?)
        });
        Ok(Estimate { value, ci95 })
    }

    fn single_mean(&self) -> Option<&Term> {
        match self.terms.as_slice() {
            [t] if t.statistic == Statistic::Mean => Some(t),
            _ => None,
        }
    }
}

fn scaled(values: &[f64], w: f64) -> Vec<f64> {
    values.iter().map(|x| w * x).collect()
}

/// The values of `metric` in the runs `idx` that ended ok; an error when there is none,
/// the metric is missing, or a value is not finite.
fn ok_values(runs: &RunValues, metric: &str, idx: &[usize]) -> Result<Vec<f64>, String> {
    let column = runs.metrics.get(metric).ok_or_else(|| format!("metric {metric} missing from the runs"))?;
    let mut out = Vec::with_capacity(idx.len());
    for &i in idx.iter().filter(|&&i| runs.ok[i]) {
        let v = column[i];
        if !v.is_finite() {
            return Err(format!("metric {metric} is not finite ({v}) in run {i}"));
        }
        out.push(v);
    }
    if out.is_empty() {
        return Err("no run ended ok".into());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runs(values: &[f64], ok: &[bool]) -> RunValues {
        RunValues { ok: ok.to_vec(), metrics: BTreeMap::from([("m".to_string(), values.to_vec())]) }
    }

    fn objective(statistic: Statistic, constraints: Vec<Constraint>) -> Objective {
        let term = Term { metric: "m".into(), statistic, weight: 1.0 };
        Objective::new(vec![term], constraints, 0.0, Penalty::default()).unwrap()
    }

    #[test]
    fn over_several_sets_j_is_the_largest_sets_and_the_constraints_see_every_run() {
        let cap = |upper| Constraint { metric: "m".into(), statistic: Statistic::Max, upper };
        let o = objective(Statistic::Mean, vec![cap(10.0)]);
        let (training, worst) = (runs(&[1.0, 2.0, 3.0], &[true; 3]), runs(&[6.0], &[true]));
        let e = o.evaluate_sets(&[training.clone(), worst.clone()], 0.0);
        // J = max(mean 2 of the training set, 6 of the worst case), not the union's mean 3
        assert_eq!((e.status.clone(), e.objective, e.runs), (Status::Scored, 6.0, 4));
        assert_eq!(e.constraints, vec![6.0]);
        // one set: the plain evaluation
        assert_eq!(o.evaluate_sets(std::slice::from_ref(&training), 0.0), o.evaluate(&training, 0.0));
        // a worst case above a constraint's bound makes the candidate violate it
        let tight = objective(Statistic::Mean, vec![cap(5.0)]);
        assert!(!tight.feasible(&tight.evaluate_sets(&[training.clone(), worst], 0.0)));
        assert!(tight.feasible(&tight.evaluate_sets(std::slice::from_ref(&training), 0.0)));
        // a worst case whose only run failed: no J of its own, counted as a failure
        let failed = runs(&[f64::NAN], &[false]);
        let e = o.evaluate_sets(&[training, failed], 0.0);
        assert_eq!((e.objective, e.failed_runs), (2.0, 1));
        assert!(!o.feasible(&e));
    }

    #[test]
    fn cvar_is_the_mean_of_the_upper_tail_with_a_fractional_boundary() {
        let v = [5.0, 1.0, 4.0, 2.0, 3.0];
        // 1 − α = 0.4: m = 2 values, the two largest.
        assert_eq!(Statistic::Cvar(0.6).of(&v), 4.5);
        // 1 − α = 0.3: m = 1.5: (5 + 0.5·4)/1.5.
        assert!((Statistic::Cvar(0.7).of(&v) - 7.0 / 1.5).abs() < 1e-14);
        // m < 1: the maximum.
        assert_eq!(Statistic::Cvar(0.9).of(&v), 5.0);
        assert_eq!(Statistic::Quantile(0.5).of(&v), 3.0);
        assert_eq!(Statistic::Quantile(0.9).of(&v), 4.6);
        assert_eq!(Statistic::Max.of(&v), 5.0);
        assert_eq!(Statistic::Mean.of(&v), 3.0);
    }

    #[test]
    fn a_level_outside_the_open_unit_interval_is_refused() {
        assert_eq!(Statistic::Quantile(1.0).validate("k").unwrap_err().key, "k.q");
        assert_eq!(Statistic::Cvar(0.0).validate("k").unwrap_err().key, "k.alpha");
    }

    #[test]
    fn statistics_skip_failed_runs_and_count_them_as_violation() {
        let o = objective(Statistic::Mean, vec![]);
        let e = o.evaluate(&runs(&[1.0, f64::NAN, 3.0], &[true, false, true]), 0.0);
        assert_eq!((e.status.clone(), e.objective, e.failed_runs), (Status::Scored, 2.0, 1));
        assert!((o.violation(&e) - 1.0 / 9.0).abs() < 1e-15);
        assert!(!o.feasible(&e));
        assert_eq!(o.cost(&e), 2.0 + 1e9 + 1e3 / 9.0);
    }

    #[test]
    fn every_unfeasible_candidate_costs_more_than_every_feasible_one() {
        let bound = Constraint { metric: "m".into(), statistic: Statistic::Max, upper: 10.0 };
        let o = objective(Statistic::Mean, vec![bound]);
        let ok = [true, true];
        let feasible_worst = o.evaluate(&runs(&[10.0, 10.0], &ok), 0.0);
        let violating = o.evaluate(&runs(&[-4e8, 10.1], &ok), 0.0);
        let unbuilt = Evaluation::infeasible("γ below its bound", 2, 0.0);
        let huge = o.evaluate(&runs(&[1e9, 1e9], &ok), 0.0);
        assert!(o.feasible(&feasible_worst) && !o.feasible(&violating) && !o.feasible(&unbuilt));
        assert!(matches!(huge.status, Status::Failed { ref reason } if reason.contains("tune.penalty.offset")));
        for e in [&violating, &unbuilt, &huge] {
            assert!(o.cost(e) > o.cost(&feasible_worst) && o.cost(e).is_finite(), "{e:?}");
        }
    }

    #[test]
    fn a_non_finite_metric_of_an_ok_run_fails_the_candidate() {
        let o = objective(Statistic::Max, vec![]);
        let e = o.evaluate(&runs(&[1.0, f64::INFINITY], &[true, true]), 0.0);
        assert!(matches!(e.status, Status::Failed { ref reason } if reason.contains("run 1")), "{e:?}");
        assert_eq!(o.cost(&e), 2e9);
    }

    #[test]
    fn the_mean_ci_is_student_t_and_a_quantile_ci_a_deterministic_bootstrap() {
        let v: Vec<f64> = (0..40).map(|i| f64::from(i % 7) + 0.1 * f64::from(i)).collect();
        let r = runs(&v, &[true; 40]);
        let mean = objective(Statistic::Mean, vec![]).estimate(&r, 1).unwrap();
        let m = v.iter().sum::<f64>() / 40.0;
        let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 39.0).sqrt();
        let half = 2.0227 * sd / 40f64.sqrt(); // t(0.975, 39) = 2.02269
        assert!((mean.value - m).abs() < 1e-12);
        assert!((mean.ci95.low - (m - half)).abs() < 1e-4 * half && (mean.ci95.high - (m + half)).abs() < 1e-4 * half);
        let q = objective(Statistic::Quantile(0.9), vec![]);
        let (a, b) = (q.estimate(&r, 7).unwrap(), q.estimate(&r, 7).unwrap());
        assert_eq!(a, b);
        assert!(a.ci95.low < a.value && a.value < a.ci95.high, "{a:?}");
        assert_ne!(a.ci95, q.estimate(&r, 8).unwrap().ci95);
    }

    #[test]
    fn a_paired_difference_of_a_shifted_copy_is_the_shift() {
        let v: Vec<f64> = (0..30).map(|i| f64::from(i * i % 11)).collect();
        let shifted: Vec<f64> = v.iter().map(|x| x + 2.0).collect();
        let (a, b) = (runs(&shifted, &[true; 30]), runs(&v, &[true; 30]));
        let mean = objective(Statistic::Mean, vec![]).paired_difference(&a, &b, 3).unwrap();
        assert!((mean.value - 2.0).abs() < 1e-12 && (mean.ci95.high - mean.ci95.low).abs() < 1e-9, "{mean:?}");
        let cvar = objective(Statistic::Cvar(0.8), vec![]).paired_difference(&a, &b, 3).unwrap();
        assert!((cvar.value - 2.0).abs() < 1e-12 && (cvar.ci95.low - 2.0).abs() < 1e-9, "{cvar:?}");
    }
}
