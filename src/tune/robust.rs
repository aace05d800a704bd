//! Robust (minimax) tuning, `[tune.robust]`: a tune alternated with a worst-case search
//! over the training study's scenario box, growing a set of worst-case scenarios (as
//! MATLAB's `systune` does with its "worst-case" loop). Round r = 0, 1, …:
//! 1. tune over the training set plus the worst-case scenarios found so far, J the largest
//!    of the sets' ([`super::objective::Objective::evaluate_sets`]; the constraints and the
//!    failure rate over all their runs), from the previous round's best (round 0 is the
//!    plain tune);
//! 2. search the box for the worst case of that best ([`WorstCase`], `metric` maximised,
//!    `budget` evaluations);
//! 3. if it beats the set's worst (the largest `metric` of the best's runs on the set) by
//!    more than `tolerance`, or breaks the controller, add it and go on; else stop.
//!
//! It stops after `rounds` rounds at most (the last round's worst case is then reported
//! but not tuned against). Every search resumes from its own `history.parquet`: in
//! `round-<r>/` the tune's, in `round-<r>/worst_case/` the worst-case search's (with its
//! `worst.toml` and `worst_case.json`), so a killed robust tune rerun with the same
//! command replays the rounds it finished and repeats no evaluation.

use std::path::Path;

use super::TuneError;
use super::checkpoint::search_over;
use super::file::TuneFile;
use super::objective::RunValues;
use super::search::{HistoryRow, TuneOutcome};
use super::spec::Robust;
use super::worst_case::{WorstCaseReport, search_into, write_outputs};
use crate::study::Executor;
use crate::study::spec::{Study, derived_name};

/// What a tune reports while it runs.
pub enum Progress<'a> {
    /// The history of the current round's search (a plain tune has one round, 0), after
    /// each evaluated batch.
    Evaluations {
        /// The round, from 0.
        round: u32,
        /// Its history so far.
        rows: &'a [HistoryRow],
    },
    /// A robust tune's round has finished.
    Round(&'a Round),
}

/// One round of a robust tune.
#[derive(Debug, Clone)]
pub struct Round {
    /// From 0.
    pub round: u32,
    /// The round's tune.
    pub tune: TuneOutcome,
    /// Its evaluations replayed from an earlier run.
    pub replayed: usize,
    /// Worst-case scenarios in the round's set (the training set aside).
    pub scenarios: usize,
    /// The largest `metric` of the best's ok runs on the round's set.
    pub set_worst: f64,
    /// The worst-case search of the round's best (None: the tune found no feasible
    /// candidate, so there was nothing to search).
    pub worst_case: Option<WorstCaseReport>,
    /// The worst case's `metric` (None: not scored, e.g. it broke the controller).
    pub found: Option<f64>,
    /// Whether the worst case breaks the controller (a run not ok).
    pub breaks: bool,
    /// found − set_worst (+∞ when it breaks the controller).
    pub gap: f64,
    /// The worst case's factor values, in the box's coordinate order.
    pub scenario: Vec<f64>,
    /// Whether it joined the set of the next round.
    pub added: bool,
}

/// What a robust tune found.
#[derive(Debug, Clone)]
pub struct RobustOutcome {
    /// The rounds, in order (the last one's best is the result).
    pub rounds: Vec<Round>,
    /// Every worst-case scenario found (the last round's included), as studies.
    pub found: Vec<Study>,
    /// The box's coordinate names (the factors' paths).
    pub factors: Vec<String>,
    /// Why the rounds stopped.
    pub stop: String,
}

impl RobustOutcome {
    /// The last round's tune.
    pub fn last(&self) -> &TuneOutcome {
        &self.rounds.last().expect("a robust tune has a round").tune
    }

    /// The plain tune's best (round 0's).
    pub fn plain_best(&self) -> Option<&HistoryRow> {
        self.rounds[0].tune.best_row()
    }
}

