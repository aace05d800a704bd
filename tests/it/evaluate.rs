//! The study engine in memory: `evaluate` gives, bit for bit, the rows that `run` writes
//! (any thread count, any subset in any order, SIMD lanes included), catches panics,
//! runs a candidate's overrides, and prepares each design point once, not once per run.

use crate::common::{Rng, tmp};

use std::any::Any;
use std::sync::atomic::{AtomicUsize, Ordering};

use detumble::config_error::ConfigError;
use detumble::study::evaluate::{Job, evaluate, evaluate_jobs, thread_pool};
use detumble::study::executor::Prepared;
use detumble::study::mock::MockExecutor;
use detumble::study::runner::{RunOptions, run_study};
use detumble::study::simulator::SimExecutor;
use detumble::study::spec::Study;
use detumble::study::store::{ResultsFolder, RunRow, Shard, canonical_rows};
use detumble::study::{Executor, RunOutcome, RunStatus, StudyError};

/// 2 ε × 5 random noise amplitudes = 10 design points × 3 replicates × 2 controllers = 60
/// runs; a worker's span (4 scenarios) straddles design points.
const MOCK: &str = r#"
[study]
name = "evaluate"
seed = 11
replicates = 3
design = "random"
samples = 5

[[study.factors]]
path = "plant.eps"
values = [0.0, 0.5]

[[study.factors]]
path = "scenario.noise.amplitude_n_m"
uniform = { low = 0.0, high = 0.5 }

[plant]
kind = "mock"
omega_rad_s = 2.0
zeta = 0.05
eps = 0.0
panic_at = 0

[scenario]
duration_s = 0.5
dt_s = 0.001

[scenario.noise]
amplitude_n_m = 0.1

[controllers.stiff]
kp = 16.0
kd = 8.0
u_max_n_m = 60.0

[controllers.weak]
kp = 4.0
kd = 1.0

[metrics]
band_rad = 0.05
"#;

/// The paired 2-link study of `lanes.rs` (40 runs of 2 s; backstepping runs share lanes).
const PAIRED: &str = include_str!("../data/sim_paired_short.toml");

/// A row as a string, floats as their bits, without the wall time.
fn key(r: &RunRow) -> String {
    let bits = |x: f64| format!("{:016x}", x.to_bits());
    let metrics: Vec<String> = r.metrics.iter().map(|&m| bits(m)).collect();
    format!(
        "{} {} {} {} {} {} {} {:?} {:?} {}",
        r.run_id,
        r.scenario_id,
        r.design_point,
        r.replicate,
        r.seed,
        r.controller,
        r.status,
        r.fail_time_s.map(bits),
        r.fail_reason,
        metrics.join(",")
    )
}

/// `rows` written into a fresh results folder `dir`, read back as `canonical_rows` reads a run's folder.
fn canonical(study: &Study, rows: &[RunRow], dir: &std::path::Path) -> Vec<(u64, String)> {
    let (folder, _) = ResultsFolder::open(dir, study, Shard::ALL).expect("opens");
    folder.write_chunk(study, rows).expect("writes");
    canonical_rows(dir).expect("reads")
}

fn all_runs(study: &Study) -> Vec<u64> {
    (0..study.n_runs()).collect()
}

fn eval(study: &Study, exec: &dyn Executor, ids: &[u64], threads: usize) -> Vec<RunRow> {
    evaluate(study, exec, ids, &thread_pool(Some(threads)).unwrap()).expect("evaluates")
}

/// An executor around another that counts what the engine asks of it and can panic while
/// preparing the design points of one ε.
struct Counting {
    inner: Box<dyn Executor>,
    prepares: AtomicUsize,
    runs: AtomicUsize,
    lane_batches: AtomicUsize,
    panic_at_eps: Option<f64>,
}

impl Counting {
    fn new(inner: Box<dyn Executor>) -> Self {
        Self {
            inner,
            prepares: AtomicUsize::new(0),
            runs: AtomicUsize::new(0),
            lane_batches: AtomicUsize::new(0),
            panic_at_eps: None,
        }
    }
}

