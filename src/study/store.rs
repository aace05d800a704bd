//! The results folder: Parquet chunks, manifest, resume.
//!
//! Layout of `<out>/`:
//! - `manifest.json`: what the folder is (study name and hash, seed, version, git
//!   revision, columns, run counts) and how far it got (`shards`, `runs_written`,
//!   `complete`); always written to a temporary name and renamed;
//! - `study.toml`: a copy of the study file that started the folder;
//! - `runs/shard-<K>-of-<N>/chunk-<first run_id, 12 digits>-<CRC-32, 8 hex>.parquet`:
//!   the run records; a chunk is written to `.tmp-…`, fsynced and renamed to a name that
//!   carries the CRC-32 of its bytes, so a killed process leaves only complete chunks
//!   (readers skip `.` and `_` files) and the rename commits a chunk with its checksum;
//! - `runs/shard-<K>-of-<N>/_progress.json`: the progress of one shard (authoritative;
//!   the manifest aggregates them: for a layout N, `runs_written` is the sum over its
//!   shards, and the folder is `complete` once every shard of some N is);
//! - `runs/shard-<K>-of-<N>/_lock`: the shard's writer lock, an OS lock held while a
//!   process writes the shard (released when it ends, however it ends; the file keeps
//!   the PID of the last holder). A writer refuses to start while another holds its shard
//!   or a shard of another layout that shares runs with it (K ≡ K′ mod gcd(N, N′));
//! - `runs/_set_aside/<shard folder>/<chunk>.<damaged|duplicate|foreign>`: chunks that
//!   `run` found unusable (checksum mismatch, unreadable, another study's rows, a run
//!   already in an earlier chunk) and moved out of the row set; their runs are rerun.
//!
//! Readers check the row set first ([`check_row_set`]): every chunk verified, no run
//! twice, no file that looks like a chunk elsewhere under `runs/` (a reader of
//! `runs/**` would read it: the folder is refused), and the runs present against the
//! manifest's `n_runs`.
//! Every reader can take the folder as one table: `runs/**/*.parquet`.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::{SystemTime, UNIX_EPOCH};

use arrow_array::{Array, ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::{ArrowWriter, ProjectionMask};
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use serde_json::json;

use super::StudyError;
use super::executor::RunStatus;
use super::spec::{MAX_RUNS, Study};
use crate::atomic_write::{self, AtomicFile, Durability};

/// Format tag of `manifest.json`.
pub const FORMAT: &str = "detumble-results";
/// Version of the folder layout.
pub const FORMAT_VERSION: u64 = 1;

/// One record of a run, as written (factor values come from the study's design).
#[derive(Debug, Clone, PartialEq)]
pub struct RunRow {
    /// Index of the run in the expanded design.
    pub run_id: u64,
    /// Scenario index.
    pub scenario_id: u64,
    /// Design point index.
    pub design_point: u64,
    /// Replicate index within the design point.
    pub replicate: u32,
    /// Scenario seed.
    pub seed: u64,
    /// Controller index into `Study::controllers`.
    pub controller: usize,
    /// Status.
    pub status: RunStatus,
    /// Simulated time of the failure, s.
    pub fail_time_s: Option<f64>,
    /// Reason of the failure.
    pub fail_reason: Option<String>,
    /// Metrics in `Study::metric_names` order.
    pub metrics: Vec<f64>,
    /// Wall-clock time of the run, s (the one non-deterministic column); for runs in the
    /// SIMD lanes of one closed loop, a quarter of their batch's.
    pub wall_time_s: f64,
}

/// A shard `K/N`: the runs with `run_id % N == K`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// Index, < n.
    pub k: u64,
    /// Number of shards, ≥ 1.
    pub n: u64,
}

impl Shard {
    /// The whole study.
    pub const ALL: Shard = Shard { k: 0, n: 1 };

    /// Parse `K/N` (0 ≤ K < N).
    pub fn parse(s: &str) -> Result<Shard, StudyError> {
        let err = |reason: String| StudyError::Arg { arg: "--shard".into(), reason };
        let (k, n) = s.split_once('/').ok_or_else(|| err(format!("expected K/N, got `{s}`")))?;
        let k: u64 = k.trim().parse().map_err(|_| err(format!("K in `{s}` is not a non-negative integer")))?;
        let n: u64 = n.trim().parse().map_err(|_| err(format!("N in `{s}` is not a positive integer")))?;
        if n == 0 {
            return Err(err(format!("N must be ≥ 1 in `{s}`")));
        }
        if k >= n {
            return Err(err(format!("K must be < N in `{s}` (shards are numbered 0..N-1)")));
        }
        Ok(Shard { k, n })
    }

    /// Whether the shard takes a run.
    pub fn contains(&self, run_id: u64) -> bool {
        run_id % self.n == self.k
    }

    /// Folder name under `runs/`.
    pub fn dir_name(&self) -> String {
        format!("shard-{}-of-{}", self.k, self.n)
    }

    /// Parse a folder name `shard-K-of-N` (0 ≤ K < N, written as [`Shard::dir_name`] writes it).
    pub fn from_dir_name(name: &str) -> Option<Shard> {
        let (k, n) = name.strip_prefix("shard-")?.split_once("-of-")?;
        let shard = Shard { k: k.parse().ok()?, n: n.parse().ok()? };
        (shard.k < shard.n && shard.dir_name() == name).then_some(shard)
    }

    /// Whether two shards share a run: K ≡ K′ (mod gcd(N, N′)) (Chinese remainder theorem).
    pub fn overlaps(&self, other: &Shard) -> bool {
        let (mut a, mut b) = (self.n, other.n);
        while b != 0 {
            (a, b) = (b, a % b);
        }
        self.k % a == other.k % a
    }

