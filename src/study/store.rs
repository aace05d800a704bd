//! The results folder: Parquet chunks, manifest, resume.
//!
//! Layout of `<out>/`:
//! - `manifest.json`: what the folder is (study name and hash, seed, version, git
//!   revision, columns, run counts) and how far it got (`shards`, `runs_written`,
//!   `complete`); always written to a temporary name and renamed;
//! - `study.toml`: a copy of the study file that started the folder;
//! - `runs/shard-<K>-of-<N>/chunk-<first run_id, 12 digits>.parquet`: the run records;
//!   a chunk is written to `.tmp-…` and renamed after its footer is written, so a
//!   killed process leaves only complete chunks (readers skip `.` and `_` files);
//! - `runs/shard-<K>-of-<N>/_progress.json`: the progress of one shard (authoritative;
//!   the manifest aggregates them: for a layout N, `runs_written` is the sum over its
//!   shards, and the folder is `complete` once every shard of some N is).
//!
//! Every reader can take the folder as one table: `runs/**/*.parquet`.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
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
use super::spec::Study;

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

/// Write a file atomically: temporary name in the same folder, fsync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StudyError> {
    write_atomic_with(path, bytes, true)
}

/// [`write_atomic`], with the fsync optional (progress files: rebuilt from the chunks,
/// and a kill cannot lose what was written, only a power cut can).
pub fn write_atomic_with(path: &Path, bytes: &[u8], durable: bool) -> Result<(), StudyError> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = dir.join(format!(".tmp-{name}-{}-{}", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed)));
    let mut f = File::create(&tmp).map_err(|e| StudyError::io(&tmp, e))?;
    f.write_all(bytes)
        .and_then(|_| if durable { f.sync_all() } else { Ok(()) })
        .map_err(|e| StudyError::io(&tmp, e))?;
    fs::rename(&tmp, path).map_err(|e| StudyError::io(path, e))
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
    /// `done[run_id]`: a row for the run exists.
    pub done: Vec<bool>,
    /// Run ids found with a status other than ok.
    pub failed: Vec<u64>,
    /// Rows found.
    pub rows_found: u64,
}

/// Progress of each shard folder, by `K-of-N`.
type ShardMap = serde_json::Map<String, serde_json::Value>;
/// Per layout N: (shards complete, runs written, runs failed).
type PerLayout = BTreeMap<u64, (u64, u64, u64)>;

/// An opened results folder, for one shard.
pub struct ResultsFolder {
    /// The folder.
    pub root: PathBuf,
    /// The shard this process writes.
    pub shard: Shard,
    shard_dir: PathBuf,
    schema: SchemaRef,
    meta: Vec<KeyValue>,
    identity: serde_json::Value,
}

fn parquet_err(path: &Path, e: impl std::fmt::Display) -> StudyError {
    StudyError::Parquet { path: path.to_path_buf(), msg: e.to_string() }
}

