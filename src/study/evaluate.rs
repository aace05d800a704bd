//! Executing runs in memory: the one way runs are executed. [`evaluate`] returns the rows
//! of a set of runs; [`for_each_row`] hands each row to a sink as it finishes (the results
//! folder's writer, [`super::runner`], is one such sink; `evaluate` collects into a Vec).
//!
//! Every worker of the rayon pool takes the next 4 × (number of controllers) run ids
//! (ascending) from a shared counter and runs each controller's four in the SIMD lanes of
//! one closed loop where the executor can ([`Executor::run_lanes_prepared`]), else one by
//! one; there is no barrier between runs. Panics inside a run are caught and recorded as
//! status `error`. A run's seed is its scenario's (common random numbers: every
//! controller of a scenario meets the same draws), so every value of a row but its wall
//! time depends only on (study, run_id), whatever the thread count or the set of runs.
//!
//! Each design point is prepared ([`Executor::prepare`]: its resolved document checked
//! and turned into typed values) once per call, by the first worker that needs it, and
//! dropped after the last of its runs in the call: the prepared points held at once are
//! those of the runs in flight, whatever the size of the design.

use std::any::Any;
use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::panic::{self, AssertUnwindSafe};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, Once, OnceLock, PoisonError};
use std::time::Instant;

use super::StudyError;
use super::executor::{Executor, Prepared, RunOutcome, RunStatus};
use super::spec::Study;
use super::store::RunRow;

/// Runs a worker takes per controller at a time: four fill the SIMD lanes of one closed loop.
const BATCH: usize = 4;

/// A rayon pool of `threads` workers (None: rayon's default, the number of CPUs).
pub fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool, StudyError> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        b = b.num_threads(t.max(1));
    }
    b.build().map_err(|e| StudyError::Arg { arg: "--threads".into(), reason: e.to_string() })
}

/// The rows of the runs `run_ids` (any order, each once, below `study.n_runs()`), in
/// run_id order, executed on `pool`.
pub fn evaluate(
    study: &Study,
    exec: &dyn Executor,
    run_ids: &[u64],
    pool: &rayon::ThreadPool,
) -> Result<Vec<RunRow>, StudyError> {
    let mut ids = run_ids.to_vec();
    ids.sort_unstable();
    let mut rows = evaluate_jobs(exec, &[Job { study, run_ids: &ids }], pool)?;
    Ok(rows.pop().expect("one job"))
}

/// A set of runs of one study: the runs `run_ids` (ascending, below `study.n_runs()`).
#[derive(Clone, Copy)]
pub struct Job<'a> {
    /// The study (e.g. one tune candidate's).
    pub study: &'a Study,
    /// Its runs to execute, ascending.
    pub run_ids: &'a [u64],
}

/// The rows of each job, in run_id order, all jobs executed in one parallel call on
/// `pool` (a swarm's population: no worker waits for the last run of one candidate
/// while runs of the next are left).
pub fn evaluate_jobs(
    exec: &dyn Executor,
    jobs: &[Job],
    pool: &rayon::ThreadPool,
) -> Result<Vec<Vec<RunRow>>, StudyError> {
    let rows: Vec<_> = jobs.iter().map(|j| Mutex::new(Vec::with_capacity(j.run_ids.len()))).collect();
    for_each_job_row(exec, jobs, pool, &|job, row| {
        rows[job].lock().unwrap_or_else(PoisonError::into_inner).push(row);
        true
    })?;
    Ok(rows
        .into_iter()
        .map(|r| {
            let mut r = r.into_inner().unwrap_or_else(PoisonError::into_inner);
            r.sort_unstable_by_key(|r| r.run_id);
            r
        })
        .collect())
}

/// Execute the runs `run_ids` (ascending, below `study.n_runs()`) on `pool` and hand each
/// row to `sink` as it finishes (from the workers, in no set order); when `sink` returns
/// false, the workers stop at their next row.
pub fn for_each_row(
    study: &Study,
    exec: &dyn Executor,
    run_ids: &[u64],
    pool: &rayon::ThreadPool,
    sink: &(dyn Fn(RunRow) -> bool + Sync),
) -> Result<(), StudyError> {
    for_each_job_row(exec, &[Job { study, run_ids }], pool, &|_, row| sink(row))
}