    /// Number of the study's runs in this shard.
    pub fn count(&self, n_runs: u64) -> u64 {
        if n_runs > self.k { (n_runs - self.k).div_ceil(self.n) } else { 0 }
    }
}

/// The git revision: `DETUMBLE_GIT_REV` at build time, else `git rev-parse HEAD`
/// in the source tree the binary was built from, else `"unknown"`.
pub fn git_revision() -> &'static str {
    static REV: OnceLock<String> = OnceLock::new();
    REV.get_or_init(|| {
        if let Some(r) = option_env!("DETUMBLE_GIT_REV") {
            return r.to_string();
        }
        std::process::Command::new("git")
            .args(["-C", env!("CARGO_MANIFEST_DIR"), "rev-parse", "HEAD"])
            .stderr(std::process::Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .and_then(|o| String::from_utf8(o.stdout).ok())
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .unwrap_or_else(|| "unknown".to_string())
    })
}

fn now_unix_s() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0)
}

/// The Arrow schema of the run records of a study.
pub fn schema(study: &Study) -> SchemaRef {
    let mut fields = vec![
        Field::new("run_id", DataType::UInt64, false),
        Field::new("scenario_id", DataType::UInt64, false),
        Field::new("design_point", DataType::UInt64, false),
        Field::new("replicate", DataType::UInt32, false),
        Field::new("seed", DataType::UInt64, false),
        Field::new("controller", DataType::Utf8, false),
    ];
    if study.design.saltelli_n > 0 {
        fields.push(Field::new("saltelli_matrix", DataType::Utf8, false));
        fields.push(Field::new("saltelli_row", DataType::UInt32, false));
    }
    for f in &study.factors {
        fields.push(Field::new(&f.column, if f.integer { DataType::Int64 } else { DataType::Float64 }, false));
    }
    fields.push(Field::new("status", DataType::Utf8, false));
    fields.push(Field::new("fail_time_s", DataType::Float64, true));
    fields.push(Field::new("fail_reason", DataType::Utf8, true));
    for m in &study.metric_names {
        fields.push(Field::new(m, DataType::Float64, true));
    }
    fields.push(Field::new("wall_time_s", DataType::Float64, false));
    Arc::new(Schema::new(fields))
}

fn rows_to_batch(study: &Study, schema: &SchemaRef, rows: &[RunRow]) -> Result<RecordBatch, arrow_schema::ArrowError> {
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.run_id))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.scenario_id))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.design_point))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.replicate))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.seed))),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| study.controllers[r.controller].as_str()))),
    ];
    if study.design.saltelli_n > 0 {
        let s: Vec<(String, u32)> =
            rows.iter().map(|r| study.design.saltelli_of(r.design_point).unwrap_or_default()).collect();
        cols.push(Arc::new(StringArray::from_iter_values(s.iter().map(|x| x.0.as_str()))));
        cols.push(Arc::new(UInt32Array::from_iter_values(s.iter().map(|x| x.1))));
    }
    for (fi, f) in study.factors.iter().enumerate() {
        let vals = rows.iter().map(|r| study.design.point(r.design_point)[fi]);
        if f.integer {
            cols.push(Arc::new(Int64Array::from_iter_values(vals.map(|v| v as i64))));
        } else {
            cols.push(Arc::new(Float64Array::from_iter_values(vals)));
        }
    }
    cols.push(Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.status.as_str()))));
    cols.push(Arc::new(Float64Array::from_iter(rows.iter().map(|r| r.fail_time_s))));
    cols.push(Arc::new(StringArray::from_iter(rows.iter().map(|r| r.fail_reason.as_deref()))));
    for mi in 0..study.metric_names.len() {
        cols.push(Arc::new(Float64Array::from_iter(rows.iter().map(|r| {
            let v = r.metrics[mi];
            if v.is_nan() { None } else { Some(v) }
        }))));
    }
    cols.push(Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.wall_time_s))));
    RecordBatch::try_new(schema.clone(), cols)
}

/// What was found in a results folder when it was opened.
#[derive(Debug)]
pub struct ResumeState {
    /// `done[run_id]`: a row for the run exists (in a shard folder that overlaps this shard).
    pub done: Vec<bool>,
    /// Run ids found with a status other than ok.
    pub failed: Vec<u64>,
    /// Rows found.
    pub rows_found: u64,
    /// Chunks that could not be used, moved to `runs/_set_aside/` (their runs are rerun).
    pub set_aside: Vec<SetAside>,
}

/// A chunk moved out of the row set, and why.
#[derive(Debug, Clone)]
pub struct SetAside {
    /// The chunk.
    pub chunk: BadChunk,
    /// Where it is now.
    pub moved_to: PathBuf,
}

/// Progress of each shard folder, by `K-of-N`.
type ShardMap = serde_json::Map<String, serde_json::Value>;
/// Per layout N: (shards complete, runs written, runs failed).
type PerLayout = BTreeMap<u64, (u64, u64, u64)>;

/// An opened results folder, for one shard; holds the shard's writer lock while it lives.
pub struct ResultsFolder {
    /// The folder.
    pub root: PathBuf,
    /// The shard this process writes.
    pub shard: Shard,
    shard_dir: PathBuf,
    schema: SchemaRef,
    meta: Vec<KeyValue>,
    identity: serde_json::Value,
    _lock: File,
}

fn parquet_err(path: &Path, e: impl std::fmt::Display) -> StudyError {
    StudyError::Parquet { path: path.to_path_buf(), msg: e.to_string() }
}

