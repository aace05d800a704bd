//! Running a study: the runs of one shard, in parallel (rayon, four runs per task,
//! no threads inside a run), streamed to Parquet chunks.
//!
//! Every worker of the rayon pool takes the next 4 × (number of controllers) pending run
//! ids (ascending) from a shared counter, runs each controller's four (in the SIMD lanes
//! of one closed loop where the executor can) and sends the rows through a bounded
//! channel; there is no barrier between runs. A writer thread puts the rows back in run_id order (the
//! window is bounded by the channel), writes a chunk every `chunk_rows` rows or
//! `flush_interval`, and moves the progress bar in batches, so at most about two
//! chunks of rows are ever held in memory. Every value of a
//! row depends only on (study, run_id): the rows are the same for any thread count,
//! any sharding and any interruption/resume. A panic inside a run is caught and
//! recorded as status `error`.

use std::cell::{Cell, RefCell};
use std::collections::BTreeMap;
use std::panic::{self, AssertUnwindSafe};
use std::path::Path;
use std::sync::Once;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use super::StudyError;
use super::executor::{Executor, RunOutcome, RunStatus};
use super::spec::Study;
use super::store::{ResultsFolder, RunRow, Shard};

/// How to run a study.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Worker threads (None: rayon's default, the number of CPUs).
    pub threads: Option<usize>,
    /// Which runs this process takes.
    pub shard: Shard,
    /// Rows per Parquet chunk at most (default 2048).
    pub chunk_rows: usize,
    /// Write a chunk at least this often when runs are slow (default 30 s).
    pub flush_interval: Duration,
    /// Progress bar (the CLI's; hidden when stderr is not a terminal).
    pub progress: Option<indicatif::ProgressBar>,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            threads: None,
            shard: Shard::ALL,
            chunk_rows: 2048,
            flush_interval: Duration::from_secs(30),
            progress: None,
        }
    }
}

/// What a call of [`run_study`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    /// Runs of the study in this shard.
    pub runs_in_shard: u64,
    /// Of those, already in the folder before this call.
    pub already_done: u64,
    /// Runs executed by this call.
    pub executed: u64,
    /// Runs of the shard (old and new) with a status other than ok.
    pub failed: u64,
    /// Wall time of this call.
    pub elapsed: Duration,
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

fn payload_message(p: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_string()
    }
}

/// Runs a worker takes at a time: four fill the SIMD lanes of one closed loop.
const BATCH: usize = 4;

/// Execute the runs `run_ids` (panics caught) and build their rows: four in the SIMD
/// lanes of one closed loop when the executor can (each row's wall time is then a
/// quarter of the batch's), else one by one. The rows are the same either way.
pub fn execute_runs(study: &Study, exec: &dyn Executor, run_ids: &[u64]) -> Vec<RunRow> {
    if let Ok(ids) = <&[u64; BATCH]>::try_from(run_ids) {
        let infos = ids.map(|id| study.run_info(id));
        let docs = infos.each_ref().map(|i| study.resolved_doc(i.design_point));
        let runs = std::array::from_fn(|l| (&docs[l], study.controllers[infos[l].controller].as_str(), infos[l].seed));
        let n_m = study.metric_names.len();
        let t0 = Instant::now();
        IN_RUN.with(|f| f.set(true));
        let res = panic::catch_unwind(AssertUnwindSafe(|| exec.run_lanes(&runs)));
        IN_RUN.with(|f| f.set(false));
        let wall_time_s = t0.elapsed().as_secs_f64() / BATCH as f64;
        // a panic or a wrong row length: one by one, so that each run gets its own row
        match res {
            Ok(Some(outcomes)) if outcomes.iter().all(|o| o.metrics.len() == n_m) => {
                return ids.iter().zip(outcomes).map(|(&id, o)| row(study, id, o, wall_time_s)).collect();
            }
            Err(_) => drop(LAST_PANIC.with(|p| p.borrow_mut().take())),
            Ok(_) => {}
        }
    }
    run_ids.iter().map(|&id| execute_run(study, exec, id)).collect()
}

