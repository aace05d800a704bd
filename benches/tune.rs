//! Tuner-overhead benchmark (harness = false): `cargo bench --bench tune`.
//!
//! The shipped backstepping tune (`studies/tune_backstepping_2link.toml`: 24 training draws
//! of the S2 family), cut to a 12 s horizon (its pulse at 10 s kept) and to a budget of
//! `--budget` evaluations (default 16), is searched as `detumble tune` searches it:
//! Nelder–Mead, `history.parquet` rewritten after each batch, no validation. Then the same
//! runs — every candidate the tune evaluated as one controller of a single study over the
//! same training draws — go through `run_study` into a results folder, as `detumble run`
//! would run them. Alternating, best of 2 each, on 2 threads. Prints evaluations per second
//! of both, the time per run, and the tuner's overhead (target ≤ 5 %), and the share of
//! runs each executed in SIMD lanes (counted by an executor around the simulator):
//! backstepping candidates run four to a closed loop, as a study's runs do.

use std::any::Any;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use detumble::config_error::ConfigError;
use detumble::study::evaluate::thread_pool;
use detumble::study::executor::Prepared;
use detumble::study::runner::{RunOptions, run_study};
use detumble::study::spec::{Study, set_path};
use detumble::study::{Executor, RunOutcome};
use detumble::tune::evaluator::overrides;
use detumble::tune::file::TuneFile;
use detumble::tune::run::search;

const THREADS: usize = 2;

/// The simulator, counting the runs it executes alone and in lanes.
struct Counting {
    inner: Box<dyn Executor>,
    alone: AtomicUsize,
    in_lanes: AtomicUsize,
}

impl Counting {
    /// (runs alone, runs in lanes) since the last call.
    fn take(&self) -> (usize, usize) {
        (self.alone.swap(0, Ordering::Relaxed), self.in_lanes.swap(0, Ordering::Relaxed))
    }
}

impl Executor for Counting {
    fn validate(&self, doc: &toml::Table) -> Result<(), ConfigError> {
        self.inner.validate(doc)
    }
    fn infeasible_controllers(
        &self,
        doc: &toml::Table,
    ) -> Result<std::collections::BTreeMap<String, ConfigError>, ConfigError> {
        self.inner.infeasible_controllers(doc)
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
        self.inner.prepare(doc)
    }
    fn run_prepared(&self, prepared: &dyn Any, controller: &str, scenario_seed: u64) -> RunOutcome {
        self.alone.fetch_add(1, Ordering::Relaxed);
        self.inner.run_prepared(prepared, controller, scenario_seed)
    }
    fn run_lanes_prepared(&self, runs: &[(&dyn Any, &str, u64); 4]) -> Option<[RunOutcome; 4]> {
        let outcomes = self.inner.run_lanes_prepared(runs)?;
        self.in_lanes.fetch_add(4, Ordering::Relaxed);
        Some(outcomes)
    }
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("detumble-bench-tune-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// The shipped backstepping tune, 12 s long, with `budget` evaluations.
fn tune_text(budget: u64) -> String {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/studies/tune_backstepping_2link.toml"))
        .expect("the shipped tune file");
    let cut =
        text.replace("duration_s = 20.0", "duration_s = 12.0").replace("budget = 250", &format!("budget = {budget}"));
    assert_ne!(cut, text, "the tune file's horizon or budget moved: update the bench");
    cut
}

/// A study of the training draws with one controller per candidate `xs`.
fn candidates_study(file: &TuneFile, xs: &[Vec<f64>], exec: &dyn Executor) -> Study {
    let name = file.controller_name();
    let mut doc: toml::Table = toml::from_str(&file.training.text).unwrap();
    let original = doc["controllers"][name].clone();
    let names: Vec<String> = (0..xs.len()).map(|i| format!("c{i:03}")).collect();
    let controllers: toml::Table = names.iter().map(|n| (n.clone(), original.clone())).collect();
    doc.insert("controllers".into(), toml::Value::Table(controllers));
    for (x, to) in xs.iter().zip(&names) {
        for (path, value) in overrides(&file.spec.space, &file.training.base, x, name, to) {
            set_path(&mut doc, &path, value);
        }
    }
    Study::load(&toml::to_string(&doc).unwrap(), exec).expect("the candidates' study loads")
}

/// Seconds of a tune's search into `out`, and its candidates.
fn time_tune(file: &TuneFile, exec: &Counting, out: &Path) -> (f64, Vec<Vec<f64>>) {
    let _ = std::fs::remove_dir_all(out);
    let pool = thread_pool(Some(THREADS)).unwrap();
    let t0 = Instant::now();
    let (outcome, _) = search(file, exec, out, &pool, &mut |_| {}).expect("the tune runs");
    let secs = t0.elapsed().as_secs_f64();
    (secs, outcome.history.into_iter().map(|r| r.parameters).collect())
}

/// Seconds of `run_study` of `study` into `out`.
fn time_run(study: &Study, exec: &Counting, out: &Path) -> f64 {
    let _ = std::fs::remove_dir_all(out);
    let opts = RunOptions { threads: Some(THREADS), ..RunOptions::default() };
    let t0 = Instant::now();
    let r = run_study(study, exec, out, &opts).expect("the runs run");
    assert_eq!(r.executed, study.n_runs());
    t0.elapsed().as_secs_f64()
}

fn lanes_share((alone, in_lanes): (usize, usize)) -> f64 {
    100.0 * in_lanes as f64 / (alone + in_lanes).max(1) as f64
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let budget = args.iter().position(|a| a == "--budget").map_or(16, |i| args[i + 1].parse().unwrap());
    let (file, inner) = TuneFile::load(&tune_text(budget)).expect("the cut tune file loads");
    let exec = Counting { inner, alone: AtomicUsize::new(0), in_lanes: AtomicUsize::new(0) };
    let (tune_dir, run_dir) = (tmpdir("tune"), tmpdir("run"));

    let (mut tune_s, candidates) = time_tune(&file, &exec, &tune_dir);
    let tune_lanes = exec.take();
    let study = candidates_study(&file, &candidates, &exec);
    let mut run_s = time_run(&study, &exec, &run_dir);
    let run_lanes = exec.take();
    tune_s = tune_s.min(time_tune(&file, &exec, &tune_dir).0);
    run_s = run_s.min(time_run(&study, &exec, &run_dir));

    let (n, runs) = (candidates.len() as f64, study.n_runs() as f64);
    println!(
        "tune of {} ({} training runs of 12 s per candidate, {} threads, best of 2):",
        file.controller_name(),
        study.n_runs() / candidates.len() as u64,
        THREADS
    );
    println!(
        "  tune search:  {n:.0} evaluations in {tune_s:.2} s = {:.2} evaluations/s, {:.1} ms per run; {:.0} % of runs in lanes",
        n / tune_s,
        1e3 * tune_s / runs,
        lanes_share(tune_lanes)
    );
    println!(
        "  detumble run: the same {runs:.0} runs in {run_s:.2} s = {:.2} candidates/s, {:.1} ms per run; {:.0} % of runs in lanes",
        n / run_s,
        1e3 * run_s / runs,
        lanes_share(run_lanes)
    );
    println!("  tuner overhead: {:+.1} % (target ≤ 5 %)", 100.0 * (tune_s / run_s - 1.0));
    let _ = std::fs::remove_dir_all(&tune_dir);
    let _ = std::fs::remove_dir_all(&run_dir);
}