/// The shard folders under `runs/` (`shard-K-of-N`), sorted by path.
fn shard_dirs(root: &Path) -> Result<Vec<(Shard, PathBuf)>, StudyError> {
    let runs = root.join("runs");
    let mut out = Vec::new();
    if !runs.exists() {
        return Ok(out);
    }
    for d in fs::read_dir(&runs).map_err(|e| StudyError::io(&runs, e))? {
        let d = d.map_err(|e| StudyError::io(&runs, e))?.path();
        let shard = d.file_name().and_then(|n| n.to_str()).and_then(Shard::from_dir_name);
        if let Some(shard) = shard.filter(|_| d.is_dir()) {
            out.push((shard, d));
        }
    }
    out.sort_by(|a, b| a.1.cmp(&b.1));
    Ok(out)
}

/// The chunk files of one shard folder (every `*.parquet` not starting with `.` or `_`,
/// as readers of `runs/**/*.parquet` see them), sorted by path.
fn chunks_in(dir: &Path) -> Result<Vec<PathBuf>, StudyError> {
    let mut out = Vec::new();
    for f in fs::read_dir(dir).map_err(|e| StudyError::io(dir, e))? {
        let f = f.map_err(|e| StudyError::io(dir, e))?.path();
        let name = f.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if !name.starts_with(['.', '_']) && name.ends_with(".parquet") {
            out.push(f);
        }
    }
    out.sort();
    Ok(out)
}

/// All chunk files of a results folder, sorted by path (unchecked: see [`check_row_set`]).
pub fn chunk_files(root: &Path) -> Result<Vec<PathBuf>, StudyError> {
    let mut out = Vec::new();
    for (_, d) in shard_dirs(root)? {
        out.extend(chunks_in(&d)?);
    }
    Ok(out)
}

/// The name of a chunk: `chunk-<first run_id, 12 digits>-<CRC-32 of the file, 8 hex>.parquet`.
fn chunk_name(first_run_id: u64, crc32: u32) -> String {
    format!("chunk-{first_run_id:012}-{crc32:08x}.parquet")
}

/// The first run_id and the CRC-32 a chunk's name records, if it is a [`chunk_name`].
fn parse_chunk_name(path: &Path) -> Option<(u64, u32)> {
    let name = path.file_name()?.to_str()?.strip_prefix("chunk-")?.strip_suffix(".parquet")?;
    let (first, crc) = name.split_once('-')?;
    let hex = |c: char| c.is_ascii_digit() || ('a'..='f').contains(&c);
    if first.len() == 12 && first.chars().all(|c| c.is_ascii_digit()) && crc.len() == 8 && crc.chars().all(hex) {
        Some((first.parse().ok()?, u32::from_str_radix(crc, 16).ok()?))
    } else {
        None
    }
}

/// A writer that computes the CRC-32 of what goes through it.
struct Crc32Writer<W> {
    inner: W,
    hasher: crc32fast::Hasher,
}

impl<W: Write> Write for Crc32Writer<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// Why a chunk file cannot be used.
#[derive(Debug, Clone, PartialEq)]
pub enum ChunkFault {
    /// Unreadable, not named as a chunk, its bytes differ from the checksum in its name,
    /// or it holds runs that are not of its shard, or a run twice.
    Damaged(String),
    /// Written for another study (its `detumble.study_hash`).
    Foreign(String),
    /// Holds a run that an earlier chunk (in path order) holds too.
    Duplicate(u64),
}

impl ChunkFault {
    /// One word for the fault (the suffix of a set-aside file).
    pub fn tag(&self) -> &'static str {
        match self {
            ChunkFault::Damaged(_) => "damaged",
            ChunkFault::Foreign(_) => "foreign",
            ChunkFault::Duplicate(_) => "duplicate",
        }
    }
}

impl std::fmt::Display for ChunkFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ChunkFault::Damaged(why) => write!(f, "damaged ({why})"),
            ChunkFault::Foreign(hash) => write!(f, "rows of another study (study_hash {hash})"),
            ChunkFault::Duplicate(id) => write!(f, "duplicate (run_id {id} is in an earlier chunk too)"),
        }
    }
}

/// A chunk that cannot be used, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct BadChunk {
    /// The chunk file.
    pub path: PathBuf,
    /// Why.
    pub fault: ChunkFault,
}

/// The row set of a results folder, checked chunk by chunk against the study.
#[derive(Debug, Clone)]
pub struct RowSet {
    /// Runs of the study.
    pub n_runs: u64,
    /// The chunks that passed, in path order.
    pub chunks: Vec<PathBuf>,
    /// `done[run_id]`: the run has a row in a chunk that passed.
    pub done: Vec<bool>,
    /// Run ids with a status other than ok.
    pub failed: Vec<u64>,
    /// The chunks that did not pass.
    pub bad: Vec<BadChunk>,
}

impl RowSet {
    /// Number of runs with a row.
    pub fn present(&self) -> u64 {
        self.done.iter().filter(|&&d| d).count() as u64
    }

    /// The run ids without a row, ascending.
    pub fn missing(&self) -> impl Iterator<Item = u64> + '_ {
        self.done.iter().enumerate().filter(|(_, d)| !**d).map(|(i, _)| i as u64)
    }

    /// Whether every run of the study has exactly one row.
    pub fn is_complete(&self) -> bool {
        self.bad.is_empty() && self.done.iter().all(|&d| d)
    }
}