impl Executor for Counting {
    fn validate(&self, doc: &toml::Table) -> Result<(), ConfigError> {
        self.inner.validate(doc)
    }
    fn controllers(&self, doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        self.inner.controllers(doc)
    }
    fn metric_names(&self, doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        self.inner.metric_names(doc)
    }
    fn run(&self, doc: &toml::Table, controller: &str, scenario_seed: u64) -> RunOutcome {
        self.inner.run(doc, controller, scenario_seed)
    }
    fn prepare(&self, doc: &toml::Table) -> Result<Prepared, ConfigError> {
        self.prepares.fetch_add(1, Ordering::Relaxed);
        let eps = doc["plant"]["eps"].as_float();
        if eps.is_some() && eps == self.panic_at_eps {
            panic!("preparing eps = {eps:?}");
        }
        self.inner.prepare(doc)
    }
    fn run_prepared(&self, prepared: &dyn Any, controller: &str, scenario_seed: u64) -> RunOutcome {
        self.runs.fetch_add(1, Ordering::Relaxed);
        self.inner.run_prepared(prepared, controller, scenario_seed)
    }
    fn run_lanes_prepared(&self, runs: &[(&dyn Any, &str, u64); 4]) -> Option<[RunOutcome; 4]> {
        let outcomes = self.inner.run_lanes_prepared(runs)?;
        self.lane_batches.fetch_add(1, Ordering::Relaxed);
        Some(outcomes)
    }
}

#[test]
fn evaluate_gives_the_rows_run_writes_for_any_thread_count_and_subset() {
    let dir = tmp("evaluate", "mock");
    let study = Study::load(MOCK, &MockExecutor).unwrap();
    assert_eq!(study.n_runs(), 60);
    let opts = RunOptions { threads: Some(2), ..RunOptions::default() };
    run_study(&study, &MockExecutor, &dir.join("run"), &opts).expect("runs");
    let written = canonical_rows(&dir.join("run")).unwrap();
    let full = eval(&study, &MockExecutor, &all_runs(&study), 1);
    assert!(full.iter().map(|r| r.run_id).eq(0..60), "rows in run_id order");
    assert!(full.iter().any(|r| r.metrics.iter().any(|m| *m != 0.0)));
    assert_eq!(canonical(&study, &full, &dir.join("one")), written, "1 thread differs from run");
    let two = eval(&study, &MockExecutor, &all_runs(&study), 2);
    assert_eq!(canonical(&study, &two, &dir.join("two")), written, "2 threads differ from run");
    // a subset in a shuffled order: the same rows as in the full evaluation
    let mut rng = Rng(5);
    let mut subset: Vec<u64> = (0..60).filter(|_| rng.next() < 0.0).collect();
    assert!(subset.len() > 10 && subset.len() < 50);
    for i in (1..subset.len()).rev() {
        let j = ((rng.next() + 1.0) / 2.0 * (i + 1) as f64) as usize;
        subset.swap(i, j.min(i));
    }
    let mut sorted = subset.clone();
    sorted.sort();
    for threads in [1, 2] {
        let rows = eval(&study, &MockExecutor, &subset, threads);
        assert!(rows.iter().map(|r| r.run_id).eq(sorted.iter().copied()), "rows in run_id order");
        for r in &rows {
            assert_eq!(key(r), key(&full[r.run_id as usize]), "run {} in a subset", r.run_id);
        }
    }
}

#[test]
fn evaluate_runs_lanes_with_the_rows_of_run() {
    let dir = tmp("evaluate", "lanes");
    let study = Study::load(PAIRED, &SimExecutor).unwrap();
    let opts = RunOptions { threads: Some(2), ..RunOptions::default() };
    run_study(&study, &SimExecutor, &dir.join("run"), &opts).expect("runs");
    let exec = Counting::new(Box::new(SimExecutor));
    let rows = eval(&study, &exec, &all_runs(&study), 2);
    assert_eq!(canonical(&study, &rows, &dir.join("eval")), canonical_rows(&dir.join("run")).unwrap());
    // 20 backstepping runs: 5 batches of 4 in lanes; the 20 H∞ runs one by one
    assert_eq!(exec.lane_batches.load(Ordering::Relaxed), 5, "backstepping runs did not share lanes");
    assert_eq!(exec.runs.load(Ordering::Relaxed), 20);
    assert_eq!(exec.prepares.load(Ordering::Relaxed), 10, "one preparation per design point");
}

