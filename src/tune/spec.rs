//! The `[tune]` table of a tune file, parsed and checked once into a [`TuneSpec`].
//!
//! ```toml
//! [[tune.parameters]]
//! path = "controllers.bs.k1"   # dotted path into the study document
//! lower = 0.1
//! upper = 100.0
//! scale = "log"                # "log" (lower > 0) or "linear"
//! form = "value"               # "value" (default), "diagonal" or "multiple" (matrices)
//!
//! [[tune.objective]]           # J = Σ weight · statistic(metric)
//! metric = "recovery_time_worst_s"
//! statistic = "quantile"       # "mean", "quantile" (q), "cvar" (alpha), "max"
//! q = 0.95
//! weight = 1.0                 # default 1
//!
//! [[tune.constraints]]         # statistic(metric) ≤ upper
//! metric = "peak_torque_n_m"
//! statistic = "max"
//! upper = 2.0
//!
//! [tune]
//! max_failure_rate = 0.0       # failed runs / runs ≤ this (default 0)
//!
//! [tune.search]
//! method = "nelder-mead"       # or "particle-swarm"
//! budget = 200                 # evaluations over all starts, ≥ 1
//! starts = 3                   # the start point, then scrambled Sobol points (default 1)
//! seed = 1                     # start points and the swarm's RNG (default 0)
//! max_iterations = 1000        # per start (default: the budget)
//! sd_tolerance = 1e-8          # Nelder–Mead: stop when the simplex costs' sd is below
//! initial_step = 0.1           # Nelder–Mead: simplex edge, fraction of the box
//! particles = 20               # particle swarm: population size
//!
//! [tune.penalty]               # see crate::tune::objective
//! rho = 1e3
//! offset = 1e9
//! ```
//! Unknown keys and wrong types are reported with their dotted path; range checks name
//! their key (`tune.parameters[2].lower: must be < upper …`).

use serde::Deserialize;

use super::objective::{Constraint, Objective, Penalty, Statistic, Term};
use super::space::{Form, Parameter, ParameterSpace, Scale, parameter_key};
use crate::config_error::ConfigError;

/// What the study file holds at a parameter's path (the caller resolves paths: it knows
/// the controller configurations).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// A number.
    Number,
    /// An n × n weight matrix.
    Matrix { n: usize },
}

/// The solver and its settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    /// argmin's Nelder–Mead.
    NelderMead {
        /// Stop when the sd of the simplex's costs is below this (≥ 0).
        sd_tolerance: f64,
        /// Initial simplex edge, a fraction of the box in (0, 1].
        initial_step: f64,
    },
    /// argmin's particle swarm.
    ParticleSwarm {
        /// Population size (≥ 2).
        particles: usize,
    },
}

/// Solver, starts, budget and seed, checked by [`Search::validate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Search {
    /// The solver.
    pub method: Method,
    /// Evaluations over all starts (≥ 1).
    pub budget: u64,
    /// Number of starts (1 ..= 65536).
    pub starts: usize,
    /// Seed of the start points and of the swarm.
    pub seed: u64,
    /// Solver iterations per start (≥ 1).
    pub max_iterations: u64,
    /// A Nelder–Mead polish from the best of all starts, after them (None: no polish; a
    /// tune file has none, a worst-case search polishes its swarm's best).
    pub polish: Option<Polish>,
}

/// The Nelder–Mead polish of [`Search::polish`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Polish {
    /// Stop when the sd of the simplex's costs is below this (≥ 0).
    pub sd_tolerance: f64,
    /// Initial simplex edge, a fraction of the box in (0, 1].
    pub initial_step: f64,
    /// Its iterations (≥ 1).
    pub max_iterations: u64,
}

/// Largest number of starts (Sobol points of `sobol_burley`).
const MAX_STARTS: usize = 1 << 16;
/// Largest swarm (each particle holds a few vectors of the parameters).
const MAX_PARTICLES: usize = 1 << 16;