/// The rows (run_id, status is ok) of one chunk of shard `shard`, or why it cannot be
/// used: its name must be a [`chunk_name`] and its bytes match the CRC-32 in it, its
/// `detumble.study_hash` must be `study_hash`, and its run_ids must be runs of the study in
/// `shard`, ascending (each once) from the first run_id its name gives.
fn chunk_rows(
    path: &Path,
    shard: Shard,
    study_hash: &str,
    n_runs: u64,
) -> Result<Result<Vec<(u64, bool)>, ChunkFault>, StudyError> {
    let damaged = |why: String| Ok(Err(ChunkFault::Damaged(why)));
    let Some((first, want)) = parse_chunk_name(path) else {
        return damaged("its name is not chunk-<first run_id, 12 digits>-<CRC-32, 8 hex>.parquet".into());
    };
    let got = crc32fast::hash(&fs::read(path).map_err(|e| StudyError::io(path, e))?);
    if got != want {
        return damaged(format!("its CRC-32 is {got:08x}, its name says {want:08x}"));
    }
    let file = File::open(path).map_err(|e| StudyError::io(path, e))?;
    let builder = match ParquetRecordBatchReaderBuilder::try_new(file) {
        Ok(b) => b,
        Err(e) => return damaged(e.to_string()),
    };
    let hash = builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .and_then(|kv| kv.iter().find(|k| k.key == "detumble.study_hash"))
        .and_then(|k| k.value.clone())
        .unwrap_or_else(|| "none".into());
    if hash != study_hash {
        return Ok(Err(ChunkFault::Foreign(hash)));
    }
    let mask = ProjectionMask::columns(builder.parquet_schema(), ["run_id", "status"]);
    let reader = match builder.with_projection(mask).with_batch_size(8192).build() {
        Ok(r) => r,
        Err(e) => return damaged(e.to_string()),
    };
    let mut rows: Vec<(u64, bool)> = Vec::new();
    for b in reader {
        let b = match b {
            Ok(b) => b,
            Err(e) => return damaged(e.to_string()),
        };
        let (Some(ids), Some(st)) = (col::<UInt64Array>(&b, "run_id"), col::<StringArray>(&b, "status")) else {
            return damaged("no run_id or status column".into());
        };
        for i in 0..b.num_rows() {
            let id = ids.value(i);
            if id >= n_runs || !shard.contains(id) {
                return damaged(format!(
                    "holds run_id {id}, not a run of shard {}/{} of {n_runs} runs",
                    shard.k, shard.n
                ));
            }
            match rows.last() {
                None if id != first => return damaged(format!("its first run_id is {id}, its name says {first}")),
                Some(&(prev, _)) if id <= prev => {
                    return damaged(format!(
                        "run_id {id} follows run_id {prev} (a chunk holds each run once, ascending)"
                    ));
                }
                _ => {}
            }
            rows.push((id, st.value(i) == "ok"));
        }
    }
    Ok(Ok(rows))
}

/// Whether a file looks like a chunk to a reader of the folder: its name ends in
/// `.parquet` or its bytes start with the Parquet magic `PAR1` (a file that vanished
/// meanwhile does not).
fn looks_like_chunk(path: &Path, name: &str) -> bool {
    if name.to_ascii_lowercase().ends_with(".parquet") {
        return true;
    }
    let mut magic = [0u8; 4];
    File::open(path).and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic)).is_ok() && &magic == b"PAR1"
}

/// The files under `runs/` that look like chunks ([`looks_like_chunk`]) but are not in
/// the row set's places, which a reader of `runs/**` would see and the row set would
/// not: anything outside the shard folders (`runs/` itself, another folder, a shard
/// folder's subfolder, a `shard-K-of-N` with K ≥ N), a hidden (`.`, `_`) one in a shard
/// folder other than a writer's temporary (`.tmp-…`, see [`crate::atomic_write`]), and a
/// `*.parquet` under `runs/_set_aside/` (set-aside chunks end in their fault). Sorted.
fn stray_files(root: &Path) -> Result<Vec<PathBuf>, StudyError> {
    /// Where a folder under `runs/` is.
    #[derive(Clone, Copy, PartialEq)]
    enum Place {
        Shard,
        SetAside,
        Other,
    }
    let mut out = Vec::new();
    let mut todo = vec![(root.join("runs"), Place::Other)];
    let mut top = true;
    while let Some((dir, place)) = todo.pop() {
        let entries = match fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if top && e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
            Err(e) => return Err(StudyError::io(&dir, e)),
        };
        for e in entries {
            let e = e.map_err(|e| StudyError::io(&dir, e))?;
            let path = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if e.file_type().map_err(|err| StudyError::io(&path, err))?.is_dir() {
                let inner = match (top, place) {
                    (true, _) if Shard::from_dir_name(&name).is_some() => Place::Shard,
                    (true, _) if name == SET_ASIDE_DIR => Place::SetAside,
                    (_, Place::SetAside) => Place::SetAside,
                    _ => Place::Other,
                };
                todo.push((path, inner));
                continue;
            }
            let stray = match place {
                Place::Shard if name.starts_with(".tmp-") => false,
                Place::Shard if !name.starts_with(['.', '_']) && name.ends_with(".parquet") => false,
                Place::SetAside => name.to_ascii_lowercase().ends_with(".parquet"),
                _ => looks_like_chunk(&path, &name),
            };
            if stray {
                out.push(path);
            }
        }
        top = false;
    }
    out.sort();
    Ok(out)
}

