//! The search: argmin's Nelder–Mead or particle swarm, multi-start, under an evaluation
//! budget, recording every evaluation; the record is the checkpoint a resumed tune replays.
//!
//! - Starts: start 0 is the given point; start s ≥ 1 is the (s − 1)-th Owen-scrambled
//!   Sobol point of the unit cube (seed from the tune's). The starts run one after the
//!   other, until each stops or the budget is spent.
//! - Nelder–Mead: the initial simplex is the start and the start moved by `initial_step`
//!   (a fraction of the box) along each coordinate (backwards where that leaves the box);
//!   its points live in ℝᵈ and are folded into the box (see [`super::space`]); it stops
//!   when the sd of the simplex's costs is below `sd_tolerance`. It asks for one point at
//!   a time; a start is begun only with budget left for its d + 1 initial points.
//! - Particle swarm: the population is the start plus uniform points of the cube, with
//!   velocities uniform in [−1, 1]ᵈ, from a Xoshiro256++ RNG seeded by (seed, start); the
//!   population is evaluated as one batch per iteration. It stops at `max_iterations`.
//! - Polish ([`super::spec::Search::polish`]): after the starts, a Nelder–Mead start
//!   (numbered `starts`) from the best feasible evaluation so far, as above but with the
//!   polish's settings (a swarm's best refined).
//! - Budget: a batch larger than what is left is cut to it, and the tune stops.
//! - Stop rule ([`Tuner::stopping_at`]): after each batch, a row the rule accepts ends the
//!   search (a requirement violated: a falsification needs no more evaluations).
//! - History: one [`HistoryRow`] per evaluation (index, start, iteration — 0 for the
//!   initial points, then the solver's iteration from 1 —, physical parameters, the
//!   evaluation, the solver's cost). The best is the feasible row of least cost (the
//!   earliest among equals); an infeasible, failed or violating candidate is never the best.
//! - Resume: a recorded history is replayed first: each request is answered by the next
//!   recorded row, which must be for the same start, iteration and parameters (bit for
//!   bit) with the same cost; only after the record is used up is the evaluator called.
//!   The solvers are deterministic given their seeds and costs, so a resumed tune asks
//!   for no candidate twice and ends as an uninterrupted one would. The checkpoint
//!   callback gets the whole history after every batch evaluated.

use std::borrow::Borrow;
use std::cell::{Cell, RefCell};
use std::fmt;
use std::rc::Rc;

use argmin::core::observers::{Observe, ObserverMode};
use argmin::core::{CostFunction, Error, Executor, KV, SendAlias, State, SyncAlias, TerminationReason};
use argmin::solver::neldermead::NelderMead;
use argmin::solver::particleswarm::{Particle, ParticleSwarm};
use rand_xoshiro::Xoshiro256PlusPlus;
use rand_xoshiro::rand_core::{RngCore, SeedableRng};

use super::TuneError;
use super::objective::{Evaluation, Objective};
use super::space::fold;
use super::spec::{Method, Polish, TuneSpec};
use crate::study::design::splitmix64;

/// Evaluates candidates: the study engine behind a tune, or a test double.
pub trait CandidateEvaluator: Sync {
    /// One evaluation per candidate, in order. A candidate is its physical values in the
    /// space's coordinate order; a batch (a swarm's population) is evaluated together so
    /// that all its runs can run in parallel. An `Err` stops the tune (I/O, internal).
    fn evaluate(&self, candidates: &[Vec<f64>]) -> Result<Vec<Evaluation>, TuneError>;
}

/// One evaluation of the history.
#[derive(Debug, Clone, PartialEq)]
pub struct HistoryRow {
    /// Position in the history, from 0.
    pub index: u64,
    /// The start it belongs to, from 0.
    pub start: u32,
    /// 0 for the initial points of the start, then the solver's iteration from 1.
    pub iteration: u64,
    /// Physical values, in the space's coordinate order.
    pub parameters: Vec<f64>,
    /// What the evaluator returned.
    pub evaluation: Evaluation,
    /// The solver's cost (the penalised objective).
    pub cost: f64,
}