/// [`for_each_row`] over several jobs at once: `sink` gets the job's index with each row.
fn for_each_job_row(
    exec: &dyn Executor,
    jobs: &[Job],
    pool: &rayon::ThreadPool,
    sink: &(dyn Fn(usize, RunRow) -> bool + Sync),
) -> Result<(), StudyError> {
    for job in jobs {
        check_run_ids(job.study, job.run_ids)?;
    }
    install_panic_hook();
    let points: Vec<_> = jobs.iter().map(|j| PreparedPoints::new(j.study, exec, j.run_ids)).collect();
    // four runs per controller at a time (paired studies interleave controllers run by
    // run), each controller's four in one batch; a span never crosses jobs
    let spans: Vec<(usize, &[u64])> = jobs
        .iter()
        .enumerate()
        .flat_map(|(j, job)| job.run_ids.chunks(BATCH * job.study.controllers.len()).map(move |ids| (j, ids)))
        .collect();
    let next = AtomicUsize::new(0);
    pool.broadcast(|_| {
        while let Some(&(j, ids)) = spans.get(next.fetch_add(1, Ordering::Relaxed)) {
            if !run_span(jobs[j].study, exec, &points[j], ids, &|row| sink(j, row)) {
                break;
            }
        }
    });
    Ok(())
}

/// Run ids strictly ascending (so each once) and below the study's run count.
fn check_run_ids(study: &Study, run_ids: &[u64]) -> Result<(), StudyError> {
    let arg = |reason: String| Err(StudyError::Arg { arg: "run ids".into(), reason });
    if let Some(w) = run_ids.windows(2).find(|w| w[0] >= w[1]) {
        return arg(format!("run {} comes twice or out of order", w[1]));
    }
    match run_ids.last() {
        Some(&last) if last >= study.n_runs() => {
            arg(format!("run {last} is not a run of the study (it has {} runs)", study.n_runs()))
        }
        _ => Ok(()),
    }
}

/// Execute the runs `ids` (ascending) of one worker's span, each controller's in batches
/// of four, and hand their rows to `sink`; false if `sink` refused one.
fn run_span(
    study: &Study,
    exec: &dyn Executor,
    points: &PreparedPoints,
    ids: &[u64],
    sink: &(dyn Fn(RunRow) -> bool + Sync),
) -> bool {
    let prepared = points.acquire(ids);
    let point = |id: u64| {
        let p = study.run_info(id).design_point;
        prepared.iter().find(|(q, _)| *q == p).and_then(|(_, cell)| cell.get()).expect("acquired")
    };
    let accepted = (0..study.controllers.len()).all(|c| {
        let mine: Vec<(u64, &PreparedPoint)> =
            ids.iter().filter(|&&id| study.run_info(id).controller == c).map(|&id| (id, point(id))).collect();
        mine.chunks(BATCH).all(|batch| execute_batch(study, exec, batch).into_iter().all(sink))
    });
    points.release(ids);
    accepted
}

/// A design point prepared, or the outcome of each of its runs when it could not be.
type PreparedPoint = Result<Prepared, RunOutcome>;

/// A design point's preparation, made by the first worker that asks for it.
type PointCell = Arc<OnceLock<PreparedPoint>>;

/// The prepared design points of one call (see the module docs): each prepared once, by
/// the first worker that needs it (the others wait for it), and dropped after its last run.
struct PreparedPoints<'a> {
    study: &'a Study,
    exec: &'a dyn Executor,
    /// The call's run ids, ascending.
    ids: &'a [u64],
    /// Design point → (its preparation, its runs of the call not yet done).
    live: Mutex<HashMap<u64, (PointCell, usize)>>,
}