/// Check every chunk of the shard folders of `root` that `take` accepts, in path
/// order (see [`chunk_rows`]); a chunk holding a run that an earlier one holds is a
/// duplicate. Refuses (exit 4) a folder with a file that looks like a chunk outside them
/// ([`stray_files`]), naming the files.
fn scan_row_set(
    root: &Path,
    study_hash: &str,
    n_runs: u64,
    take: impl Fn(&Shard) -> bool,
) -> Result<RowSet, StudyError> {
    let stray = stray_files(root)?;
    if !stray.is_empty() {
        let list: Vec<String> = stray.iter().map(|p| p.display().to_string()).collect();
        return Err(StudyError::Folder {
            path: root.to_path_buf(),
            reason: format!(
                "{} file(s) under runs/ look like chunks but are not in a shard folder's row set, and readers \
                 of runs/** would read them: {}; move them out of the results folder",
                stray.len(),
                list.join(", ")
            ),
        });
    }
    let mut set =
        RowSet { n_runs, chunks: Vec::new(), done: vec![false; n_runs as usize], failed: Vec::new(), bad: Vec::new() };
    for (shard, dir) in shard_dirs(root)?.into_iter().filter(|(s, _)| take(s)) {
        for path in chunks_in(&dir)? {
            let fault = match chunk_rows(&path, shard, study_hash, n_runs)? {
                Ok(rows) => match rows.iter().find(|(id, _)| set.done[*id as usize]) {
                    Some(&(id, _)) => ChunkFault::Duplicate(id),
                    None => {
                        for (id, ok) in rows {
                            set.done[id as usize] = true;
                            if !ok {
                                set.failed.push(id);
                            }
                        }
                        set.chunks.push(path);
                        continue;
                    }
                },
                Err(fault) => fault,
            };
            set.bad.push(BadChunk { path, fault });
        }
    }
    Ok(set)
}

/// The row set of a results folder, checked against its manifest: every chunk must
/// match its checksum, be of the folder's study and hold runs no other chunk holds.
/// What every reader of a folder calls first. Refuses (exit 4) a folder that is not a
/// results folder or has a chunk that cannot be used, naming the chunks and telling how
/// to repair; missing runs are the caller's to report ([`RowSet::missing`]).
pub fn check_row_set(root: &Path) -> Result<RowSet, StudyError> {
    let refuse = |reason: String| StudyError::Folder { path: root.to_path_buf(), reason };
    let m = read_manifest(root)?;
    if m.get("format").and_then(|v| v.as_str()) != Some(FORMAT) {
        return Err(refuse("not a detumble results folder".into()));
    }
    let (Some(hash), Some(n_runs)) = (m["study_hash"].as_str(), m["n_runs"].as_u64()) else {
        return Err(refuse("manifest.json has no study_hash or n_runs".into()));
    };
    if n_runs > MAX_RUNS {
        return Err(refuse(format!(
            "{}: n_runs = {n_runs} is more than the limit of {MAX_RUNS} runs of a study",
            root.join("manifest.json").display()
        )));
    }
    let set = scan_row_set(root, hash, n_runs, |_| true)?;
    if !set.bad.is_empty() {
        let list: Vec<String> = set.bad.iter().map(|b| format!("{}: {}", b.path.display(), b.fault)).collect();
        return Err(refuse(format!(
            "{} chunk(s) cannot be used: {}; run `detumble run {} --out {}` to set them aside and rerun their runs",
            set.bad.len(),
            list.join("; "),
            root.join("study.toml").display(),
            root.display()
        )));
    }
    Ok(set)
}

/// Move a chunk that cannot be used to `runs/_set_aside/<shard folder>/<name>.<fault>`
/// (readers skip `_` folders and the name no longer ends in `.parquet`).
fn set_aside(root: &Path, chunk: BadChunk) -> Result<SetAside, StudyError> {
    let shard_dir = chunk.path.parent().and_then(|d| d.file_name()).unwrap_or_default();
    let dir = root.join("runs").join(SET_ASIDE_DIR).join(shard_dir);
    fs::create_dir_all(&dir).map_err(|e| StudyError::io(&dir, e))?;
    let name = chunk.path.file_name().and_then(|n| n.to_str()).unwrap_or("chunk");
    let moved_to = dir.join(format!("{name}.{}", chunk.fault.tag()));
    fs::rename(&chunk.path, &moved_to).map_err(|e| StudyError::io(&chunk.path, e))?;
    Ok(SetAside { chunk, moved_to })
}

/// Where chunks that cannot be used are moved, under `runs/`.
pub const SET_ASIDE_DIR: &str = "_set_aside";
/// The writer lock of a shard folder: an OS lock on this file, held while a process
/// writes the shard and released when it ends, however it ends; the file holds the PID of
/// the last holder (its existence means nothing).
const LOCK_FILE: &str = "_lock";
/// Held for a moment by a writer while it checks that no running writer shares its runs.
const REGISTER_LOCK: &str = "_register.lock";

fn open_lock_file(path: &Path) -> Result<File, StudyError> {
    fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|e| StudyError::io(path, e))
}

/// Lock `file` unless another process holds it.
fn try_lock(file: &File, path: &Path) -> Result<bool, StudyError> {
    match file.try_lock() {
        Ok(()) => Ok(true),
        Err(fs::TryLockError::WouldBlock) => Ok(false),
        Err(fs::TryLockError::Error(e)) => Err(StudyError::io(path, e)),
    }
}

/// Hold the OS lock on the file `path` (created if need be) with this process's PID
/// written in it, for as long as the returned file lives (however the process ends);
/// `Ok(Err(pid))` when another process holds it, with the PID it wrote (None: unreadable).
pub fn try_lock_pid_file(path: &Path) -> Result<Result<File, Option<String>>, StudyError> {
    let mut file = open_lock_file(path)?;
    if !try_lock(&file, path)? {
        return Ok(Err(lock_holder(path)));
    }
    file.set_len(0).and_then(|()| writeln!(file, "{}", std::process::id())).map_err(|e| StudyError::io(path, e))?;
    Ok(Ok(file))
}

/// The PID the last holder wrote in the lock file `path`, if readable.
fn lock_holder(path: &Path) -> Option<String> {
    fs::read_to_string(path).ok().map(|s| s.trim().to_string()).filter(|s| !s.is_empty())
}

