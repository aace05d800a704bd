//! `history.parquet`: one row per evaluation of a tune, in evaluation order; the
//! checkpoint a resumed tune replays ([`super::search`]).
//!
//! Columns: `index` (u64), `start` (u32), `iteration` (u64), one f64 per coordinate (named
//! by [`super::space::ParameterSpace::coordinate_names`], physical values), `status`
//! (`ok`, `infeasible`, `failed`), `reason` (null when ok), `objective` (null unless ok),
//! one f64 per constraint (named `<statistic>(<metric>)`, null unless ok), `runs`,
//! `failed_runs` (u64), `cost` (the solver's penalised cost) and `wall_time_s`. Values
//! round-trip bit for bit. The file is rewritten whole after every batch (a tune's history
//! is small), to a temporary name, fsynced and renamed.

use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, RecordBatch, RecordBatchReader, StringArray, UInt32Array, UInt64Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use super::TuneError;
use super::objective::{Evaluation, Status};
use super::search::HistoryRow;
use super::spec::TuneSpec;
use crate::atomic_write;
use crate::study::StudyError;
use crate::study::store::{col, open_chunk};

/// The variable columns of a tune's history (its coordinates and constraints) and what
/// its candidates are evaluated on.
#[derive(Debug, Clone, PartialEq)]
pub struct HistoryLayout {
    /// One column per coordinate.
    pub parameters: Vec<String>,
    /// One column per constraint.
    pub constraints: Vec<String>,
    /// What the candidates are evaluated on (e.g. the training study's hash and the tuned
    /// controller), kept as the file's `detumble.problem` metadata: a history of another
    /// problem with the same columns is refused, not replayed. Empty (here or in the file,
    /// e.g. a history written before the key existed): not checked.
    pub problem: String,
}

/// The history file's metadata key of [`HistoryLayout::problem`].
const PROBLEM_KEY: &str = "detumble.problem";

impl HistoryLayout {
    /// The layout of `spec`'s history.
    pub fn of(spec: &TuneSpec) -> Self {
        HistoryLayout {
            parameters: spec.space.coordinate_names(),
            constraints: spec.objective.constraint_names(),
            problem: String::new(),
        }
    }

    /// The layout of `spec`'s history on `problem` (see [`HistoryLayout::problem`]).
    pub fn of_problem(spec: &TuneSpec, problem: impl Into<String>) -> Self {
        HistoryLayout { problem: problem.into(), ..Self::of(spec) }
    }

    fn schema(&self) -> SchemaRef {
        let f64_field = |name: &str, nullable| Field::new(name, DataType::Float64, nullable);
        let mut fields = vec![
            Field::new("index", DataType::UInt64, false),
            Field::new("start", DataType::UInt32, false),
            Field::new("iteration", DataType::UInt64, false),
        ];
        fields.extend(self.parameters.iter().map(|p| f64_field(p, false)));
        fields.push(Field::new("status", DataType::Utf8, false));
        fields.push(Field::new("reason", DataType::Utf8, true));
        fields.push(f64_field("objective", true));
        fields.extend(self.constraints.iter().map(|c| f64_field(c, true)));
        fields.push(Field::new("runs", DataType::UInt64, false));
        fields.push(Field::new("failed_runs", DataType::UInt64, false));
        fields.push(f64_field("cost", false));
        fields.push(f64_field("wall_time_s", false));
        let metadata = std::collections::HashMap::from([(PROBLEM_KEY.to_string(), self.problem.clone())]);
        Arc::new(Schema::new_with_metadata(fields, metadata))
    }
}

fn parquet_error(path: &Path, e: impl std::fmt::Display) -> TuneError {
    TuneError::Study(StudyError::Parquet { path: path.to_path_buf(), msg: e.to_string() })
}

/// Write the history to `path` (atomically).
pub fn write_history(path: &Path, layout: &HistoryLayout, rows: &[HistoryRow]) -> Result<(), TuneError> {
    let schema = layout.schema();
    let batch = RecordBatch::try_new(schema.clone(), columns(layout, rows)).map_err(|e| parquet_error(path, e))?;
    let props = WriterProperties::builder().set_compression(Compression::SNAPPY).build();
    let mut w = ArrowWriter::try_new(Vec::new(), schema, Some(props)).map_err(|e| parquet_error(path, e))?;
    w.write(&batch).map_err(|e| parquet_error(path, e))?;
    let bytes = w.into_inner().map_err(|e| parquet_error(path, e))?;
    write_file(path, &bytes)
}

/// The one place a tune writes a file: through the crate's atomic writer (temporary name,
/// fsync, rename).
fn write_file(path: &Path, bytes: &[u8]) -> Result<(), TuneError> {
    atomic_write::write_file(path, bytes).map_err(|e| TuneError::Study(StudyError::io(path, e)))
}