/// The largest `metric` among the ok runs of `sets` (−∞ when none is ok).
pub fn largest(sets: &[RunValues], metric: &str) -> f64 {
    sets.iter()
        .flat_map(|s| s.ok.iter().zip(&s.metrics[metric]).filter(|(ok, _)| **ok).map(|(_, v)| *v))
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Run the rounds of `robust` into `out` on `pool`.
pub fn run_rounds(
    file: &TuneFile,
    robust: &Robust,
    exec: &dyn Executor,
    out: &Path,
    pool: &rayon::ThreadPool,
    progress: &mut dyn FnMut(Progress),
) -> Result<RobustOutcome, TuneError> {
    let (mut set, mut found, mut rounds) = (Vec::<Study>::new(), Vec::new(), Vec::new());
    let mut start = file.start.clone();
    let factors = file.worst_case(robust, &start, 0)?.spec.space.coordinate_names();
    let stop = loop {
        let r = rounds.len() as u32;
        let dir = out.join(format!("round-{r}"));
        let evaluator = file.evaluator(exec, pool).with_scenarios(&set);
        let n_set = set.len();
        let hashes: Vec<&str> = set.iter().map(|s| s.hash.as_str()).collect();
        let problem = format!(
            "robust round {r} of {} on study {} with worst cases [{}]",
            file.controller_name(),
            file.training.hash,
            hashes.join(", ")
        );
        let (tune, replayed) = search_over(&file.spec, &evaluator, problem, &dir, &start, &mut |rows| {
            progress(Progress::Evaluations { round: r, rows })
        })?;
        let Some(best) = tune.best_row().map(|b| b.parameters.clone()) else {
            rounds.push(Round::without_best(r, tune, replayed, n_set));
            progress(Progress::Round(&rounds[r as usize]));
            break format!("round {r} found no feasible candidate");
        };
        let runs =
            evaluator.runs(&best)?.map_err(|reason| TuneError::Solver(format!("best of round {r}: {reason}")))?;
        let set_worst = largest(&runs, &robust.metric);
        let problem = file.worst_case(robust, &best, r)?;
        let (outcome, wc_replayed) = search_into(&problem, exec, &dir.join("worst_case"), pool, &mut |_| {})?;
        let worst = problem.worst(&outcome.history);
        let report = WorstCaseReport { worst, outcome, replayed: wc_replayed, sobol: Vec::new(), sobol_worst: None };
        write_outputs(&problem, &report, &dir.join("worst_case"))?;
        let Some(w) = worst.map(|w| &report.outcome.history[w]) else {
            rounds.push(Round { worst_case: Some(report), ..Round::without_best(r, tune, replayed, n_set) });
            progress(Progress::Round(&rounds[r as usize]));
            break format!("round {r}: no scenario of the box was scored");
        };
        let (value, breaks) = (problem.value(&w.evaluation), problem.breaks(&w.evaluation));
        let gap = if breaks { f64::INFINITY } else { value.map_or(f64::INFINITY, |v| v - set_worst) };
        let name = derived_name(&file.training.section.name, &format!("worst_case_round_{r}"));
        let scenario = Study::load(&problem.scenario_text(&w.parameters, Some(&name))?, exec)?;
        let converged = gap <= robust.tolerance;
        let added = !converged && r + 1 < robust.rounds;
        let parameters = w.parameters.clone();
        found.push(scenario.clone());
        if added {
            set.push(scenario);
        }
        rounds.push(Round {
            round: r,
            tune,
            replayed,
            scenarios: n_set,
            set_worst,
            found: value,
            breaks,
            gap,
            scenario: parameters,
            added,
            worst_case: Some(report),
        });
        progress(Progress::Round(&rounds[r as usize]));
        start = best;
        if converged {
            break format!("round {r}: the worst case beats the set's worst by {gap} ≤ tolerance {}", robust.tolerance);
        }
        if !added {
            break format!("{} rounds done (the last worst case beats the set's worst by {gap})", robust.rounds);
        }
    };
    Ok(RobustOutcome { rounds, found, factors, stop })
}

impl Round {
    /// A round whose tune found no feasible best.
    fn without_best(round: u32, tune: TuneOutcome, replayed: usize, scenarios: usize) -> Round {
        Round {
            round,
            tune,
            replayed,
            scenarios,
            set_worst: f64::NAN,
            worst_case: None,
            found: None,
            breaks: false,
            gap: f64::NAN,
            scenario: Vec::new(),
            added: false,
        }
    }
}

/// The worst of a design over a set of scenario studies: the largest `metric` of its ok
/// runs there and its failed runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetWorst {
    /// The largest `metric` among the ok runs (−∞: none ok).
    pub value: f64,
    /// Runs that did not end ok.
    pub failed_runs: u64,
}

/// The worst of the candidate `x` over `scenarios` (it must be buildable).
pub fn worst_over(
    file: &TuneFile,
    robust: &Robust,
    exec: &dyn Executor,
    pool: &rayon::ThreadPool,
    scenarios: &[Study],
    x: &[f64],
) -> Result<SetWorst, TuneError> {
    let evaluator = file.evaluator(exec, pool).with_scenarios(scenarios);
    let runs = evaluator.runs(x)?.map_err(|reason| TuneError::Solver(format!("candidate {x:?}: {reason}")))?;
    let found = &runs[1..];
    let failed_runs = found.iter().flat_map(|s| &s.ok).filter(|ok| !**ok).count() as u64;
    Ok(SetWorst { value: largest(found, &robust.metric), failed_runs })
}