/// Take the writer lock of `shard` (its folder exists), refusing when a running writer
/// holds it or holds a shard of another layout that shares runs with it. Shards of one
/// layout (`K/N`, `K′/N`, K ≠ K′) share no run and never wait for each other.
fn lock_shard(root: &Path, shard: Shard) -> Result<File, StudyError> {
    let runs = root.join("runs");
    let register_path = runs.join(REGISTER_LOCK);
    let register = open_lock_file(&register_path)?;
    register.lock().map_err(|e| StudyError::io(&register_path, e))?;
    let busy = |pid: Option<String>, holder: Shard| StudyError::Folder {
        path: root.to_path_buf(),
        reason: format!(
            "shard {}/{}{} is being written by another `detumble run` (PID {}); wait for it to end or stop it, then run again",
            holder.k,
            holder.n,
            if holder == shard {
                String::new()
            } else {
                format!(" (which shares runs with shard {}/{})", shard.k, shard.n)
            },
            pid.as_deref().unwrap_or("unknown")
        ),
    };
    let own = try_lock_pid_file(&runs.join(shard.dir_name()).join(LOCK_FILE))?.map_err(|pid| busy(pid, shard))?;
    for (other, dir) in shard_dirs(root)? {
        let path = dir.join(LOCK_FILE);
        if other != shard && other.overlaps(&shard) && path.exists() && !try_lock(&open_lock_file(&path)?, &path)? {
            return Err(busy(lock_holder(&path), other));
        }
    }
    Ok(own)
}

/// Read the chunk files of a folder, keeping only `columns` (all when `None`); unchecked
/// (for tests: readers take the chunks of [`check_row_set`] and [`read_chunks`]).
pub fn read_batches(root: &Path, columns: Option<&[&str]>) -> Result<Vec<RecordBatch>, StudyError> {
    read_chunks(&chunk_files(root)?, columns)
}

/// Read chunk files, keeping only `columns` (all when `None`).
pub fn read_chunks(paths: &[PathBuf], columns: Option<&[&str]>) -> Result<Vec<RecordBatch>, StudyError> {
    let mut out = Vec::new();
    for path in paths {
        for b in open_chunk(path, columns)? {
            out.push(b.map_err(|e| parquet_err(path, e))?);
        }
    }
    Ok(out)
}

/// A reader over one chunk file.
pub fn open_chunk(
    path: &Path,
    columns: Option<&[&str]>,
) -> Result<parquet::arrow::arrow_reader::ParquetRecordBatchReader, StudyError> {
    let file = File::open(path).map_err(|e| StudyError::io(path, e))?;
    let mut b = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| parquet_err(path, e))?;
    if let Some(cols) = columns {
        let mask = ProjectionMask::columns(b.parquet_schema(), cols.iter().copied());
        b = b.with_projection(mask);
    }
    b.with_batch_size(8192).build().map_err(|e| parquet_err(path, e))
}

/// Downcast helper.
pub fn col<'a, T: 'static>(batch: &'a RecordBatch, name: &str) -> Option<&'a T> {
    batch.column_by_name(name)?.as_any().downcast_ref::<T>()
}

fn cell(a: &dyn Array, i: usize) -> String {
    if a.is_null(i) {
        return "null".into();
    }
    let any = a.as_any();
    if let Some(x) = any.downcast_ref::<UInt64Array>() {
        return x.value(i).to_string();
    }
    if let Some(x) = any.downcast_ref::<UInt32Array>() {
        return x.value(i).to_string();
    }
    if let Some(x) = any.downcast_ref::<Int64Array>() {
        return x.value(i).to_string();
    }
    if let Some(x) = any.downcast_ref::<Float64Array>() {
        return format!("{:016x}", x.value(i).to_bits());
    }
    if let Some(x) = any.downcast_ref::<StringArray>() {
        return format!("{:?}", x.value(i));
    }
    format!("<{}>", a.data_type())
}

/// Every row of a results folder as a canonical string (column=value, floats as their
/// bits), sorted by run_id, without `wall_time_s`: two folders hold the same
/// results iff these are equal. For tests and checks; holds all rows in memory.
pub fn canonical_rows(root: &Path) -> Result<Vec<(u64, String)>, StudyError> {
    let mut rows = Vec::new();
    for b in read_batches(root, None)? {
        let schema = b.schema();
        let ids = col::<UInt64Array>(&b, "run_id").ok_or_else(|| parquet_err(root, "no run_id column"))?;
        for i in 0..b.num_rows() {
            let mut s = String::new();
            for (f, c) in schema.fields().iter().zip(b.columns()) {
                if f.name() == "wall_time_s" {
                    continue;
                }
                s.push_str(f.name());
                s.push('=');
                s.push_str(&cell(c.as_ref(), i));
                s.push(';');
            }
            rows.push((ids.value(i), s));
        }
    }
    rows.sort();
    Ok(rows)
}

/// Read `manifest.json` of a results folder (a folder without one is refused, exit 4).
pub fn read_manifest(root: &Path) -> Result<serde_json::Value, StudyError> {
    let p = root.join("manifest.json");
    let text = fs::read_to_string(&p).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => StudyError::Folder {
            path: root.to_path_buf(),
            reason: "not a detumble results folder (no manifest.json)".into(),
        },
        _ => StudyError::io(&p, e),
    })?;
    serde_json::from_str(&text).map_err(|e| StudyError::Folder {
        path: root.to_path_buf(),
        reason: format!("manifest.json is not valid JSON: {e}"),
    })
}

/// Write `value` (pretty JSON) atomically.
fn write_json(path: &Path, value: &serde_json::Value, durability: Durability) -> Result<(), StudyError> {
    let text = serde_json::to_string_pretty(value).expect("json");
    atomic_write::write_with(path, durability, |f| f.write_all(text.as_bytes())).map_err(|e| StudyError::io(path, e))
}

