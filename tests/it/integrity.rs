//! A results folder can be trusted: one writer per run set, the row set checked against
//! the manifest (missing, duplicate, damaged, foreign chunks), repaired by `run`, no
//! temporary files after a full disk, prompt chunks, logs in batch, capped threads, and
//! run-time failures reported as themselves. Drives the `detumble` binary on the mock plant.

use crate::common::{bin, detumble, tmp};

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use detumble::study::evaluate::execute_run;
use detumble::study::spec::Study;
use detumble::study::store::{canonical_rows, chunk_files};
use detumble::study::{Executor, RunOutcome, RunStatus, executor_for};

/// A mock study: `runs` runs of one controller, each `steps` Euler steps of 10 µs, or
/// 1000 steps where `slow` is false for it (`slow_first`: only run 0 has `steps`).
fn study_text(name: &str, runs: usize, steps: u64, slow_first: bool) -> String {
    let long = steps as f64 * 1e-5;
    let durations: Vec<String> =
        (0..runs).map(|i| if !slow_first || i == 0 { format!("{long}") } else { "0.01".into() }).collect();
    format!(
        "[study]\nname = \"{name}\"\nseed = 3\nreplicates = 1\n\n[[study.factors]]\npath = \"scenario.duration_s\"\nvalues = [{}]\n\n\
         [plant]\nkind = \"mock\"\nomega_rad_s = 2.0\n\n[scenario]\nduration_s = 1.0\ndt_s = 1e-5\n\n\
         [controllers.pd]\nkp = 4.0\nkd = 2.0\n\n[metrics]\nband_rad = 0.05\n",
        durations.join(", ")
    )
}

