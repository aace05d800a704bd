//! The tuning core on a deterministic test evaluator with known optima: the same code
//! path as a tune over the study engine (spec → search → objective → history), with the
//! per-run metric values synthesised from a test function.

use std::collections::BTreeMap;
use std::sync::Mutex;

use detumble::tune::TuneError;
use detumble::tune::history::{HistoryLayout, read_history, write_history};
use detumble::tune::objective::{Evaluation, Objective, RunValues, Status};
use detumble::tune::search::{CandidateEvaluator, HistoryRow, StopReason, TuneOutcome, Tuner};
use detumble::tune::spec::{Slot, TuneSpec};
use rayon::prelude::*;

/// Per-run factors of the synthetic cost: mean 1, so that every statistic of
/// f(x)·wᵢ is f(x)·stat(w) and the optimum of f is the tune's.
const RUN_FACTORS: [f64; 8] = [0.6, 1.4, 0.9, 1.1, 0.8, 1.2, 0.95, 1.05];

/// The two-parameter test space: a = coordinate 0, b = coordinate 1.
fn parameters(scale: &str, a: (f64, f64), b: (f64, f64)) -> String {
    format!(
        r#"
[[tune.parameters]]
path = "controllers.t.a"
lower = {}
upper = {}
scale = "{scale}"

[[tune.parameters]]
path = "controllers.t.b"
lower = {}
upper = {}
scale = "{scale}"
"#,
        a.0, a.1, b.0, b.1
    )
}

const MEAN_COST: &str = r#"
[[tune.objective]]
metric = "cost"
statistic = "mean"
"#;

fn resolve(path: &str) -> Result<Slot, String> {
    match path {
        "controllers.t.a" | "controllers.t.b" => Ok(Slot::Number),
        "controllers.t.w" => Ok(Slot::Matrix { n: 2 }),
        _ => Err(format!("unknown parameter path \"{path}\"")),
    }
}

fn parse(text: &str) -> Result<TuneSpec, detumble::config_error::ConfigError> {
    let doc: toml::Table = toml::from_str(text).expect("test TOML");
    let metrics = ["cost".to_string(), "peak".to_string()];
    TuneSpec::from_value(&doc["tune"], &resolve, &metrics)
}

fn spec(text: &str) -> TuneSpec {
    parse(text).unwrap_or_else(|e| panic!("{e}"))
}

/// Quadratic bowl in log space, optimum (2, 0.05).
fn log_bowl(x: &[f64]) -> f64 {
    (x[0] / 2.0).ln().powi(2) + (x[1] / 0.05).ln().powi(2)
}

/// Rosenbrock's function, optimum (1, 1).
fn rosenbrock(x: &[f64]) -> f64 {
    (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2)
}

/// The test evaluator: runs whose metric `cost` is f(x)·wᵢ and `peak` is 1/b; a design
/// with a > `buildable_a` cannot be built (like γ below its bound). It records every
/// candidate asked for, and fails (like a killed process) once `fail_after` are asked.
struct Synthetic {
    f: fn(&[f64]) -> f64,
    objective: Objective,
    buildable_a: f64,
    fail_after: Option<usize>,
    asked: Mutex<Vec<Vec<f64>>>,
}

impl Synthetic {
    fn new(f: fn(&[f64]) -> f64, spec: &TuneSpec) -> Self {
        Synthetic {
            f,
            objective: spec.objective.clone(),
            buildable_a: f64::INFINITY,
            fail_after: None,
            asked: Mutex::default(),
        }
    }

    fn asked(&self) -> Vec<Vec<f64>> {
        self.asked.lock().unwrap().clone()
    }