/// Execute one run (panics caught) and build its row.
pub fn execute_run(study: &Study, exec: &dyn Executor, run_id: u64) -> RunRow {
    let info = study.run_info(run_id);
    let doc = study.resolved_doc(info.design_point);
    let controller = &study.controllers[info.controller];
    let n_m = study.metric_names.len();
    let t0 = Instant::now();
    IN_RUN.with(|f| f.set(true));
    let res = panic::catch_unwind(AssertUnwindSafe(|| exec.run(&doc, controller, info.seed)));
    IN_RUN.with(|f| f.set(false));
    let wall_time_s = t0.elapsed().as_secs_f64();
    let outcome = match res {
        Ok(o) if o.metrics.len() == n_m => o,
        Ok(o) => RunOutcome::failed(
            RunStatus::Error,
            None,
            format!("executor returned {} metrics, expected {n_m}", o.metrics.len()),
            n_m,
        ),
        Err(payload) => {
            let msg = LAST_PANIC.with(|p| p.borrow_mut().take()).unwrap_or_else(|| payload_message(payload.as_ref()));
            RunOutcome::failed(RunStatus::Error, None, format!("panic: {msg}"), n_m)
        }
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

/// Run the runs of `opts.shard` not yet in `out` (creating or resuming the folder).
pub fn run_study(study: &Study, exec: &dyn Executor, out: &Path, opts: &RunOptions) -> Result<RunReport, StudyError> {
    install_panic_hook();
    let t0 = Instant::now();
    let shard = opts.shard;
    let (folder, state) = ResultsFolder::open(out, study, shard)?;
    let n_runs = study.n_runs();
    let runs_in_shard = shard.count(n_runs);
    let pending: Vec<u64> =
        (shard.k..n_runs).step_by(shard.n as usize).filter(|&id| !state.done[id as usize]).collect();
    let already_done = runs_in_shard - pending.len() as u64;
    let failed_before = state.failed.iter().filter(|&&id| shard.contains(id)).count() as u64;
    drop(state);
    let pool = {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(t) = opts.threads {
            b = b.num_threads(t.max(1));
        }
        b.build().map_err(|e| StudyError::Arg { arg: "--threads".into(), reason: e.to_string() })?
    };
    if let Some(bar) = &opts.progress {
        bar.set_length(runs_in_shard);
        bar.set_position(already_done);
        bar.reset_eta();
    }
    let chunk_rows = opts.chunk_rows.max(1);
    let flush_interval = opts.flush_interval;
    folder.write_progress(runs_in_shard, already_done, failed_before, pending.is_empty())?;

    // Workers pull the next pending run from a shared counter (no batch barriers) and
    // send (position, row) through a bounded channel; the writer puts rows back in
    // run_id order (the window is bounded by the channel), cuts chunks and moves the bar.
    let next = AtomicUsize::new(0);
    let cap = chunk_rows.clamp(64, 4096);
    let (tx, rx) = mpsc::sync_channel::<(usize, RunRow)>(cap);
    let result = std::thread::scope(|s| {
        let folder = &folder;
        let progress = opts.progress.clone();
        let writer = s.spawn(move || -> Result<(u64, u64), StudyError> {
            let mut buf: Vec<RunRow> = Vec::with_capacity(chunk_rows);
            let mut reorder: BTreeMap<usize, RunRow> = BTreeMap::new();
            let mut expect = 0usize;
            let (mut written, mut failed) = (already_done, failed_before);
            let mut last_flush = Instant::now();
            let (mut bar_pending, mut last_bar) = (0u64, Instant::now());
            let flush = |buf: &mut Vec<RunRow>,
                         written: &mut u64,
                         failed: &mut u64,
                         complete: bool|
             -> Result<(), StudyError> {
                if !buf.is_empty() {
                    folder.write_chunk(study, buf)?;
                    *written += buf.len() as u64;
                    *failed += buf.iter().filter(|r| r.status != RunStatus::Ok).count() as u64;
                    buf.clear();
                }
                folder.write_progress(runs_in_shard, *written, *failed, complete)
            };
            loop {
                let wait = flush_interval.saturating_sub(last_flush.elapsed()).max(Duration::from_millis(10));
                match rx.recv_timeout(wait) {
                    Ok((i, row)) => {
                        reorder.insert(i, row);
                        while let Some(r) = reorder.remove(&expect) {
                            expect += 1;
                            bar_pending += 1;
                            buf.push(r);
                            if buf.len() >= chunk_rows {
                                flush(&mut buf, &mut written, &mut failed, false)?;
                                last_flush = Instant::now();
                            }
                        }
                    }
                    Err(mpsc::RecvTimeoutError::Timeout) => {}
                    Err(mpsc::RecvTimeoutError::Disconnected) => break,
                }
                if !buf.is_empty() && last_flush.elapsed() >= flush_interval {
                    flush(&mut buf, &mut written, &mut failed, false)?;
                    last_flush = Instant::now();
                }
                if bar_pending > 0 && (bar_pending >= 256 || last_bar.elapsed() >= Duration::from_millis(100)) {
                    if let Some(bar) = &progress {
                        bar.inc(bar_pending);
                    }
                    bar_pending = 0;
                    last_bar = Instant::now();
                }
            }
            if !reorder.is_empty() {
                return Err(StudyError::Parquet {
                    path: folder.root.clone(),
                    msg: format!("{} rows lost their predecessor (a worker died)", reorder.len()),
                });
            }
            if let Some(bar) = &progress {
                bar.inc(bar_pending);
            }
            let complete = written + buf.len() as u64 == runs_in_shard;
            flush(&mut buf, &mut written, &mut failed, complete)?;
            Ok((written, failed))
        });
        let pending = &pending;
        let next = &next;
        let tx = tx; // owned here, dropped after the workers so that the writer ends
        pool.broadcast(|_| {
            let tx = tx.clone();
            // four runs per controller at a time (paired studies interleave controllers
            // run by run), each controller's four in one batch
            let span = BATCH * study.controllers.len();
            'runs: loop {
                let i = next.fetch_add(span, Ordering::Relaxed);
                if i >= pending.len() {
                    break;
                }
                let positions: Vec<usize> = (i..(i + span).min(pending.len())).collect();
                for c in 0..study.controllers.len() {
                    let mine: Vec<usize> =
                        positions.iter().copied().filter(|&p| study.run_info(pending[p]).controller == c).collect();
                    for batch in mine.chunks(BATCH) {
                        let ids: Vec<u64> = batch.iter().map(|&p| pending[p]).collect();
                        for (&p, row) in batch.iter().zip(execute_runs(study, exec, &ids)) {
                            if tx.send((p, row)).is_err() {
                                break 'runs; // the writer stopped on an error
                            }
                        }
                    }
                }
            }
        });
        drop(tx);
        writer.join().unwrap_or_else(|_| {
            Err(StudyError::Parquet { path: out.to_path_buf(), msg: "writer thread panicked".into() })
        })
    });
    let (written, failed) = result?;
    if let Some(bar) = &opts.progress {
        bar.finish();
    }
    debug_assert_eq!(written, runs_in_shard);
    Ok(RunReport { runs_in_shard, already_done, executed: pending.len() as u64, failed, elapsed: t0.elapsed() })
}