#[test]
fn preparing_happens_once_per_design_point() {
    let study = Study::load(MOCK, &MockExecutor).unwrap();
    for threads in [1, 2] {
        let exec = Counting::new(Box::new(MockExecutor));
        eval(&study, &exec, &all_runs(&study), threads);
        assert_eq!(exec.runs.load(Ordering::Relaxed), 60);
        assert_eq!(exec.prepares.load(Ordering::Relaxed), 10, "{threads} threads: not once per design point");
    }
    // runs of design points 1 and 4 only (6 runs each), in any order
    let exec = Counting::new(Box::new(MockExecutor));
    let ids: Vec<u64> = (24..30).chain(6..12).collect();
    eval(&study, &exec, &ids, 2);
    assert_eq!(exec.prepares.load(Ordering::Relaxed), 2);
    // through the results folder too
    let dir = tmp("evaluate", "prepare");
    let exec = Counting::new(Box::new(MockExecutor));
    run_study(&study, &exec, &dir.join("run"), &RunOptions { threads: Some(2), ..RunOptions::default() }).unwrap();
    assert_eq!(exec.prepares.load(Ordering::Relaxed), 10);
}

#[test]
fn a_panic_in_a_run_or_while_preparing_gives_error_rows() {
    let text = MOCK.replacen("[plant]", "[[study.factors]]\npath = \"plant.panic_at\"\nvalues = [0, 1]\n\n[plant]", 1);
    let study = Study::load(&text, &MockExecutor).unwrap();
    let rows = eval(&study, &MockExecutor, &all_runs(&study), 2);
    assert_eq!(rows.len(), 120);
    for r in &rows {
        let panics = study.design.point(r.design_point)[2] == 1.0;
        if panics {
            assert_eq!(r.status, RunStatus::Error);
            let reason = r.fail_reason.as_deref().unwrap();
            assert!(reason.starts_with("panic: mock plant: panic_at = 1 (deliberate test panic) at "), "{reason}");
            assert!(r.metrics.iter().all(|m| m.is_nan()));
        } else {
            assert_eq!(r.status, RunStatus::Ok, "run {}: {:?}", r.run_id, r.fail_reason);
        }
    }
    // a panic while preparing: every run of those design points, and only those
    let mut exec = Counting::new(Box::new(MockExecutor));
    exec.panic_at_eps = Some(0.5);
    let rows = eval(&study, &exec, &all_runs(&study), 2);
    let panicked: Vec<&RunRow> =
        rows.iter().filter(|r| r.fail_reason.as_deref().is_some_and(|s| s.contains("preparing eps"))).collect();
    assert_eq!(panicked.len(), 60);
    for r in panicked {
        assert_eq!((r.status, study.design.point(r.design_point)[0]), (RunStatus::Error, 0.5));
        assert!(r.fail_reason.as_deref().unwrap().starts_with("panic: preparing eps = Some(0.5)"), "{r:?}");
    }
}

#[test]
fn a_candidate_differs_exactly_where_its_override_matters() {
    let study = Study::load(MOCK, &MockExecutor).unwrap();
    let candidate = study.with_overrides(&[("controllers.weak.kp", toml::Value::Float(9.0))]).unwrap();
    assert_ne!(candidate.hash, study.hash);
    assert_eq!(candidate.base["controllers"]["weak"]["kp"].as_float(), Some(9.0));
    assert_eq!(study.base["controllers"]["weak"]["kp"].as_float(), Some(4.0), "the study is untouched");
    // the candidate's text loads back as the candidate
    let reloaded = Study::load(&candidate.text, &MockExecutor).unwrap();
    assert_eq!(reloaded.hash, candidate.hash);
    assert_eq!(reloaded.base, candidate.base);
    let (base, cand) =
        (eval(&study, &MockExecutor, &all_runs(&study), 2), eval(&candidate, &MockExecutor, &all_runs(&study), 2));
    let weak = study.controllers.iter().position(|c| c == "weak").unwrap();
    for (b, c) in base.iter().zip(&cand) {
        assert_eq!(c.status, RunStatus::Ok);
        if b.controller == weak {
            assert!(b.metrics.iter().zip(&c.metrics).any(|(x, y)| x != y), "run {}: kp ignored", b.run_id);
        } else {
            assert_eq!(key(b), key(c), "run {}: another controller changed", b.run_id);
        }
    }
    // a key that does not exist is the executor's to refuse, when preparing
    let typo = study.with_overrides(&[("controllers.weak.kpp", toml::Value::Float(9.0))]).unwrap();
    let rows = eval(&typo, &MockExecutor, &[0, 1], 1);
    assert!(rows.iter().all(|r| r.status == RunStatus::Error));
    assert!(rows[0].fail_reason.as_deref().unwrap().starts_with("controllers.weak: unknown field `kpp`"), "{rows:?}");
}