    fn one(&self, x: &[f64]) -> Evaluation {
        let runs = RUN_FACTORS.len() as u64;
        // A deterministic stand-in for the wall time: a function of the candidate.
        let wall_time_s = 1e-3 * x[0];
        if x[0] > self.buildable_a {
            return Evaluation::infeasible(
                format!("a must be ≤ {} (got {})", self.buildable_a, x[0]),
                runs,
                wall_time_s,
            );
        }
        let fx = (self.f)(x);
        let metrics = BTreeMap::from([
            ("cost".to_string(), RUN_FACTORS.iter().map(|w| fx * w).collect()),
            ("peak".to_string(), vec![1.0 / x[1]; RUN_FACTORS.len()]),
        ]);
        self.objective.evaluate(&RunValues { ok: vec![true; RUN_FACTORS.len()], metrics }, wall_time_s)
    }
}

impl CandidateEvaluator for Synthetic {
    fn evaluate(&self, candidates: &[Vec<f64>]) -> Result<Vec<Evaluation>, TuneError> {
        let mut asked = self.asked.lock().unwrap();
        if self.fail_after.is_some_and(|k| asked.len() + candidates.len() > k) {
            return Err(TuneError::Solver("killed".into()));
        }
        asked.extend_from_slice(candidates);
        drop(asked);
        Ok(candidates.par_iter().map(|x| self.one(x)).collect())
    }
}

fn tune(spec: &TuneSpec, evaluator: &Synthetic, start: &[f64]) -> TuneOutcome {
    Tuner::new(spec, evaluator).run(start, Vec::new(), &mut |_| Ok(())).unwrap_or_else(|e| panic!("{e}"))
}

fn relative_error(x: &[f64], optimum: &[f64]) -> f64 {
    x.iter().zip(optimum).map(|(a, b)| ((a - b) / b).abs()).fold(0.0, f64::max)
}

fn best(outcome: &TuneOutcome) -> &HistoryRow {
    outcome.best_row().expect("a feasible best")
}

/// Outcomes compared bit for bit (Debug prints the shortest round-trip form of every f64;
/// NaN ≠ NaN under `==`).
fn fingerprint(outcome: &TuneOutcome) -> String {
    format!("{outcome:?}")
}

fn nelder_mead(budget: u64, starts: usize) -> String {
    format!(
        "[tune.search]\nmethod = \"nelder-mead\"\nbudget = {budget}\nstarts = {starts}\nseed = 3\nsd_tolerance = 1e-15\n"
    )
}

fn particle_swarm(particles: usize, iterations: u64) -> String {
    let budget = particles as u64 * (iterations + 1);
    format!(
        "[tune.search]\nmethod = \"particle-swarm\"\nbudget = {budget}\nseed = 11\nparticles = {particles}\nmax_iterations = {iterations}\n"
    )
}

#[test]
fn nelder_mead_reaches_the_log_bowl_optimum_to_1e_6() {
    let s = spec(&(parameters("log", (1e-2, 1e2), (1e-2, 1e2)) + MEAN_COST + &nelder_mead(2000, 1)));
    let out = tune(&s, &Synthetic::new(log_bowl, &s), &[1.0, 1.0]);
    let err = relative_error(&best(&out).parameters, &[2.0, 0.05]);
    assert!(err < 1e-6, "relative error {err:e}, best {:?}, stop {}", best(&out).parameters, out.stop);
    assert_eq!(out.stop, StopReason::Converged);
}

#[test]
fn particle_swarm_reaches_the_log_bowl_optimum_to_1e_3() {
    let s = spec(&(parameters("log", (1e-2, 1e2), (1e-2, 1e2)) + MEAN_COST + &particle_swarm(30, 150)));
    let out = tune(&s, &Synthetic::new(log_bowl, &s), &[1.0, 1.0]);
    let err = relative_error(&best(&out).parameters, &[2.0, 0.05]);
    assert!(err < 1e-3, "relative error {err:e}, best {:?}", best(&out).parameters);
    assert_eq!(out.stop, StopReason::MaxIterations);
    assert_eq!(out.history.len(), 30 * 151);
}