/// Why a start (or the tune) stopped.
#[derive(Debug, Clone, PartialEq)]
pub enum StopReason {
    /// Nelder–Mead's simplex costs agree to `sd_tolerance`.
    Converged,
    /// `max_iterations` reached.
    MaxIterations,
    /// The evaluation budget is spent.
    Budget,
    /// The stop rule accepted an evaluation (see [`Tuner::stopping_at`]).
    Reached,
    /// Another termination reported by argmin.
    Solver(String),
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        match self {
            StopReason::Converged => write!(f, "converged (sd of the simplex costs below tolerance)"),
            StopReason::MaxIterations => write!(f, "maximum number of iterations reached"),
            StopReason::Budget => write!(f, "evaluation budget spent"),
            StopReason::Reached => write!(f, "stop rule reached (a requirement violated)"),
            StopReason::Solver(s) => write!(f, "solver stopped: {s}"),
        }
    }
}

/// How one start ended.
#[derive(Debug, Clone, PartialEq)]
pub struct StartOutcome {
    /// Why it stopped.
    pub stop: StopReason,
    /// Evaluations it made (replayed ones included).
    pub evaluations: u64,
}

/// The result of a tune.
#[derive(Debug, Clone, PartialEq)]
pub struct TuneOutcome {
    /// Every evaluation, in order.
    pub history: Vec<HistoryRow>,
    /// Index of the best feasible evaluation (None: no candidate was feasible).
    pub best: Option<usize>,
    /// The starts that ran, in order.
    pub starts: Vec<StartOutcome>,
    /// Why the tune stopped: the budget, or the last start's reason.
    pub stop: StopReason,
}

impl TuneOutcome {
    /// The best feasible evaluation.
    pub fn best_row(&self) -> Option<&HistoryRow> {
        self.best.map(|i| &self.history[i])
    }
}

/// Called with the whole history after every batch evaluated (the checkpoint).
pub type Checkpoint<'a> = dyn FnMut(&[HistoryRow]) -> Result<(), TuneError> + 'a;

/// Accepts the evaluation that ends a search early.
pub type StopRule<'r> = dyn Fn(&HistoryRow) -> bool + 'r;

/// A tune: its validated spec and the evaluator of its candidates.
pub struct Tuner<'a> {
    spec: &'a TuneSpec,
    evaluator: &'a dyn CandidateEvaluator,
    stop: Option<&'a StopRule<'a>>,
}

/// Why the ledger stopped answering.
enum Halt {
    Budget,
    Reached,
    Error(TuneError),
}

/// The history so far: replays the recorded rows, then asks the evaluator.
struct Ledger<'c> {
    rows: Vec<HistoryRow>,
    recorded: std::vec::IntoIter<HistoryRow>,
    halt: Option<Halt>,
    checkpoint: &'c mut Checkpoint<'c>,
}

/// Where in the search a batch is asked for.
#[derive(Clone, Copy)]
struct Position {
    start: u32,
    iteration: u64,
}

impl<'a> Tuner<'a> {
    /// A tune of `spec` whose candidates `evaluator` evaluates.
    pub fn new(spec: &'a TuneSpec, evaluator: &'a dyn CandidateEvaluator) -> Self {
        Tuner { spec, evaluator, stop: None }
    }

    /// End the search after the first batch holding a row that `rule` accepts.
    pub fn stopping_at(self, rule: &'a StopRule<'a>) -> Self {
        Tuner { stop: Some(rule), ..self }
    }

    /// Run the search from `start` (physical values), replaying `recorded` (a history
    /// left by an interrupted run of the same tune; empty for a fresh one) first.
    pub fn run(
        &self,
        start: &[f64],
        recorded: Vec<HistoryRow>,
        checkpoint: &mut Checkpoint<'_>,
    ) -> Result<TuneOutcome, TuneError> {
        let first = self.spec.space.unit(start)?;
        let ledger = RefCell::new(Ledger { rows: Vec::new(), recorded: recorded.into_iter(), halt: None, checkpoint });
        let mut starts = Vec::new();
        for s in 0..self.spec.search.starts {
            let u0 = if s == 0 { first.clone() } else { self.sobol_start(s) };
            let before = ledger.borrow().rows.len();
            let stop = match self.spec.search.method {
                Method::NelderMead { sd_tolerance, initial_step } => {
                    let settings =
                        Polish { sd_tolerance, initial_step, max_iterations: self.spec.search.max_iterations };
                    self.nelder_mead(&ledger, s as u32, &u0, &settings)?
                }
                Method::ParticleSwarm { particles } => self.particle_swarm(&ledger, s as u32, u0, particles)?,
            };
            starts.push(StartOutcome { stop: stop.clone(), evaluations: (ledger.borrow().rows.len() - before) as u64 });
            if matches!(stop, StopReason::Budget | StopReason::Reached) {
                break;
            }
        }
        let stopped =
            matches!(starts.last(), Some(StartOutcome { stop: StopReason::Budget | StopReason::Reached, .. }));
        if let Some(polish) = self.spec.search.polish.filter(|_| !stopped) {
            let (before, best) = {
                let rows = &ledger.borrow().rows;
                (rows.len(), best_feasible(rows, &self.spec.objective).map(|b| rows[b].parameters.clone()))
            };
            if let Some(best) = best {
                let stop =
                    self.nelder_mead(&ledger, self.spec.search.starts as u32, &self.spec.space.unit(&best)?, &polish)?;
                starts.push(StartOutcome { stop, evaluations: (ledger.borrow().rows.len() - before) as u64 });
            }
        }
        let ledger = ledger.into_inner();
        let left = ledger.recorded.len();
        if left > 0 {
            return Err(TuneError::History {
                index: ledger.rows.len() as u64,
                reason: format!("{left} recorded evaluations more than this tune makes"),
            });
        }
        let best = best_feasible(&ledger.rows, &self.spec.objective);
        let stop = starts.last().map_or(StopReason::Budget, |s| s.stop.clone());
        Ok(TuneOutcome { history: ledger.rows, best, starts, stop })
    }