/// All complete chunk files of a results folder, sorted by path.
pub fn chunk_files(root: &Path) -> Result<Vec<PathBuf>, StudyError> {
    let runs = root.join("runs");
    let mut out = Vec::new();
    if !runs.exists() {
        return Ok(out);
    }
    for d in fs::read_dir(&runs).map_err(|e| StudyError::io(&runs, e))? {
        let d = d.map_err(|e| StudyError::io(&runs, e))?.path();
        if !d.is_dir() {
            continue;
        }
        for f in fs::read_dir(&d).map_err(|e| StudyError::io(&d, e))? {
            let f = f.map_err(|e| StudyError::io(&d, e))?.path();
            let name = f.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if name.starts_with("chunk-") && name.ends_with(".parquet") {
                out.push(f);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Read chunk files, keeping only `columns` (all when `None`).
pub fn read_batches(root: &Path, columns: Option<&[&str]>) -> Result<Vec<RecordBatch>, StudyError> {
    let mut out = Vec::new();
    for path in chunk_files(root)? {
        for b in open_chunk(&path, columns)? {
            out.push(b.map_err(|e| parquet_err(&path, e))?);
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

/// Read `manifest.json` of a results folder.
pub fn read_manifest(root: &Path) -> Result<serde_json::Value, StudyError> {
    let p = root.join("manifest.json");
    let text = fs::read_to_string(&p).map_err(|e| StudyError::io(&p, e))?;
    serde_json::from_str(&text).map_err(|e| StudyError::Folder {
        path: root.to_path_buf(),
        reason: format!("manifest.json is not valid JSON: {e}"),
    })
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
            "controllers": study.controllers,
            "metrics": study.metric_names,
            "factors": study.factors.iter().map(|f| json!({"path": f.path, "column": f.column, "integer": f.integer, "sampled": f.is_sampled()})).collect::<Vec<_>>(),
            "layout": "runs/shard-<K>-of-<N>/chunk-<first run_id>.parquet; run_id = scenario_id * n_controllers + controller index; scenario_id = design_point * replicates + replicate",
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
            fs::create_dir_all(tmp.join("runs")).map_err(|e| StudyError::io(&tmp, e))?;
            write_atomic(&tmp.join("study.toml"), study.text.as_bytes())?;
            let mut m = identity.clone();
            m["created_unix_s"] = json!(now_unix_s());
            m["shards"] = json!({});
            m["runs_written"] = json!(0);
            m["complete"] = json!(false);
            write_atomic(&tmp.join("manifest.json"), serde_json::to_string_pretty(&m).expect("json").as_bytes())?;
            let renamed = fs::rename(&tmp, root);
            let _ = fs::remove_dir_all(&tmp);
            if let Err(e) = renamed {
                if manifest_path.exists() || attempts < 50 {
                    continue; // lost the race: check the winner's manifest
                }
                return Err(StudyError::io(root, e));
            }
        }
        let shard_dir = root.join("runs").join(shard.dir_name());
        fs::create_dir_all(&shard_dir).map_err(|e| StudyError::io(&shard_dir, e))?;
        // Remove temporary files this shard left when it was killed.
        for f in fs::read_dir(&shard_dir).map_err(|e| StudyError::io(&shard_dir, e))? {
            let p = f.map_err(|e| StudyError::io(&shard_dir, e))?.path();
            if p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with(".tmp-")) {
                let _ = fs::remove_file(&p);
            }
        }
        let n = study.n_runs() as usize;
        let mut state = ResumeState { done: vec![false; n], failed: Vec::new(), rows_found: 0 };
        for path in chunk_files(root)? {
            for b in open_chunk(&path, Some(&["run_id", "status"]))? {
                let b = b.map_err(|e| parquet_err(&path, e))?;
                let ids = col::<UInt64Array>(&b, "run_id").ok_or_else(|| parquet_err(&path, "no run_id column"))?;
                let st = col::<StringArray>(&b, "status").ok_or_else(|| parquet_err(&path, "no status column"))?;
                for i in 0..b.num_rows() {
                    let id = ids.value(i);
                    if id as usize >= n {
                        return Err(refuse(format!("{} holds run_id {id} ≥ n_runs {n}", path.display())));
                    }
                    if state.done[id as usize] {
                        return Err(refuse(format!("run_id {id} appears twice (second time in {})", path.display())));
                    }
                    state.done[id as usize] = true;
                    state.rows_found += 1;
                    if st.value(i) != "ok" {
                        state.failed.push(id);
                    }
                }
            }
        }
        let meta = vec![
            KeyValue::new("detumble.study_toml".to_string(), study.text.clone()),
            KeyValue::new("detumble.study_hash".to_string(), study.hash.clone()),
            KeyValue::new("detumble.resolved".to_string(), study.resolved_json().to_string()),
            KeyValue::new("detumble.master_seed".to_string(), study.seed.to_string()),
            KeyValue::new("detumble.version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
            KeyValue::new("detumble.git_rev".to_string(), git_revision().to_string()),
            KeyValue::new("detumble.shard".to_string(), format!("{}/{}", shard.k, shard.n)),
        ];
        let folder =
            ResultsFolder { root: root.to_path_buf(), shard, shard_dir, schema: schema(study), meta, identity };
        Ok((folder, state))
    }

    /// Write one chunk (rows in run_id order) to a temporary name, close it, rename.
    pub fn write_chunk(&self, study: &Study, rows: &[RunRow]) -> Result<PathBuf, StudyError> {
        let first = rows.first().map_or(0, |r| r.run_id);
        let path = self.shard_dir.join(format!("chunk-{first:012}.parquet"));
        let tmp = self.shard_dir.join(format!(".tmp-chunk-{first:012}-{}.parquet.partial", std::process::id()));
        let batch = rows_to_batch(study, &self.schema, rows).map_err(|e| parquet_err(&path, e))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_key_value_metadata(Some(self.meta.clone()))
            .build();
        let file = File::create(&tmp).map_err(|e| StudyError::io(&tmp, e))?;
        let mut w = ArrowWriter::try_new(file, self.schema.clone(), Some(props)).map_err(|e| parquet_err(&tmp, e))?;
        w.write(&batch).map_err(|e| parquet_err(&tmp, e))?;
        let file = w.into_inner().map_err(|e| parquet_err(&tmp, e))?;
        file.sync_all().map_err(|e| StudyError::io(&tmp, e))?;
        drop(file);
        fs::rename(&tmp, &path).map_err(|e| StudyError::io(&path, e))?;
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
        write_atomic_with(
            &self.shard_dir.join("_progress.json"),
            serde_json::to_string_pretty(&p).expect("json").as_bytes(),
            false,
        )?;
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
        write_atomic_with(
            &self.root.join("manifest.json"),
            serde_json::to_string_pretty(&m).expect("json").as_bytes(),
            false,
        )
    }
}