#[test]
fn nelder_mead_reaches_the_rosenbrock_optimum_to_1e_6() {
    let s = spec(&(parameters("linear", (-2.0, 2.0), (-1.0, 3.0)) + MEAN_COST + &nelder_mead(5000, 1)));
    let out = tune(&s, &Synthetic::new(rosenbrock, &s), &[-1.2, 1.0]);
    let err = relative_error(&best(&out).parameters, &[1.0, 1.0]);
    assert!(err < 1e-6, "relative error {err:e}, best {:?}, stop {}", best(&out).parameters, out.stop);
}

#[test]
fn particle_swarm_reaches_the_rosenbrock_optimum_to_1e_3() {
    let s = spec(&(parameters("linear", (-2.0, 2.0), (-1.0, 3.0)) + MEAN_COST + &particle_swarm(40, 400)));
    let out = tune(&s, &Synthetic::new(rosenbrock, &s), &[-1.2, 1.0]);
    let err = relative_error(&best(&out).parameters, &[1.0, 1.0]);
    assert!(err < 1e-3, "relative error {err:e}, best {:?}", best(&out).parameters);
}

/// The log bowl's optimum (2, 0.05) lies where designs cannot be built (a > 1.5) and
/// where the constraint max(peak) = 1/b ≤ 10 is violated (b < 0.1): the tune must end
/// on (1.5, 0.1), though it evaluated infeasible candidates and violating ones of
/// smaller objective.
#[test]
fn an_infeasible_region_is_penalised_and_never_returned() {
    let constraint = "[[tune.constraints]]\nmetric = \"peak\"\nstatistic = \"max\"\nupper = 10.0\n";
    for search in [nelder_mead(3000, 3), particle_swarm(30, 200)] {
        let s = spec(&(parameters("log", (1e-2, 1e2), (1e-2, 1e2)) + MEAN_COST + constraint + &search));
        let evaluator = Synthetic { buildable_a: 1.5, ..Synthetic::new(log_bowl, &s) };
        let out = tune(&s, &evaluator, &[1.0, 1.0]);
        let b = best(&out);
        assert!(s.objective.feasible(&b.evaluation));
        assert!(relative_error(&b.parameters, &[1.5, 0.1]) < 1e-3, "{search}: best {:?}", b.parameters);
        let infeasible = out.history.iter().filter(|r| matches!(r.evaluation.status, Status::Infeasible { .. }));
        assert!(infeasible.clone().count() > 0, "{search}: no infeasible candidate was tried");
        assert!(infeasible.clone().all(|r| r.cost > b.cost && r.cost.is_finite()));
        let better_but_violating = out
            .history
            .iter()
            .filter(|r| r.evaluation.status == Status::Scored && r.evaluation.objective < b.evaluation.objective)
            .count();
        assert!(better_but_violating > 0, "{search}: the constraint was never active");
    }
}

/// A tune killed after k evaluations (its evaluator fails; the checkpoint holds what was
/// evaluated) and rerun from `history.parquet` asks for exactly the evaluations it lacks
/// and ends as the uninterrupted tune: same history, best and stop.
fn check_resume(s: &TuneSpec, start: &[f64], kills: &[usize]) {
    let dir = tempdir();
    let layout = HistoryLayout::of(s);
    let full_evaluator = Synthetic::new(log_bowl, s);
    let full = tune(s, &full_evaluator, start);
    assert_eq!(full_evaluator.asked().len(), full.history.len());
    for &k in kills {
        let path = dir.join(format!("history-{k}.parquet"));
        let killed = Synthetic { fail_after: Some(k), ..Synthetic::new(log_bowl, s) };
        let mut checkpoint = |rows: &[HistoryRow]| write_history(&path, &layout, rows);
        let result = Tuner::new(s, &killed).run(start, Vec::new(), &mut checkpoint);
        if k < full.history.len() {
            assert!(matches!(result, Err(TuneError::Solver(_))), "k = {k}");
        }
        // Killed in its first batch, a tune leaves no history.
        let recorded = if path.exists() { read_history(&path, &layout).unwrap() } else { Vec::new() };
        assert_eq!(recorded.len(), killed.asked().len(), "k = {k}: the checkpoint lost evaluations");
        let rerun = Synthetic::new(log_bowl, s);
        let mut checkpoint = |rows: &[HistoryRow]| write_history(&path, &layout, rows);
        let resumed = Tuner::new(s, &rerun).run(start, recorded.clone(), &mut checkpoint).unwrap();
        assert_eq!(fingerprint(&resumed), fingerprint(&full), "k = {k}");
        let expected: Vec<Vec<f64>> = full.history[recorded.len()..].iter().map(|r| r.parameters.clone()).collect();
        assert_eq!(rerun.asked(), expected, "k = {k}: a resumed tune asked again or skipped");
        let on_disk = read_history(&path, &layout).unwrap();
        assert_eq!(format!("{on_disk:?}"), format!("{:?}", full.history), "k = {k}");
    }
}