fn columns(layout: &HistoryLayout, rows: &[HistoryRow]) -> Vec<ArrayRef> {
    let f64s = |f: &dyn Fn(&HistoryRow) -> f64| -> ArrayRef { Arc::new(rows.iter().map(f).collect::<Float64Array>()) };
    let nullable = |f: &dyn Fn(&HistoryRow) -> f64| -> ArrayRef {
        Arc::new(rows.iter().map(|r| (r.evaluation.status == Status::Scored).then(|| f(r))).collect::<Float64Array>())
    };
    let u64s = |f: &dyn Fn(&HistoryRow) -> u64| -> ArrayRef { Arc::new(rows.iter().map(f).collect::<UInt64Array>()) };
    let mut cols = vec![
        u64s(&|r| r.index),
        Arc::new(rows.iter().map(|r| r.start).collect::<UInt32Array>()) as ArrayRef,
        u64s(&|r| r.iteration),
    ];
    cols.extend((0..layout.parameters.len()).map(|k| f64s(&|r| r.parameters[k])));
    cols.push(Arc::new(rows.iter().map(|r| Some(r.evaluation.status.label())).collect::<StringArray>()));
    cols.push(Arc::new(rows.iter().map(|r| r.evaluation.status.reason()).collect::<StringArray>()));
    cols.push(nullable(&|r| r.evaluation.objective));
    cols.extend((0..layout.constraints.len()).map(|j| nullable(&|r| r.evaluation.constraints[j])));
    cols.push(u64s(&|r| r.evaluation.runs));
    cols.push(u64s(&|r| r.evaluation.failed_runs));
    cols.push(f64s(&|r| r.cost));
    cols.push(f64s(&|r| r.evaluation.wall_time_s));
    cols
}

/// Read a history written by [`write_history`]; its columns must be `layout`'s (else it
/// is another tune's history: refused).
pub fn read_history(path: &Path, layout: &HistoryLayout) -> Result<Vec<HistoryRow>, TuneError> {
    let reader = open_chunk(path, None)?;
    let expected = layout.schema();
    let names = |s: &Schema| s.fields().iter().map(|f| f.name().clone()).collect::<Vec<_>>();
    let problem = recorded_problem(path)?;
    if !layout.problem.is_empty() && !problem.is_empty() && problem != layout.problem {
        return Err(TuneError::History {
            index: 0,
            reason: format!(
                "{}: the history of another problem ({problem:?}), this one is {:?}",
                path.display(),
                layout.problem
            ),
        });
    }
    if names(&reader.schema()) != names(&expected) {
        return Err(TuneError::History {
            index: 0,
            reason: format!(
                "{}: columns {:?}, this tune's are {:?}",
                path.display(),
                names(&reader.schema()),
                names(&expected)
            ),
        });
    }
    let mut rows = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| parquet_error(path, e))?;
        rows.extend(batch_rows(&batch, layout).map_err(|e| parquet_error(path, e))?);
    }
    Ok(rows)
}

/// The `detumble.problem` a history file was written for ("" if none).
fn recorded_problem(path: &Path) -> Result<String, TuneError> {
    let file = std::fs::File::open(path).map_err(|e| TuneError::Study(StudyError::io(path, e)))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| parquet_error(path, e))?;
    Ok(builder.schema().metadata().get(PROBLEM_KEY).cloned().unwrap_or_default())
}

fn batch_rows(b: &RecordBatch, layout: &HistoryLayout) -> Result<Vec<HistoryRow>, String> {
    let typed = |name: &str| format!("column {name} missing or of the wrong type");
    let u64s = |name: &str| col::<UInt64Array>(b, name).ok_or_else(|| typed(name));
    let f64s = |name: &str| col::<Float64Array>(b, name).ok_or_else(|| typed(name));
    let strs = |name: &str| col::<StringArray>(b, name).ok_or_else(|| typed(name));
    let (index, iteration, runs, failed) = (u64s("index")?, u64s("iteration")?, u64s("runs")?, u64s("failed_runs")?);
    let start = col::<UInt32Array>(b, "start").ok_or_else(|| typed("start"))?;
    let parameters = layout.parameters.iter().map(|p| f64s(p)).collect::<Result<Vec<_>, _>>()?;
    let constraints = layout.constraints.iter().map(|c| f64s(c)).collect::<Result<Vec<_>, _>>()?;
    let (status, reason, objective) = (strs("status")?, strs("reason")?, f64s("objective")?);
    let (cost, wall) = (f64s("cost")?, f64s("wall_time_s")?);
    (0..b.num_rows())
        .map(|i| {
            let why = || reason.value(i).to_string(); // written for every row not ok
            let status = match status.value(i) {
                "ok" => Status::Scored,
                "infeasible" => Status::Infeasible { reason: why() },
                "failed" => Status::Failed { reason: why() },
                other => return Err(format!("row {i}: unknown status \"{other}\"")),
            };
            let scored = status == Status::Scored;
            let evaluation = Evaluation {
                objective: if scored { objective.value(i) } else { f64::NAN },
                constraints: if scored { constraints.iter().map(|c| c.value(i)).collect() } else { Vec::new() },
                status,
                runs: runs.value(i),
                failed_runs: failed.value(i),
                wall_time_s: wall.value(i),
            };
            Ok(HistoryRow {
                index: index.value(i),
                start: start.value(i),
                iteration: iteration.value(i),
                parameters: parameters.iter().map(|p| p.value(i)).collect(),
                evaluation,
                cost: cost.value(i),
            })
        })
        .collect()
}