    /// Start s ≥ 1: Sobol point s − 1 of the unit cube.
    fn sobol_start(&self, s: usize) -> Vec<f64> {
        let seed32 = (splitmix64(self.spec.search.seed) >> 32) as u32;
        (0..self.spec.space.dim()).map(|k| f64::from(sobol_burley::sample((s - 1) as u32, k as u32, seed32))).collect()
    }

    fn nelder_mead(
        &self,
        ledger: &RefCell<Ledger>,
        start: u32,
        u0: &[f64],
        settings: &Polish,
    ) -> Result<StopReason, TuneError> {
        let left = self.spec.search.budget - ledger.borrow().rows.len() as u64;
        if left < self.spec.space.dim() as u64 + 1 {
            return Ok(StopReason::Budget);
        }
        let solver = NelderMead::new(initial_simplex(u0, settings.initial_step))
            .with_sd_tolerance(settings.sd_tolerance)
            .map_err(solver_error)?;
        let problem = StartProblem::new(self, ledger, start, true);
        let observer = IterationClock(problem.iteration.clone());
        let result = Executor::new(problem, solver)
            .configure(|s| s.max_iters(settings.max_iterations))
            .add_observer(observer, ObserverMode::Always)
            .run();
        stop_reason(ledger, result.map(|r| r.state.get_termination_reason().cloned()))
    }

    fn particle_swarm(
        &self,
        ledger: &RefCell<Ledger>,
        start: u32,
        u0: Vec<f64>,
        n: usize,
    ) -> Result<StopReason, TuneError> {
        let d = self.spec.space.dim();
        let mut rng =
            Xoshiro256PlusPlus::seed_from_u64(splitmix64(self.spec.search.seed ^ splitmix64(u64::from(start))));
        let positions: Vec<Vec<f64>> =
            std::iter::once(u0).chain((1..n).map(|_| uniform_point(&mut rng, d, 0.0, 1.0))).collect();
        let velocities: Vec<Vec<f64>> = (0..n).map(|_| uniform_point(&mut rng, d, -1.0, 1.0)).collect();
        let problem = StartProblem::new(self, ledger, start, false);
        let Some(costs) = problem.answer(&positions) else {
            return stop_reason(ledger, Ok(None));
        };
        let swarm: Vec<Particle<Vec<f64>, f64>> =
            positions.into_iter().zip(velocities).zip(costs).map(|((p, v), c)| Particle::new(p, c, v)).collect();
        let solver = ParticleSwarm::new((vec![0.0; d], vec![1.0; d]), n).with_rng_generator(rng);
        let observer = IterationClock(problem.iteration.clone());
        let result = Executor::new(problem, solver)
            .configure(|s| s.population(swarm).max_iters(self.spec.search.max_iterations))
            .add_observer(observer, ObserverMode::Always)
            .run();
        stop_reason(ledger, result.map(|r| r.state.get_termination_reason().cloned()))
    }
}

/// The start and the start moved by ±step along each coordinate (inside the cube).
fn initial_simplex(u0: &[f64], step: f64) -> Vec<Vec<f64>> {
    let mut simplex = vec![u0.to_vec()];
    for k in 0..u0.len() {
        let mut p = u0.to_vec();
        p[k] += if u0[k] + step <= 1.0 { step } else { -step };
        simplex.push(p);
    }
    simplex
}