#[test]
fn nelder_mead_resumes_after_the_first_a_middle_and_the_last_evaluation() {
    let s = spec(&(parameters("log", (1e-2, 1e2), (1e-2, 1e2)) + MEAN_COST + &nelder_mead(150, 2)));
    let n = tune(&s, &Synthetic::new(log_bowl, &s), &[1.0, 1.0]).history.len();
    assert_eq!(n, 150, "the budget should end the second start");
    check_resume(&s, &[1.0, 1.0], &[1, n / 2, n]);
}

#[test]
fn particle_swarm_resumes_mid_tune_and_after_its_last_batch() {
    // 10 particles, budget 95: the last iteration is cut to 5 evaluations.
    let text = parameters("log", (1e-2, 1e2), (1e-2, 1e2))
        + MEAN_COST
        + "[tune.search]\nmethod = \"particle-swarm\"\nbudget = 95\nseed = 2\nparticles = 10\nstarts = 2\n";
    let s = spec(&text);
    let out = tune(&s, &Synthetic::new(log_bowl, &s), &[1.0, 1.0]);
    assert_eq!((out.history.len(), out.stop.clone()), (95, StopReason::Budget));
    check_resume(&s, &[1.0, 1.0], &[1, 47, 95]);
}

#[test]
fn a_recorded_history_of_another_tune_is_refused() {
    let s = spec(&(parameters("log", (1e-2, 1e2), (1e-2, 1e2)) + MEAN_COST + &nelder_mead(20, 1)));
    let recorded = tune(&s, &Synthetic::new(log_bowl, &s), &[1.0, 1.0]).history;
    let evaluator = Synthetic::new(log_bowl, &s);
    let e = Tuner::new(&s, &evaluator).run(&[1.5, 1.0], recorded.clone(), &mut |_| Ok(())).unwrap_err();
    assert!(matches!(e, TuneError::History { index: 0, .. }), "{e}");
    assert_eq!(e.exit_code(), 4);
    assert!(evaluator.asked().is_empty());
    let path = tempdir().join("history.parquet");
    write_history(&path, &HistoryLayout::of(&s), &recorded).unwrap();
    let one_parameter =
        HistoryLayout { parameters: vec!["controllers.t.a".into()], constraints: vec![], problem: String::new() };
    assert!(matches!(read_history(&path, &one_parameter), Err(TuneError::History { .. })));
}

#[test]
fn the_history_round_trips_bit_for_bit_with_every_status() {
    let constraint = "[[tune.constraints]]\nmetric = \"peak\"\nstatistic = \"quantile\"\nq = 0.9\nupper = 10.0\n";
    let s = spec(&(parameters("log", (1e-2, 1e2), (1e-2, 1e2)) + MEAN_COST + constraint + &particle_swarm(10, 3)));
    let evaluator = Synthetic {
        buildable_a: 1.0,
        f: |x| if x[1] > 10.0 { f64::NAN } else { log_bowl(x) },
        ..Synthetic::new(log_bowl, &s)
    };
    let out = tune(&s, &evaluator, &[0.5, 1.0]);
    let statuses: Vec<&str> = out.history.iter().map(|r| r.evaluation.status.label()).collect();
    for status in ["ok", "infeasible", "failed"] {
        assert!(statuses.contains(&status), "no {status} row in {statuses:?}");
    }
    let dir = tempdir();
    let path = dir.join("history.parquet");
    let layout = HistoryLayout::of(&s);
    assert_eq!(layout.parameters, vec!["controllers.t.a", "controllers.t.b"]);
    assert_eq!(layout.constraints, vec!["q0.9(peak)"]);
    write_history(&path, &layout, &out.history).unwrap();
    assert_eq!(format!("{:?}", read_history(&path, &layout).unwrap()), format!("{:?}", out.history));
    let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(leftovers, vec!["history.parquet"], "a temporary file was left");
}