impl<'a> PreparedPoints<'a> {
    fn new(study: &'a Study, exec: &'a dyn Executor, ids: &'a [u64]) -> Self {
        Self { study, exec, ids, live: Mutex::new(HashMap::new()) }
    }

    /// The design points of the runs `span` (ascending), prepared.
    fn acquire(&self, span: &[u64]) -> Vec<(u64, PointCell)> {
        let cells: Vec<_> = {
            let mut live = self.live.lock().unwrap_or_else(PoisonError::into_inner);
            design_points(self.study, span)
                .map(|(p, _)| {
                    let entry = live.entry(p).or_insert_with(|| (Arc::default(), self.runs_of(p)));
                    (p, entry.0.clone())
                })
                .collect()
        };
        for (p, cell) in &cells {
            cell.get_or_init(|| prepare_point(self.study, self.exec, *p));
        }
        cells
    }

    /// Count the runs `span` done; drop the design points that have no run left.
    fn release(&self, span: &[u64]) {
        let mut live = self.live.lock().unwrap_or_else(PoisonError::into_inner);
        for (p, n) in design_points(self.study, span) {
            let left = live.get_mut(&p).map_or(0, |e| {
                e.1 -= n;
                e.1
            });
            if left == 0 {
                live.remove(&p);
            }
        }
    }

    /// Runs of design point `p` in the call (design points ascend with run ids).
    fn runs_of(&self, p: u64) -> usize {
        let point_of = |id: &u64| self.study.run_info(*id).design_point;
        self.ids.partition_point(|id| point_of(id) <= p) - self.ids.partition_point(|id| point_of(id) < p)
    }
}

/// The distinct design points of the runs `ids` (ascending), each with its number of runs.
fn design_points(study: &Study, ids: &[u64]) -> impl Iterator<Item = (u64, usize)> {
    ids.chunk_by(|a, b| study.run_info(*a).design_point == study.run_info(*b).design_point)
        .map(|runs| (study.run_info(runs[0]).design_point, runs.len()))
}

/// Prepare design point `p` (panics caught): a document the executor refuses, or a panic,
/// becomes an `error` outcome of each of its runs, with the reason.
fn prepare_point(study: &Study, exec: &dyn Executor, p: u64) -> PreparedPoint {
    let n_m = study.metric_names.len();
    match caught(|| exec.prepare(&study.resolved_doc(p))) {
        Ok(Ok(prepared)) => Ok(prepared),
        Ok(Err(e)) => Err(RunOutcome::failed(RunStatus::Error, None, e.to_string(), n_m)),
        Err(panic) => Err(RunOutcome::failed(RunStatus::Error, None, panic, n_m)),
    }
}

/// Execute one run (panics caught) and build its row.
pub fn execute_run(study: &Study, exec: &dyn Executor, run_id: u64) -> RunRow {
    install_panic_hook();
    let point = prepare_point(study, exec, study.run_info(run_id).design_point);
    execute_one(study, exec, run_id, &point)
}

/// Execute the runs of a batch, four in the SIMD lanes of one closed loop when the
/// executor can (each row's wall time is then a quarter of the batch's), else one by one.
/// The rows are the same either way.
fn execute_batch(study: &Study, exec: &dyn Executor, runs: &[(u64, &PreparedPoint)]) -> Vec<RunRow> {
    if let Ok(batch) = <&[(u64, &PreparedPoint); BATCH]>::try_from(runs)
        && let Some(rows) = execute_lanes(study, exec, batch)
    {
        return rows;
    }
    runs.iter().map(|&(id, point)| execute_one(study, exec, id, point)).collect()
}