/// Uniform in [lo, hi)ᵈ, 53 random bits per coordinate.
fn uniform_point(rng: &mut Xoshiro256PlusPlus, d: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..d).map(|_| lo + (hi - lo) * ((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)).collect()
}

fn solver_error(e: Error) -> TuneError {
    TuneError::Solver(e.to_string())
}

/// A start's end: a halt of the ledger first (budget, or the evaluator's error), else
/// argmin's outcome.
fn stop_reason(
    ledger: &RefCell<Ledger>,
    result: Result<Option<TerminationReason>, Error>,
) -> Result<StopReason, TuneError> {
    match ledger.borrow_mut().halt.take() {
        Some(Halt::Budget) => Ok(StopReason::Budget),
        Some(Halt::Reached) => Ok(StopReason::Reached),
        Some(Halt::Error(e)) => Err(e),
        None => match result.map_err(solver_error)? {
            Some(TerminationReason::SolverConverged) => Ok(StopReason::Converged),
            Some(TerminationReason::MaxItersReached) => Ok(StopReason::MaxIterations),
            other => Ok(StopReason::Solver(format!("{other:?}"))),
        },
    }
}

/// The feasible row of least cost, the earliest among equals.
pub fn best_feasible(rows: &[HistoryRow], objective: &Objective) -> Option<usize> {
    rows.iter().enumerate().filter(|(_, r)| objective.feasible(&r.evaluation)).fold(
        None,
        |best: Option<usize>, (i, r)| match best {
            Some(b) if rows[b].cost <= r.cost => Some(b),
            _ => Some(i),
        },
    )
}

impl Ledger<'_> {
    /// The costs of `candidates` (physical), replayed or evaluated, recorded at `at`.
    fn obtain(&mut self, tuner: &Tuner, at: Position, candidates: Vec<Vec<f64>>) -> Result<Vec<f64>, Halt> {
        let (n, before) = (candidates.len(), self.rows.len());
        let budget = tuner.spec.search.budget as usize;
        let mut fresh = Vec::new();
        for x in candidates {
            if self.rows.len() + fresh.len() == budget {
                break;
            }
            match self.recorded.next() {
                Some(row) => self.replay(tuner, at, row, x)?,
                None => fresh.push(x),
            }
        }
        if !fresh.is_empty() {
            let evaluations = tuner.evaluator.evaluate(&fresh).map_err(Halt::Error)?;
            if evaluations.len() != fresh.len() {
                let reason = format!("the evaluator returned {} evaluations for {}", evaluations.len(), fresh.len());
                return Err(Halt::Error(TuneError::Solver(reason)));
            }
            for (parameters, evaluation) in fresh.into_iter().zip(evaluations) {
                self.push(tuner, at, parameters, evaluation);
            }
            (self.checkpoint)(&self.rows).map_err(Halt::Error)?;
        }
        if tuner.stop.is_some_and(|rule| self.rows[before..].iter().any(rule)) {
            return Err(Halt::Reached);
        }
        if self.rows.len() - before < n {
            return Err(Halt::Budget);
        }
        Ok(self.rows[before..].iter().map(|r| r.cost).collect())
    }

    fn push(&mut self, tuner: &Tuner, at: Position, parameters: Vec<f64>, evaluation: Evaluation) {
        let cost = tuner.spec.objective.cost(&evaluation);
        let index = self.rows.len() as u64;
        self.rows.push(HistoryRow { index, start: at.start, iteration: at.iteration, parameters, evaluation, cost });
    }

    /// Take a recorded row for candidate `x`, if it is the one this tune asks for.
    fn replay(&mut self, tuner: &Tuner, at: Position, row: HistoryRow, x: Vec<f64>) -> Result<(), Halt> {
        let index = self.rows.len() as u64;
        let same_point =
            row.parameters.len() == x.len() && row.parameters.iter().zip(&x).all(|(a, b)| a.to_bits() == b.to_bits());
        let reason = if row.index != index {
            Some(format!("recorded index {}", row.index))
        } else if (row.start, row.iteration) != (at.start, at.iteration) || !same_point {
            Some(format!(
                "recorded start {} iteration {} at {:?}, this tune asks for start {} iteration {} at {x:?}",
                row.start, row.iteration, row.parameters, at.start, at.iteration
            ))
        } else if tuner.spec.objective.cost(&row.evaluation).to_bits() != row.cost.to_bits() {
            Some(format!("recorded cost {} differs from this tune's objective and penalty", row.cost))
        } else {
            None
        };
        match reason {
            Some(reason) => Err(Halt::Error(TuneError::History { index, reason })),
            None => {
                self.rows.push(row);
                Ok(())
            }
        }
    }
}