#[test]
fn several_candidates_in_one_call_give_each_its_own_rows() {
    // a swarm's population: the candidates' runs share the workers of one call, and each
    // candidate gets exactly the rows it gets alone (wall time aside)
    let study = Study::load(MOCK, &MockExecutor).unwrap();
    let kp = |v: f64| study.with_overrides(&[("controllers.weak.kp", toml::Value::Float(v))]).unwrap();
    let candidates = [kp(1.0), kp(9.0), kp(3.0)];
    let subsets: [Vec<u64>; 3] = [all_runs(&study), vec![0, 7, 8, 59], (10..40).collect()];
    let jobs: Vec<Job> = candidates.iter().zip(&subsets).map(|(study, ids)| Job { study, run_ids: ids }).collect();
    for threads in [1, 2] {
        let together = evaluate_jobs(&MockExecutor, &jobs, &thread_pool(Some(threads)).unwrap()).unwrap();
        assert_eq!(together.len(), 3);
        for ((study, ids), rows) in candidates.iter().zip(&subsets).zip(&together) {
            let alone = eval(study, &MockExecutor, ids, 1);
            assert_eq!(rows.iter().map(key).collect::<Vec<_>>(), alone.iter().map(key).collect::<Vec<_>>());
        }
    }
    // and they are not the same candidate twice
    let all = all_runs(&study);
    let pair = [Job { study: &candidates[0], run_ids: &all }, Job { study: &candidates[1], run_ids: &all }];
    let pair = evaluate_jobs(&MockExecutor, &pair, &thread_pool(Some(2)).unwrap()).unwrap();
    assert!(pair[0].iter().zip(&pair[1]).any(|(a, b)| key(a) != key(b)));
}

#[test]
fn an_override_outside_the_controllers_or_on_a_swept_path_is_refused() {
    let text =
        MOCK.replacen("[plant]", "[[study.factors]]\npath = \"controllers.weak.kd\"\nvalues = [1.0]\n\n[plant]", 1);
    let study = Study::load(&text, &MockExecutor).unwrap();
    let refused = |path: &str| match study.with_overrides(&[(path, toml::Value::Float(1.0))]) {
        Err(StudyError::Config(e)) => (e.key, e.reason),
        other => panic!("{path}: not refused: {:?}", other.map(|s| s.hash)),
    };
    let (key, reason) = refused("plant.eps");
    assert_eq!(key, "plant.eps");
    assert!(reason.contains("controllers.<name>.<key> with <name> one of stiff, weak"), "{reason}");
    assert_eq!(refused("controllers.strong.kp").0, "controllers.strong.kp");
    let (key, reason) = refused("controllers.weak.kd");
    assert_eq!(
        (key.as_str(), reason.as_str()),
        ("controllers.weak.kd", "swept by study.factors[2]: a candidate cannot set it")
    );
    let (key, reason) = refused("controllers.weak.observer.l1");
    assert_eq!(
        (key.as_str(), reason.as_str()),
        ("controllers.weak.observer.l1", "no table `controllers.weak.observer` in the study file")
    );
}

#[test]
fn run_ids_twice_or_outside_the_study_are_refused() {
    let study = Study::load(MOCK, &MockExecutor).unwrap();
    let pool = thread_pool(Some(1)).unwrap();
    for ids in [vec![3, 1, 3], vec![0, 60]] {
        match evaluate(&study, &MockExecutor, &ids, &pool) {
            Err(StudyError::Arg { arg, .. }) => assert_eq!(arg, "run ids"),
            other => panic!("{ids:?} accepted: {other:?}"),
        }
    }
}