/// Fill a new results folder `dir`: `runs/`, `study.toml`, `manifest.json` (not yet complete).
fn new_folder(dir: &Path, study: &Study, identity: &serde_json::Value) -> Result<(), StudyError> {
    fs::create_dir_all(dir.join("runs")).map_err(|e| StudyError::io(dir, e))?;
    let toml = dir.join("study.toml");
    atomic_write::write_file(&toml, study.text.as_bytes()).map_err(|e| StudyError::io(&toml, e))?;
    let mut m = identity.clone();
    m["created_unix_s"] = json!(now_unix_s());
    m["shards"] = json!({});
    m["runs_written"] = json!(0);
    m["complete"] = json!(false);
    write_json(&dir.join("manifest.json"), &m, Durability::Durable)
}

impl ResultsFolder {
    /// Check (or create) the folder for `study` and scan what is already written.
    /// Refuses a folder of another study (different hash) and a non-empty folder
    /// without a manifest. Only then writes anything.
    pub fn open(root: &Path, study: &Study, shard: Shard) -> Result<(ResultsFolder, ResumeState), StudyError> {
        let refuse = |reason: String| StudyError::Folder { path: root.to_path_buf(), reason };
        let identity = json!({
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "what": "Results of a detumble Monte Carlo study: one Parquet row per run under runs/**/*.parquet (read the folder as one table); summaries under summary/.",
            "study_name": study.section.name,
            "study_hash": study.hash,
            "master_seed": study.seed,
            "version": env!("CARGO_PKG_VERSION"),
            "git_rev": git_revision(),
            "n_runs": study.n_runs(),
            "n_scenarios": study.n_scenarios(),
            "n_design_points": study.design.n_points(),
            "replicates": study.replicates,
            "design": study.design.kind.as_str(),
            "saltelli": (study.design.saltelli_n > 0).then(|| json!({"base_n": study.design.saltelli_n, "noise": study.design.saltelli.noise.as_str(), "second_order": study.design.saltelli.second_order})),
            "controllers": study.controllers,
            "metrics": study.metric_names,
            "factors": study.factors.iter().map(|f| json!({"path": f.path, "column": f.column, "integer": f.integer, "sampled": f.is_sampled()})).collect::<Vec<_>>(),
            "layout": "runs/shard-<K>-of-<N>/chunk-<first run_id>-<crc32>.parquet; run_id = scenario_id * n_controllers + controller index; scenario_id = design_point * replicates + replicate",
        });
        let manifest_path = root.join("manifest.json");
        // A new folder is built beside the target and renamed onto it (an absent or
        // empty target), so that concurrent shards never see a half-made folder.
        let mut attempts = 0;
        loop {
            attempts += 1;
            if manifest_path.exists() {
                let m = read_manifest(root)?;
                if m.get("format").and_then(|v| v.as_str()) != Some(FORMAT) {
                    return Err(refuse("manifest.json is not a detumble results manifest".into()));
                }
                let h = m.get("study_hash").and_then(|v| v.as_str()).unwrap_or("");
                if h != study.hash {
                    let name = m.get("study_name").and_then(|v| v.as_str()).unwrap_or("?");
                    return Err(refuse(format!(
                        "it holds results of another study (\"{name}\", hash {h}; this study \"{}\" has hash {}); use a new --out folder",
                        study.section.name, study.hash
                    )));
                }
                break;
            }
            if root.exists() && fs::read_dir(root).map_err(|e| StudyError::io(root, e))?.next().is_some() {
                if attempts < 50 {
                    // another process may be renaming its new folder into place right now
                    std::thread::sleep(std::time::Duration::from_millis(20));
                    continue;
                }
                return Err(refuse("not a detumble results folder (no manifest.json) and not empty".into()));
            }
            let parent = match root.parent() {
                Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
                _ => PathBuf::from("."),
            };
            fs::create_dir_all(&parent).map_err(|e| StudyError::io(&parent, e))?;
            let leaf = root.file_name().and_then(|n| n.to_str()).unwrap_or("results");
            let tmp = parent.join(format!(".{leaf}.tmp-{}", std::process::id()));
            let _ = fs::remove_dir_all(&tmp);
            let made = new_folder(&tmp, study, &identity);
            let renamed = made.and_then(|()| fs::rename(&tmp, root).map_err(|e| StudyError::io(root, e)));
            let _ = fs::remove_dir_all(&tmp);
            if let Err(e) = renamed {
                if matches!(e, StudyError::Io { .. }) && (manifest_path.exists() || attempts < 50) {
                    continue; // lost the race: check the winner's manifest
                }
                return Err(e);
            }
        }
        let shard_dir = root.join("runs").join(shard.dir_name());
        fs::create_dir_all(&shard_dir).map_err(|e| StudyError::io(&shard_dir, e))?;
        let lock = lock_shard(root, shard)?;
        // Every shard folder that shares runs with this one is now this writer's alone:
        // remove the temporary files a killed writer left, and set aside what cannot be used.
        for (_, dir) in shard_dirs(root)?.into_iter().filter(|(s, _)| s.overlaps(&shard)) {
            for f in fs::read_dir(&dir).map_err(|e| StudyError::io(&dir, e))? {
                let p = f.map_err(|e| StudyError::io(&dir, e))?.path();
                if p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with(".tmp-")) {
                    let _ = fs::remove_file(&p);
                }
            }
        }
        let set = scan_row_set(root, &study.hash, study.n_runs(), |s| s.overlaps(&shard))?;
        let set_aside = set.bad.iter().cloned().map(|b| set_aside(root, b)).collect::<Result<Vec<_>, _>>()?;
        let rows_found = set.present();
        let state = ResumeState { done: set.done, failed: set.failed, rows_found, set_aside };
        let meta = vec![
            KeyValue::new("detumble.study_toml".to_string(), study.text.clone()),
            KeyValue::new("detumble.study_hash".to_string(), study.hash.clone()),
            KeyValue::new("detumble.resolved".to_string(), study.resolved_json().to_string()),
            KeyValue::new("detumble.master_seed".to_string(), study.seed.to_string()),
            KeyValue::new("detumble.version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
            KeyValue::new("detumble.git_rev".to_string(), git_revision().to_string()),
            KeyValue::new("detumble.shard".to_string(), format!("{}/{}", shard.k, shard.n)),
        ];
        let folder = ResultsFolder {
            root: root.to_path_buf(),
            shard,
            shard_dir,
            schema: schema(study),
            meta,
            identity,
            _lock: lock,
        };
        Ok((folder, state))
    }