/// The cost function of one start, for argmin.
struct StartProblem<'t, 'l, 'c> {
    tuner: &'t Tuner<'t>,
    ledger: &'l RefCell<Ledger<'c>>,
    start: u32,
    /// Nelder–Mead: fold ℝᵈ into the cube.
    fold: bool,
    /// The solver's iteration, kept by [`IterationClock`].
    iteration: Rc<Cell<u64>>,
}

impl<'t, 'l, 'c> StartProblem<'t, 'l, 'c> {
    fn new(tuner: &'t Tuner<'t>, ledger: &'l RefCell<Ledger<'c>>, start: u32, fold: bool) -> Self {
        StartProblem { tuner, ledger, start, fold, iteration: Rc::new(Cell::new(0)) }
    }

    /// The costs of solver points, or None once the ledger has halted.
    fn answer(&self, points: &[impl Borrow<Vec<f64>>]) -> Option<Vec<f64>> {
        let mut ledger = self.ledger.borrow_mut();
        if ledger.halt.is_some() {
            return None;
        }
        let space = &self.tuner.spec.space;
        let candidates = points
            .iter()
            .map(|z| {
                let z = z.borrow();
                if self.fold {
                    space.physical(&z.iter().map(|&v| fold(v)).collect::<Vec<_>>())
                } else {
                    space.physical(z)
                }
            })
            .collect();
        let at = Position { start: self.start, iteration: self.iteration.get() };
        match ledger.obtain(self.tuner, at, candidates) {
            Ok(costs) => Some(costs),
            Err(halt) => {
                ledger.halt = Some(halt);
                None
            }
        }
    }

    /// A halted ledger for argmin: an error, except while the solver is initialising
    /// (argmin's Nelder–Mead unwraps its initial costs): NaN costs then, and the error at
    /// its first iteration.
    fn halted<T>(&self, nan: T) -> Result<T, Error> {
        if self.iteration.get() == 0 { Ok(nan) } else { Err(Error::msg("tune halted")) }
    }
}

impl CostFunction for StartProblem<'_, '_, '_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, z: &Vec<f64>) -> Result<f64, Error> {
        match self.answer(std::slice::from_ref(z)) {
            Some(c) => Ok(c[0]),
            None => self.halted(f64::NAN),
        }
    }

    fn bulk_cost<P>(&self, params: &[P]) -> Result<Vec<f64>, Error>
    where
        P: Borrow<Vec<f64>> + SyncAlias,
        f64: SendAlias,
        Self: SyncAlias,
    {
        match self.answer(params) {
            Some(c) => Ok(c),
            None => self.halted(vec![f64::NAN; params.len()]),
        }
    }
}

/// Observer that keeps a start's iteration number: 0 during the solver's initialisation,
/// k + 1 during its k-th iteration (argmin counts from 0).
struct IterationClock(Rc<Cell<u64>>);

impl<I: State> Observe<I> for IterationClock {
    fn observe_init(&mut self, _name: &str, _state: &I, _kv: &KV) -> Result<(), Error> {
        self.0.set(1);
        Ok(())
    }

    fn observe_iter(&mut self, state: &I, _kv: &KV) -> Result<(), Error> {
        self.0.set(state.get_iter() + 2);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_initial_simplex_steps_back_at_the_upper_face() {
        let s = initial_simplex(&[0.5, 0.95], 0.1);
        assert_eq!(s, vec![vec![0.5, 0.95], vec![0.6, 0.95], vec![0.5, 0.95 - 0.1]]);
    }

    #[test]
    fn uniform_points_are_reproducible_and_in_range() {
        let mut a = Xoshiro256PlusPlus::seed_from_u64(5);
        let mut b = Xoshiro256PlusPlus::seed_from_u64(5);
        let (p, q) = (uniform_point(&mut a, 100, -1.0, 1.0), uniform_point(&mut b, 100, -1.0, 1.0));
        assert_eq!(p, q);
        assert!(p.iter().all(|x| (-1.0..1.0).contains(x)));
    }
}