impl Search {
    /// Check every field; errors name `tune.search.<field>`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |field: &str, reason: String| Err(ConfigError::new(format!("tune.search.{field}"), reason));
        if self.budget == 0 {
            return err("budget", "must be ≥ 1 evaluation (got 0)".into());
        }
        if !(1..=MAX_STARTS).contains(&self.starts) {
            return err("starts", format!("must be in 1..={MAX_STARTS} (got {})", self.starts));
        }
        if self.max_iterations == 0 {
            return err("max_iterations", "must be ≥ 1 (got 0)".into());
        }
        match self.method {
            Method::NelderMead { sd_tolerance, initial_step } => {
                if !(sd_tolerance.is_finite() && sd_tolerance >= 0.0) {
                    return err("sd_tolerance", format!("must be ≥ 0 and finite (got {sd_tolerance})"));
                }
                if !(initial_step > 0.0 && initial_step <= 1.0) {
                    return err("initial_step", format!("must be in (0, 1] (got {initial_step})"));
                }
            }
            Method::ParticleSwarm { particles } if !(2..=MAX_PARTICLES).contains(&particles) => {
                return err("particles", format!("must be in 2..={MAX_PARTICLES} (got {particles})"));
            }
            Method::ParticleSwarm { .. } => {}
        }
        Ok(())
    }
}