    /// Write one chunk (rows in run_id order) to a temporary name, close it, fsync it and
    /// rename it to [`chunk_name`] with the CRC-32 of its bytes: the rename commits the
    /// chunk and its checksum together.
    pub fn write_chunk(&self, study: &Study, rows: &[RunRow]) -> Result<PathBuf, StudyError> {
        let first = rows.first().map_or(0, |r| r.run_id);
        let label = format!("chunk-{first:012}.parquet");
        let batch = rows_to_batch(study, &self.schema, rows).map_err(|e| parquet_err(&self.shard_dir, e))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_key_value_metadata(Some(self.meta.clone()))
            .build();
        let io = |e| StudyError::io(self.shard_dir.join(&label), e);
        let mut tmp = AtomicFile::create_for(&self.shard_dir.join(&label)).map_err(io)?;
        let mut hashing = Crc32Writer { inner: &mut tmp, hasher: crc32fast::Hasher::new() };
        let mut w = ArrowWriter::try_new(&mut hashing, self.schema.clone(), Some(props))
            .map_err(|e| parquet_err(&self.shard_dir, e))?;
        w.write(&batch).map_err(|e| parquet_err(&self.shard_dir, e))?;
        w.close().map_err(|e| parquet_err(&self.shard_dir, e))?;
        let path = self.shard_dir.join(chunk_name(first, hashing.hasher.finalize()));
        tmp.commit(&path, Durability::Durable).map_err(io)?;
        Ok(path)
    }

    /// Record this shard's progress and refresh the manifest (both atomically).
    pub fn write_progress(
        &self,
        runs_in_shard: u64,
        written: u64,
        failed: u64,
        complete: bool,
    ) -> Result<(), StudyError> {
        let p = json!({
            "shard": format!("{}/{}", self.shard.k, self.shard.n),
            "runs_in_shard": runs_in_shard,
            "runs_written": written,
            "runs_failed": failed,
            "complete": complete,
            "updated_unix_s": now_unix_s(),
        });
        write_json(&self.shard_dir.join("_progress.json"), &p, Durability::KillSafe)?;
        self.refresh_manifest()
    }

    /// Aggregate every shard's `_progress.json`.
    fn collect_shards(&self) -> Result<(ShardMap, PerLayout), StudyError> {
        let mut shards = serde_json::Map::new();
        let mut per_n: BTreeMap<u64, (u64, u64, u64)> = BTreeMap::new(); // n → (shards complete, written, failed)
        let runs = self.root.join("runs");
        let mut dirs: Vec<PathBuf> = fs::read_dir(&runs)
            .map_err(|e| StudyError::io(&runs, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        dirs.sort();
        for d in dirs {
            let Ok(text) = fs::read_to_string(d.join("_progress.json")) else { continue };
            let Ok(p) = serde_json::from_str::<serde_json::Value>(&text) else { continue };
            let name = d.file_name().and_then(|n| n.to_str()).unwrap_or("").trim_start_matches("shard-").to_string();
            if let Some(n) = name.rsplit("-of-").next().and_then(|n| n.parse::<u64>().ok()) {
                let e = per_n.entry(n).or_default();
                e.0 += u64::from(p["complete"].as_bool().unwrap_or(false));
                e.1 += p["runs_written"].as_u64().unwrap_or(0);
                e.2 += p["runs_failed"].as_u64().unwrap_or(0);
            }
            shards.insert(name, p);
        }
        Ok((shards, per_n))
    }

    /// Rewrite the manifest from the progress files. Shards refresh it concurrently:
    /// after its rename, a writer re-reads the progress files and writes again if they
    /// changed meanwhile, so the last manifest written reflects the last progress.
    fn refresh_manifest(&self) -> Result<(), StudyError> {
        let (mut shards, mut per_n) = self.collect_shards()?;
        for _ in 0..20 {
            self.write_manifest(&shards, &per_n)?;
            let (now, now_n) = self.collect_shards()?;
            if now == shards {
                return Ok(());
            }
            (shards, per_n) = (now, now_n);
        }
        Ok(())
    }

    fn write_manifest(&self, shards: &ShardMap, per_n: &PerLayout) -> Result<(), StudyError> {
        let best = per_n.iter().max_by_key(|(_, v)| v.1).map(|(_, v)| *v).unwrap_or((0, 0, 0));
        let complete = per_n.iter().any(|(n, v)| v.0 == *n);
        let mut m = match read_manifest(&self.root) {
            Ok(m) => m,
            Err(_) => self.identity.clone(),
        };
        m["shards"] = serde_json::Value::Object(shards.clone());
        m["runs_written"] = json!(best.1);
        m["runs_failed"] = json!(best.2);
        m["complete"] = json!(complete);
        m["updated_unix_s"] = json!(now_unix_s());
        write_json(&self.root.join("manifest.json"), &m, Durability::KillSafe)
    }
}