/// Write a study file into `dir`.
fn study_file(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("study.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// 200 fast runs.
fn fast_study(dir: &Path) -> PathBuf {
    study_file(dir, &study_text("fast", 200, 1000, false))
}

fn run(study: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut a = vec!["run", study.to_str().unwrap(), "--out", out.to_str().unwrap()];
    a.extend_from_slice(extra);
    detumble(&a)
}

fn spawn_run(study: &Path, out: &Path, extra: &[&str]) -> Child {
    Command::new(bin())
        .args(["run", study.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn summarize(out: &Path) -> Output {
    detumble(&["summarize", out.to_str().unwrap()])
}

fn code(o: &Output) -> i32 {
    o.status.code().expect("exit code")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Wait until `cond` holds (panics after 20 s).
fn wait_for(what: &str, cond: impl Fn() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(t0.elapsed() < Duration::from_secs(20), "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The PID written in a shard's lock file, once there.
fn lock_pid(out: &Path, shard: &str) -> String {
    std::fs::read_to_string(out.join("runs").join(shard).join("_lock")).unwrap_or_default().trim().to_string()
}

fn chunks_of(out: &Path, shard: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> =
        chunk_files(out).unwrap().into_iter().filter(|p| p.to_string_lossy().contains(shard)).collect();
    v.sort();
    v
}

#[test]
fn a_second_writer_of_the_same_runs_is_refused_naming_the_holders_pid() {
    let d = tmp("integrity", "lock");
    let s = study_file(&d, &study_text("slow", 8, 40_000_000 / 8, false));
    let out = d.join("res");
    let first = spawn_run(&s, &out, &["--threads", "1"]);
    let pid = first.id().to_string();
    wait_for("the first writer's lock", || lock_pid(&out, "shard-0-of-1") == pid);
    for shard in [None, Some("0/2"), Some("1/2")] {
        let extra: Vec<&str> = shard.map(|k| vec!["--shard", k]).unwrap_or_default();
        let o = run(&s, &out, &extra);
        assert_eq!(code(&o), 4, "{shard:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(&format!("PID {pid}")), "{shard:?}: {}", stderr(&o));
    }
    let o = first.wait_with_output().unwrap();
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(canonical_rows(&out).unwrap().iter().map(|r| r.0).collect::<Vec<_>>(), (0..8).collect::<Vec<_>>());

    // shards of one layout run side by side; a shard of another layout that shares runs does not
    let out = d.join("sharded");
    let a = spawn_run(&s, &out, &["--threads", "1", "--shard", "0/2"]);
    let a_pid = a.id().to_string();
    wait_for("shard 0/2's lock", || lock_pid(&out, "shard-0-of-2") == a_pid);
    let b = spawn_run(&s, &out, &["--threads", "1", "--shard", "1/2"]);
    let b_pid = b.id().to_string();
    wait_for("shard 1/2's lock", || lock_pid(&out, "shard-1-of-2") == b_pid);
    for other in ["0/4", "2/4", "0/1"] {
        let o = run(&s, &out, &["--shard", other]);
        assert_eq!(code(&o), 4, "{other} beside 0/2: {}", stderr(&o));
        assert!(stderr(&o).contains(&format!("PID {a_pid}")), "{}", stderr(&o));
    }
    // a killed writer leaves its lock file, not its lock
    let mut a = a;
    assert!(a.try_wait().unwrap().is_none(), "shard 0/2 ended too soon for the test");
    a.kill().unwrap();
    a.wait().unwrap();
    let o = b.wait_with_output().unwrap();
    assert_eq!(code(&o), 0, "1/2 beside 0/2: {}", stderr(&o));
    let o = run(&s, &out, &["--shard", "0/2"]);
    assert_eq!(code(&o), 0, "after SIGKILL: {}", stderr(&o));
    assert_eq!(canonical_rows(&out).unwrap().len(), 8);
}

#[test]
fn summarize_states_missing_runs_and_run_reruns_them() {
    let d = tmp("integrity", "missing");
    let s = fast_study(&d);
    let out = d.join("res");
    assert_eq!(code(&run(&s, &out, &["--chunk-rows", "50", "--threads", "1"])), 0);
    let want = canonical_rows(&out).unwrap();
    let chunks = chunks_of(&out, "shard-0-of-1");
    assert_eq!(chunks.len(), 4, "{chunks:?}");
    std::fs::remove_file(&chunks[1]).unwrap();
    let o = summarize(&out);
    assert_eq!(code(&o), 3, "{}", stderr(&o));
    assert!(stderr(&o).contains("incomplete: 150 of 200 runs"), "{}", stderr(&o));
    let md = std::fs::read_to_string(out.join("summary/summary.md")).unwrap();
    assert!(md.contains("incomplete: 150 of 200 runs"), "{md}");
    let o = run(&s, &out, &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(canonical_rows(&out).unwrap() == want, "rerun rows = first rows");
    let o = summarize(&out);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(!std::fs::read_to_string(out.join("summary/summary.md")).unwrap().contains("incomplete"));
}

#[test]
fn summarize_refuses_duplicate_and_foreign_rows_and_run_sets_them_aside() {
    let d = tmp("integrity", "duplicate");
    let s = fast_study(&d);
    let (full, half) = (d.join("full"), d.join("half"));
    assert_eq!(code(&run(&s, &full, &["--chunk-rows", "50"])), 0);
    assert_eq!(code(&run(&s, &half, &["--chunk-rows", "50", "--shard", "0/2"])), 0);
    let want = canonical_rows(&full).unwrap();
    // shard 0/2 of the same study copied in: every even run twice
    let copied = full.join("runs/shard-0-of-2");
    std::fs::create_dir_all(&copied).unwrap();
    for c in chunks_of(&half, "shard-0-of-2") {
        std::fs::copy(&c, copied.join(c.file_name().unwrap())).unwrap();
    }
    // and a chunk of another study
    let other_dir = d.join("other");
    std::fs::create_dir_all(&other_dir).unwrap();
    let other = study_file(&other_dir, &study_text("fast", 200, 1000, false).replace("seed = 3", "seed = 4"));
    let other_out = d.join("other_res");
    assert_eq!(code(&run(&other, &other_out, &["--chunk-rows", "50"])), 0);
    let foreign = chunks_of(&other_out, "shard-0-of-1").pop().unwrap();
    std::fs::copy(&foreign, full.join("runs/shard-0-of-1").join(foreign.file_name().unwrap())).unwrap();

    let o = summarize(&full);
    assert_eq!(code(&o), 4, "{}", stderr(&o));
    for word in ["duplicate", "another study", "detumble run"] {
        assert!(stderr(&o).contains(word), "{word}: {}", stderr(&o));
    }
    let o = run(&s, &full, &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let err = stderr(&o);
    assert_eq!(err.lines().filter(|l| l.starts_with("set aside")).count(), 2 + 1, "{err}"); // 2 duplicate chunks, 1 foreign
    assert!(err.contains("foreign") && err.contains("duplicate"), "{err}");
    assert!(canonical_rows(&full).unwrap() == want, "rows after repair = the study's rows, each once");
    assert_eq!(code(&summarize(&full)), 0);
}

#[test]
fn a_damaged_chunk_is_set_aside_and_its_runs_rerun() {
    let d = tmp("integrity", "damaged");
    let s = fast_study(&d);
    let out = d.join("res");
    assert_eq!(code(&run(&s, &out, &["--chunk-rows", "50"])), 0);
    let want = canonical_rows(&out).unwrap();
    // damage the last data page (wall_time_s, which neither resume nor summarize decoded),
    // footer intact
    let chunk = chunks_of(&out, "shard-0-of-1")[2].clone();
    let mut bytes = std::fs::read(&chunk).unwrap();
    let footer = u32::from_le_bytes(bytes[bytes.len() - 8..bytes.len() - 4].try_into().unwrap()) as usize;
    let data_end = bytes.len() - 8 - footer;
    bytes[data_end - 20] ^= 0x5a;
    std::fs::write(&chunk, &bytes).unwrap();

    let o = summarize(&out);
    assert_eq!(code(&o), 4, "{}", stderr(&o));
    assert!(stderr(&o).contains("damaged") && stderr(&o).contains(chunk.file_name().unwrap().to_str().unwrap()));
    let o = run(&s, &out, &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("set aside") && stderr(&o).contains("damaged"), "{}", stderr(&o));
    assert!(stderr(&o).contains("150 already done, 50 run"), "{}", stderr(&o));
    assert!(canonical_rows(&out).unwrap() == want);
    let aside = out.join("runs/_set_aside/shard-0-of-1");
    assert_eq!(std::fs::read_dir(&aside).unwrap().count(), 1);
}

/// `summarize`, `report` and `run` of `out` all refuse it (exit 4) naming `named`.
fn every_reader_refuses(s: &Path, out: &Path, named: &Path, why: &str) {
    let report = out.with_extension("report");
    let summarize = summarize(out);
    let report = detumble(&["report", out.to_str().unwrap(), "--out", report.to_str().unwrap()]);
    let run = run(s, out, &[]);
    let name = named.to_str().unwrap();
    for (cmd, o) in [("summarize", summarize), ("report", report), ("run", run)] {
        assert_eq!(code(&o), 4, "{cmd} with {name}: {}", stderr(&o));
        assert!(stderr(&o).contains(name) && stderr(&o).contains(why), "{cmd} with {name}: {}", stderr(&o));
    }
}

#[test]
fn a_file_that_looks_like_a_chunk_outside_the_row_set_is_refused_by_every_reader() {
    let d = tmp("integrity", "stray");
    let s = fast_study(&d);
    let out = d.join("res");
    assert_eq!(code(&run(&s, &out, &["--chunk-rows", "50"])), 0);
    let want = canonical_rows(&out).unwrap();
    let chunk = chunks_of(&out, "shard-0-of-1")[1].clone();
    let name = chunk.file_name().unwrap().to_str().unwrap().to_string();
    let runs = out.join("runs");
    let copies = [
        runs.join("backup").join(&name),
        runs.join(&name),
        runs.join("shard-0-of-1/old").join(&name),
        runs.join("shard-5-of-2").join(&name),
        runs.join("shard-00-of-1").join(&name),
        runs.join("shard-0-of-1/_copy.parquet"),
        runs.join("shard-0-of-1").join(format!("{name}.bak")),
        runs.join("_set_aside/shard-0-of-1/chunk.parquet"),
    ];
    for copy in &copies {
        std::fs::create_dir_all(copy.parent().unwrap()).unwrap();
        std::fs::copy(&chunk, copy).unwrap();
        every_reader_refuses(&s, &out, copy, "look like chunks");
        std::fs::remove_file(copy).unwrap();
    }
    // what a killed writer leaves (its temporary, see atomic_write) and a set-aside chunk are
    // not rows a reader of runs/**/*.parquet sees
    let shard = runs.join("shard-0-of-1");
    std::fs::copy(&chunk, shard.join(format!(".tmp-chunk-000000000050.parquet-{}-0", u32::MAX))).unwrap();
    std::fs::copy(&chunk, runs.join("_set_aside/shard-0-of-1").join(format!("{name}.duplicate"))).unwrap();
    std::fs::write(runs.join("README.txt"), "notes").unwrap();
    assert_eq!(code(&summarize(&out)), 0);
    let o = run(&s, &out, &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(canonical_rows(&out).unwrap() == want);
}

/// Rewrite `chunk` (of one batch) as the row ranges `slices` (offset, length) of it, under
/// the name of a chunk with the new bytes' CRC-32 (so that the name's check passes);
/// returns the new path.
fn rewrite_chunk(chunk: &Path, slices: &[(usize, usize)]) -> PathBuf {
    use arrow_array::UInt64Array;
    use parquet::arrow::ArrowWriter;
    use parquet::file::properties::WriterProperties;
    let file = std::fs::File::open(chunk).unwrap();
    let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
    let meta = builder.metadata().file_metadata().key_value_metadata().cloned();
    let batches: Vec<_> = builder.build().unwrap().map(Result::unwrap).collect();
    assert_eq!(batches.len(), 1);
    let mut bytes = Vec::new();
    let props = WriterProperties::builder().set_key_value_metadata(meta).build();
    let mut w = ArrowWriter::try_new(&mut bytes, batches[0].schema(), Some(props)).unwrap();
    for &(offset, len) in slices {
        w.write(&batches[0].slice(offset, len)).unwrap();
    }
    w.close().unwrap();
    let ids = batches[0].column_by_name("run_id").unwrap();
    let first = ids.as_any().downcast_ref::<UInt64Array>().unwrap().value(slices[0].0);
    let path = chunk.with_file_name(format!("chunk-{first:012}-{:08x}.parquet", crc32fast::hash(&bytes)));
    std::fs::remove_file(chunk).unwrap();
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn a_chunk_that_repeats_a_run_or_has_no_checksum_in_its_name_is_damaged() {
    let d = tmp("integrity", "repeats");
    let s = fast_study(&d);
    let out = d.join("res");
    assert_eq!(code(&run(&s, &out, &["--chunk-rows", "50"])), 0);
    let want = canonical_rows(&out).unwrap();
    // its 50 rows but the last, then the 49th again
    let chunk = chunks_of(&out, "shard-0-of-1")[1].clone();
    let repeated = rewrite_chunk(&chunk, &[(0, 49), (48, 1)]);
    let o = summarize(&out);
    assert_eq!(code(&o), 4, "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("damaged") && err.contains(repeated.to_str().unwrap()), "{err}");
    let follows = err.split("damaged (run_id ").nth(1).and_then(|t| t.split_once(" follows run_id "));
    assert!(follows.is_some_and(|(a, b)| b.starts_with(&format!("{a} "))), "a run twice: {err}");
    let o = run(&s, &out, &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("set aside") && stderr(&o).contains("150 already done, 50 run"), "{}", stderr(&o));
    assert!(canonical_rows(&out).unwrap() == want);
    assert!(!repeated.exists());
    // the legacy name without a CRC-32: its bytes cannot be checked, so it is not a chunk
    let chunk = chunks_of(&out, "shard-0-of-1")[0].clone();
    let legacy = chunk.with_file_name("chunk-000000000000.parquet");
    std::fs::rename(&chunk, &legacy).unwrap();
    let o = summarize(&out);
    assert_eq!(code(&o), 4, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("chunk-000000000000.parquet") && stderr(&o).contains("its name is not"),
        "{}",
        stderr(&o)
    );
    let o = run(&s, &out, &[]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(canonical_rows(&out).unwrap() == want);
}

/// A tmpfs of `kib` KiB mounted on `dir`, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, kib: u64) -> Tmpfs {
        std::fs::create_dir_all(dir).unwrap();
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs", dir.to_str().unwrap()])
            .output()
            .expect("run mount");
        assert!(o.status.success(), "this test needs to mount a small tmpfs (root): {}", stderr(&o));
        Tmpfs(dir.to_path_buf())
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// Every file under `dir` whose name says it is temporary.
fn temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if name.contains(".tmp") || name.ends_with(".partial") {
                found.push(p.clone());
            }
            if p.is_dir() {
                stack.push(p);
            }
        }
    }
    found
}

#[test]
fn a_full_disk_leaves_no_temporary_file() {
    let d = tmp("integrity", "enospc");
    let s = study_file(&d, &study_text("fast", 2000, 1000, false));
    let small = Tmpfs::mount(&d.join("small"), 96);
    let o = run(&s, &small.0.join("res"), &["--chunk-rows", "100"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(stderr(&o).contains("No space left"), "{}", stderr(&o));
    assert_eq!(temporaries(&small.0), Vec::<PathBuf>::new(), "after run");
    // summaries into a full disk
    let res = d.join("res");
    assert_eq!(code(&run(&s, &res, &[])), 0);
    let tiny = Tmpfs::mount(&d.join("tiny"), 8);
    let o = detumble(&["summarize", res.to_str().unwrap(), "--out", tiny.0.join("sum").to_str().unwrap()]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert_eq!(temporaries(&tiny.0), Vec::<PathBuf>::new(), "after summarize");
}

#[test]
fn finished_runs_are_written_while_an_earlier_run_still_runs() {
    let d = tmp("integrity", "flush");
    // run 0 takes about 3 s, the 63 others a millisecond
    let s = study_file(&d, &study_text("flush", 64, 60_000_000, true));
    let out = d.join("res");
    let mut child = spawn_run(&s, &out, &["--threads", "2", "--flush-secs", "0.5"]);
    let t0 = Instant::now();
    let mut seen = 0;
    while child.try_wait().unwrap().is_none() && seen == 0 {
        seen = chunk_files(&out).map(|c| c.len()).unwrap_or(0);
        std::thread::sleep(Duration::from_millis(10));
    }
    let running = child.try_wait().unwrap().is_none();
    let waited = t0.elapsed();
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(running && seen > 0, "no chunk before the slow run ended ({waited:?})");
    assert!(waited < Duration::from_secs(2), "first chunk after {waited:?}");
    let rows = canonical_rows(&out).unwrap();
    assert!(rows.len() >= 60 && rows.iter().all(|r| r.0 != 0), "{} rows", rows.len());
}

#[test]
fn a_log_gets_progress_lines_and_the_final_line() {
    let d = tmp("integrity", "log");
    let s = study_file(&d, &study_text("log", 8, 40_000_000 / 8, false));
    let out = d.join("res");
    let o = run(&s, &out, &["--threads", "1", "--progress-secs", "0.05"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let err = stderr(&o);
    let progress = err.lines().filter(|l| l.starts_with("progress: ") && l.contains("/8 runs")).count();
    assert!(progress >= 2, "{err}");
    assert!(err.lines().last().unwrap().starts_with("log: shard 0/1: 8 runs"), "{err}");
}

#[test]
fn threads_beyond_the_cap_are_capped_with_a_warning() {
    let d = tmp("integrity", "threads");
    let s = fast_study(&d);
    let mut child = Command::new(bin())
        .args(["run", s.to_str().unwrap(), "--out", d.join("res").to_str().unwrap(), "--threads", "100000"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(20) {
            child.kill().unwrap();
            panic!("--threads 100000 did not finish in 20 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = child.wait_with_output().unwrap();
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("warning: --threads 100000 capped at"), "{}", stderr(&o));
}

/// The mock, except that every run fails as a configuration error found at run time
/// would: status error, a reason, no metrics.
struct FailsAtRunTime(Box<dyn Executor>);

impl Executor for FailsAtRunTime {
    fn validate(&self, doc: &toml::Table) -> Result<(), detumble::config_error::ConfigError> {
        self.0.validate(doc)
    }
    fn controllers(&self, doc: &toml::Table) -> Result<Vec<String>, detumble::config_error::ConfigError> {
        self.0.controllers(doc)
    }
    fn metric_names(&self, doc: &toml::Table) -> Result<Vec<String>, detumble::config_error::ConfigError> {
        self.0.metric_names(doc)
    }
    fn run(&self, _doc: &toml::Table, _controller: &str, _seed: u64) -> RunOutcome {
        RunOutcome::failed(RunStatus::Infeasible, Some(0.0), "controllers.pd.kp: must be > 0", 0)
    }
}

#[test]
fn a_failure_without_metrics_keeps_its_status_and_reason() {
    let text = study_text("fails", 2, 1000, false);
    let inner = executor_for(&toml::from_str(&text).unwrap()).unwrap();
    let exec = FailsAtRunTime(inner);
    let study = Study::load(&text, &exec).unwrap();
    let row = execute_run(&study, &exec, 1);
    assert_eq!(row.status, RunStatus::Infeasible);
    assert_eq!(row.fail_reason.as_deref(), Some("controllers.pd.kp: must be > 0"));
    assert_eq!(row.fail_time_s, Some(0.0));
    assert_eq!(row.metrics.len(), study.metric_names.len());
    assert!(row.metrics.iter().all(|m| m.is_nan()));
}