/// The validated `[tune]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct TuneSpec {
    /// The tuned parameters.
    pub space: ParameterSpace,
    /// Objective, constraints and penalty.
    pub objective: Objective,
    /// Solver, starts, budget, seed.
    pub search: Search,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTune {
    parameters: Vec<RawParameter>,
    objective: Vec<RawTerm>,
    #[serde(default)]
    constraints: Vec<RawConstraint>,
    #[serde(default)]
    max_failure_rate: f64,
    search: RawSearch,
    #[serde(default)]
    penalty: RawPenalty,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawParameter {
    path: String,
    lower: f64,
    upper: f64,
    scale: Scale,
    #[serde(default)]
    form: RawForm,
}

#[derive(Deserialize, Default, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawForm {
    #[default]
    Value,
    Diagonal,
    Multiple,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTerm {
    metric: String,
    statistic: String,
    q: Option<f64>,
    alpha: Option<f64>,
    #[serde(default = "one")]
    weight: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConstraint {
    metric: String,
    statistic: String,
    q: Option<f64>,
    alpha: Option<f64>,
    upper: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSearch {
    method: RawMethod,
    budget: u64,
    #[serde(default = "one_usize")]
    starts: usize,
    #[serde(default)]
    seed: u64,
    max_iterations: Option<u64>,
    sd_tolerance: Option<f64>,
    initial_step: Option<f64>,
    particles: Option<usize>,
}

#[derive(Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "kebab-case")]
enum RawMethod {
    NelderMead,
    ParticleSwarm,
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawPenalty {
    rho: Option<f64>,
    offset: Option<f64>,
}

fn one() -> f64 {
    1.0
}

fn one_usize() -> usize {
    1
}

/// Defaults of the solver settings.
const DEFAULT_SD_TOLERANCE: f64 = 1e-8;
const DEFAULT_INITIAL_STEP: f64 = 0.1;
const DEFAULT_PARTICLES: usize = 20;

impl TuneSpec {
    /// Parse and check the `[tune]` value of a tune file. `resolve` says what a dotted
    /// path holds (or why it is not tunable); `metrics` are the run records' metric names.
    pub fn from_value(
        tune: &toml::Value,
        resolve: &dyn Fn(&str) -> Result<Slot, String>,
        metrics: &[String],
    ) -> Result<Self, ConfigError> {
        let raw: RawTune = serde_path_to_error::deserialize(tune.clone()).map_err(|e| {
            let path = e.path().to_string();
            let key = if path == "." { "tune".to_string() } else { format!("tune.{path}") };
            ConfigError::new(key, e.into_inner().message().trim().to_string())
        })?;
        let parameters = raw.parameters.iter().enumerate().map(|(i, p)| parameter(i, p, resolve));
        let space = ParameterSpace::new(parameters.collect::<Result<_, _>>()?)?;
        let terms = raw.objective.iter().enumerate().map(|(i, t)| term(i, t, metrics)).collect::<Result<_, _>>();
        let constraints =
            raw.constraints.iter().enumerate().map(|(j, c)| constraint(j, c, metrics)).collect::<Result<_, _>>();
        let default = Penalty::default();
        let penalty = Penalty {
            rho: raw.penalty.rho.unwrap_or(default.rho),
            offset: raw.penalty.offset.unwrap_or(default.offset),
        };
        let objective = Objective::new(terms?, constraints?, raw.max_failure_rate, penalty)?;
        let search = search(&raw.search)?;
        Ok(TuneSpec { space, objective, search })
    }
}

fn parameter(
    i: usize,
    p: &RawParameter,
    resolve: &dyn Fn(&str) -> Result<Slot, String>,
) -> Result<Parameter, ConfigError> {
    let key = parameter_key(i);
    let slot = resolve(&p.path).map_err(|reason| ConfigError::new(format!("{key}.path"), reason))?;
    let form = match (p.form, slot) {
        (RawForm::Value, Slot::Number) => Form::Value,
        (RawForm::Multiple, _) => Form::Multiple,
        (RawForm::Diagonal, Slot::Matrix { n }) => Form::Diagonal { n },
        (RawForm::Value, Slot::Matrix { .. }) => {
            return Err(ConfigError::new(
                format!("{key}.form"),
                format!("{} is a matrix: tune it as form = \"diagonal\" or \"multiple\"", p.path),
            ));
        }
        (RawForm::Diagonal, Slot::Number) => {
            return Err(ConfigError::new(format!("{key}.form"), format!("{} is a number, not a matrix", p.path)));
        }
    };
    Ok(Parameter { path: p.path.clone(), form, scale: p.scale, lower: p.lower, upper: p.upper })
}

fn term(i: usize, t: &RawTerm, metrics: &[String]) -> Result<Term, ConfigError> {
    let key = format!("tune.objective[{i}]");
    check_metric(&key, &t.metric, metrics)?;
    let statistic = statistic(&key, &t.statistic, t.q, t.alpha)?;
    Ok(Term { metric: t.metric.clone(), statistic, weight: t.weight })
}

fn constraint(j: usize, c: &RawConstraint, metrics: &[String]) -> Result<Constraint, ConfigError> {
    let key = format!("tune.constraints[{j}]");
    check_metric(&key, &c.metric, metrics)?;
    let statistic = statistic(&key, &c.statistic, c.q, c.alpha)?;
    Ok(Constraint { metric: c.metric.clone(), statistic, upper: c.upper })
}

fn check_metric(key: &str, metric: &str, metrics: &[String]) -> Result<(), ConfigError> {
    if metrics.iter().any(|m| m == metric) {
        Ok(())
    } else {
        Err(ConfigError::new(
            format!("{key}.metric"),
            format!("unknown metric \"{metric}\" (known: {})", metrics.join(", ")),
        ))
    }
}

/// A statistic by name with its level; a level given to a statistic that takes none (or
/// missing where one is needed) is an error naming it.
fn statistic(key: &str, name: &str, q: Option<f64>, alpha: Option<f64>) -> Result<Statistic, ConfigError> {
    let needs = |field: &str, v: Option<f64>| {
        v.ok_or_else(|| ConfigError::new(format!("{key}.{field}"), format!("required for statistic = \"{name}\"")))
    };
    let unused = |field: &str, v: Option<f64>| match v {
        Some(_) => Err(ConfigError::new(format!("{key}.{field}"), format!("not used by statistic = \"{name}\""))),
        None => Ok(()),
    };
    let s = match name {
        "mean" | "max" => {
            unused("q", q)?;
            unused("alpha", alpha)?;
            if name == "mean" { Statistic::Mean } else { Statistic::Max }
        }
        "quantile" => {
            unused("alpha", alpha)?;
            Statistic::Quantile(needs("q", q)?)
        }
        "cvar" => {
            unused("q", q)?;
            Statistic::Cvar(needs("alpha", alpha)?)
        }
        _ => {
            return Err(ConfigError::new(
                format!("{key}.statistic"),
                format!("unknown statistic \"{name}\" (known: mean, quantile, cvar, max)"),
            ));
        }
    };
    s.validate(key)?;
    Ok(s)
}

fn search(s: &RawSearch) -> Result<Search, ConfigError> {
    let only = |field: &str, given: bool, method: &str| {
        if given {
            Err(ConfigError::new(format!("tune.search.{field}"), format!("only for method = \"{method}\"")))
        } else {
            Ok(())
        }
    };
    let method = match s.method {
        RawMethod::NelderMead => {
            only("particles", s.particles.is_some(), "particle-swarm")?;
            Method::NelderMead {
                sd_tolerance: s.sd_tolerance.unwrap_or(DEFAULT_SD_TOLERANCE),
                initial_step: s.initial_step.unwrap_or(DEFAULT_INITIAL_STEP),
            }
        }
        RawMethod::ParticleSwarm => {
            only("sd_tolerance", s.sd_tolerance.is_some(), "nelder-mead")?;
            only("initial_step", s.initial_step.is_some(), "nelder-mead")?;
            Method::ParticleSwarm { particles: s.particles.unwrap_or(DEFAULT_PARTICLES) }
        }
    };
    let search = Search {
        method,
        budget: s.budget,
        starts: s.starts,
        seed: s.seed,
        max_iterations: s.max_iterations.unwrap_or(s.budget),
        polish: None,
    };
    search.validate()?;
    Ok(search)
}

/// Largest number of rounds.
pub const MAX_ROUNDS: u32 = 100;

/// `[tune.robust]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Robust {
    /// Rounds at most (≥ 1): tunes, each followed by a worst-case search.
    pub rounds: u32,
    /// Stop when the worst case beats the set's worst by at most this (the metric's unit).
    pub tolerance: f64,
    /// Evaluations of each worst-case search (≥ 1).
    pub budget: u64,
    /// The metric the worst-case search maximises (default: the objective's first term's).
    pub metric: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobust {
    rounds: u32,
    tolerance: f64,
    budget: u64,
    metric: Option<String>,
}

fn robust_cfg(key: &str, reason: impl Into<String>) -> ConfigError {
    ConfigError::new(format!("tune.robust.{key}"), reason)
}

impl Robust {
    /// Parse `[tune.robust]`; `default_metric` is the objective's first term's, `metrics`
    /// the study's metric columns.
    pub fn from_value(v: toml::Value, default_metric: &str, metrics: &[String]) -> Result<Robust, ConfigError> {
        let raw: RawRobust = serde_path_to_error::deserialize(v).map_err(|e| {
            let path = e.path().to_string();
            let key = if path == "." { "tune.robust".to_string() } else { format!("tune.robust.{path}") };
            ConfigError::new(key, e.into_inner().message().trim().to_string())
        })?;
        if !(1..=MAX_ROUNDS).contains(&raw.rounds) {
            return Err(robust_cfg("rounds", format!("must be in 1..={MAX_ROUNDS} (got {})", raw.rounds)));
        }
        if !(raw.tolerance.is_finite() && raw.tolerance >= 0.0) {
            return Err(robust_cfg(
                "tolerance",
                format!("must be ≥ 0 and finite, in the metric's unit (got {})", raw.tolerance),
            ));
        }
        if raw.budget == 0 {
            return Err(robust_cfg("budget", "must be ≥ 1 evaluation (got 0)"));
        }
        let metric = raw.metric.unwrap_or_else(|| default_metric.to_string());
        if !metrics.contains(&metric) {
            return Err(robust_cfg(
                "metric",
                format!("unknown metric `{metric}` (the study's: {})", metrics.join(", ")),
            ));
        }
        Ok(Robust { rounds: raw.rounds, tolerance: raw.tolerance, budget: raw.budget, metric })
    }
}