/// Four runs in lanes, or None if they cannot share a batch, one panicked or returned rows
/// of the wrong length (then each runs alone, to get its own row).
fn execute_lanes(study: &Study, exec: &dyn Executor, runs: &[(u64, &PreparedPoint); BATCH]) -> Option<Vec<RunRow>> {
    let infos = runs.map(|(id, _)| study.run_info(id));
    let mut prepared = Vec::with_capacity(BATCH);
    for (_, point) in runs {
        prepared.push(point.as_ref().ok()?);
    }
    let lanes = std::array::from_fn(|l| {
        (&**prepared[l] as &dyn Any, study.controllers[infos[l].controller].as_str(), infos[l].seed)
    });
    let t0 = Instant::now();
    let outcomes = caught(|| exec.run_lanes_prepared(&lanes)).ok()??;
    let wall_time_s = t0.elapsed().as_secs_f64() / BATCH as f64;
    let n_m = study.metric_names.len();
    if outcomes.iter().any(|o| o.metrics.len() != n_m) {
        return None;
    }
    Some(runs.iter().zip(outcomes).map(|(&(id, _), o)| row(study, id, o, wall_time_s)).collect())
}

/// Execute one run of a prepared design point (panics caught) and build its row.
fn execute_one(study: &Study, exec: &dyn Executor, run_id: u64, point: &PreparedPoint) -> RunRow {
    let info = study.run_info(run_id);
    let controller = &study.controllers[info.controller];
    let n_m = study.metric_names.len();
    let t0 = Instant::now();
    let res = match point {
        Ok(prepared) => caught(|| exec.run_prepared(&**prepared, controller, info.seed)),
        Err(outcome) => Ok(outcome.clone()),
    };
    let wall_time_s = t0.elapsed().as_secs_f64();
    let outcome = match res {
        Ok(o) if o.metrics.len() == n_m => o,
        // a failure reported as such (e.g. a configuration error found at run time) keeps
        // its status and reason; its metrics are not applicable
        Ok(o) if o.status != RunStatus::Ok && o.fail_reason.is_some() => {
            RunOutcome { metrics: vec![f64::NAN; n_m], ..o }
        }
        Ok(o) => RunOutcome::failed(
            RunStatus::Error,
            None,
            format!("executor returned {} metrics, expected {n_m}", o.metrics.len()),
            n_m,
        ),
        Err(panic) => RunOutcome::failed(RunStatus::Error, None, panic, n_m),
    };
    row(study, run_id, outcome, wall_time_s)
}

/// The row of run `run_id`.
fn row(study: &Study, run_id: u64, outcome: RunOutcome, wall_time_s: f64) -> RunRow {
    let info = study.run_info(run_id);
    RunRow {
        run_id,
        scenario_id: info.scenario_id,
        design_point: info.design_point,
        replicate: info.replicate,
        seed: info.seed,
        controller: info.controller,
        status: outcome.status,
        fail_time_s: outcome.fail_time_s,
        fail_reason: outcome.fail_reason,
        metrics: outcome.metrics,
        wall_time_s,
    }
}

thread_local! {
    static IN_RUN: Cell<bool> = const { Cell::new(false) };
    static LAST_PANIC: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Install (once per process) a panic hook that keeps panics inside runs quiet and
/// remembers their message and location for the `fail_reason` column; other
/// panics go to the previous hook.
pub fn install_panic_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let prev = panic::take_hook();
        panic::set_hook(Box::new(move |info| {
            if IN_RUN.with(|f| f.get()) {
                let msg = payload_message(info.payload());
                let loc = info
                    .location()
                    .map(|l| format!(" at {}:{}:{}", l.file(), l.line(), l.column()))
                    .unwrap_or_default();
                LAST_PANIC.with(|p| *p.borrow_mut() = Some(format!("{msg}{loc}")));
            } else {
                prev(info);
            }
        }));
    });
}

/// `f()`, or the reason of its panic (`panic: <message> at <location>`).
fn caught<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    IN_RUN.with(|flag| flag.set(true));
    let res = panic::catch_unwind(AssertUnwindSafe(f));
    IN_RUN.with(|flag| flag.set(false));
    res.map_err(|payload| {
        let msg = LAST_PANIC.with(|p| p.borrow_mut().take()).unwrap_or_else(|| payload_message(payload.as_ref()));
        format!("panic: {msg}")
    })
}

fn payload_message(p: &(dyn Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_string()
    }
}