#[test]
fn one_and_two_threads_give_the_same_tune() {
    let s = spec(&(parameters("log", (1e-2, 1e2), (1e-2, 1e2)) + MEAN_COST + &particle_swarm(16, 20)));
    let on = |threads| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| fingerprint(&tune(&s, &Synthetic::new(log_bowl, &s), &[1.0, 1.0])))
    };
    assert_eq!(on(1), on(2));
}

#[test]
fn a_malformed_tune_is_refused_naming_the_key() {
    let bowl = parameters("log", (1e-2, 1e2), (1e-2, 1e2));
    let search = nelder_mead(100, 1);
    let cases = [
        (parameters("linear", (1.0, 2.0), (3.0, 3.0)) + MEAN_COST + &search, "tune.parameters[1].lower", "< upper"),
        (parameters("log", (0.0, 2.0), (1.0, 3.0)) + MEAN_COST + &search, "tune.parameters[0].lower", "> 0"),
        (
            bowl.clone() + MEAN_COST.replace("mean", "median").as_str() + &search,
            "tune.objective[0].statistic",
            "median",
        ),
        (bowl.clone() + MEAN_COST + &nelder_mead(0, 1), "tune.search.budget", "≥ 1"),
        (
            bowl.clone() + MEAN_COST.replace("\"mean\"", "\"quantile\"\nq = 1.5").as_str() + &search,
            "tune.objective[0].q",
            "(0, 1)",
        ),
        (
            bowl.clone() + MEAN_COST.replace("\"mean\"", "\"cvar\"\nalpha = 0").as_str() + &search,
            "tune.objective[0].alpha",
            "(0, 1)",
        ),
        (
            bowl.replace("controllers.t.b", "controllers.t.z") + MEAN_COST + &search,
            "tune.parameters[1].path",
            "unknown",
        ),
        (
            bowl.clone() + MEAN_COST.replace("\"cost\"", "\"costs\"").as_str() + &search,
            "tune.objective[0].metric",
            "costs",
        ),
        (bowl.clone() + MEAN_COST + &search.replace("budget", "budgets"), "tune.search.budgets", "unknown field"),
        (bowl.replace("controllers.t.b", "controllers.t.w") + MEAN_COST + &search, "tune.parameters[1].form", "matrix"),
    ];
    for (text, key, reason) in cases {
        let e = parse(&text).expect_err(key);
        assert_eq!(e.key, key, "{e}");
        assert!(e.reason.contains(reason), "{e}");
        assert_eq!(TuneError::from(e).exit_code(), 2);
    }
}

#[test]
fn a_start_outside_the_box_is_refused_before_any_evaluation() {
    let s = spec(&(parameters("log", (1e-2, 1e2), (1e-2, 1e2)) + MEAN_COST + &nelder_mead(100, 1)));
    let evaluator = Synthetic::new(log_bowl, &s);
    let e = Tuner::new(&s, &evaluator).run(&[1.0, 500.0], Vec::new(), &mut |_| Ok(())).unwrap_err();
    assert!(matches!(&e, TuneError::Config(c) if c.key == "tune.parameters[1]"), "{e}");
    assert!(evaluator.asked().is_empty());
}

fn tempdir() -> std::path::PathBuf {
    static N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("detumble-tune-core-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
