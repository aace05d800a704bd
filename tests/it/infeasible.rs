//! Infeasible design points are a status: a controller that cannot be built from a design
//! point's swept values gives rows with status `infeasible` and the reason, the other
//! controllers run, and `summarize` counts those rows apart; what is wrong in the file
//! itself (a fixed γ below its bound) still refuses the study. Drives the `detumble` binary
//! on the real 2-link arm (runs of 0.2 s: well under a second in all).

use crate::common::{detumble, tmp};

use std::fs::File;
use std::path::Path;
use std::process::Output;

use arrow_array::{Array, Float64Array, RecordBatch, StringArray, UInt64Array};
use detumble::study::store::{col, read_batches};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

/// γ of `hinf` swept over [5.0, 5.4, 5.5, 6.0] across its bound √30 = 5.477, 2 replicates,
/// controllers `backstepping` and `hinf`: 16 runs, 4 of them infeasible.
const ACROSS: &str = include_str!("../data/sim_gamma_across_bound.toml");

fn code(o: &Output) -> i32 {
    o.status.code().expect("exit code")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Write `text` as `<dir>/study.toml` and run it into `<dir>/out`.
fn run(dir: &Path, text: &str) -> Output {
    let study = dir.join("study.toml");
    std::fs::write(&study, text).unwrap();
    detumble(&["run", study.to_str().unwrap(), "--out", dir.join("out").to_str().unwrap()])
}

/// One run row: controller, the factor's value, status, fail_reason, fail_time_s, rms_error_rad.
struct Row {
    controller: String,
    factor: f64,
    status: String,
    reason: Option<String>,
    fail_time_s: Option<f64>,
    rms_error_rad: Option<f64>,
}

fn rows(out: &Path, factor_column: &str) -> Vec<Row> {
    let mut rows = Vec::new();
    for b in read_batches(out, None).unwrap() {
        let ctrl = col::<StringArray>(&b, "controller").unwrap();
        let factor = col::<Float64Array>(&b, factor_column).unwrap();
        let st = col::<StringArray>(&b, "status").unwrap();
        let why = col::<StringArray>(&b, "fail_reason").unwrap();
        let t = col::<Float64Array>(&b, "fail_time_s").unwrap();
        let rms = col::<Float64Array>(&b, "rms_error_rad").unwrap();
        let opt = |a: &Float64Array, i: usize| (!a.is_null(i)).then(|| a.value(i));
        for i in 0..b.num_rows() {
            rows.push(Row {
                controller: ctrl.value(i).to_string(),
                factor: factor.value(i),
                status: st.value(i).to_string(),
                reason: (!why.is_null(i)).then(|| why.value(i).to_string()),
                fail_time_s: opt(t, i),
                rms_error_rad: opt(rms, i),
            });
        }
    }
    rows
}

/// Check that the rows of `infeasible_controller` where `infeasible(factor)` are infeasible
/// with a reason containing each of `why` and null failure time and metrics, and that every
/// other row ran to the end; returns the number of infeasible rows.
fn check_rows(rows: &[Row], infeasible_controller: &str, infeasible: impl Fn(f64) -> bool, why: &[&str]) -> usize {
    let mut n = 0;
    for r in rows {
        if r.controller == infeasible_controller && infeasible(r.factor) {
            n += 1;
            assert_eq!(r.status, "infeasible", "{} at {}: {:?}", r.controller, r.factor, r.reason);
            let reason = r.reason.as_deref().expect("an infeasible row says why");
            for w in why {
                assert!(reason.contains(w), "reason of {} at {} does not name `{w}`: {reason}", r.controller, r.factor);
            }
            assert_eq!((r.fail_time_s, r.rms_error_rad), (None, None), "an infeasible run has no time or metrics");
        } else {
            assert_eq!(r.status, "ok", "{} at {}: {:?}", r.controller, r.factor, r.reason);
            assert!(r.rms_error_rad.is_some_and(f64::is_finite));
        }
    }
    n
}

#[test]
fn a_gamma_sweep_across_the_bound_gives_infeasible_rows_for_that_controller_only() {
    let d = tmp("infeasible", "gamma");
    let o = run(&d, ACROSS);
    assert_eq!(code(&o), 3, "infeasible runs are not ok: {}", stderr(&o));
    assert!(stderr(&o).contains("4 not ok (4 infeasible)"), "{}", stderr(&o));
    let rows = rows(&d.join("out"), "controllers_hinf_gamma");
    assert_eq!(rows.len(), 16);
    let why = ["controllers.hinf.gamma", "γ = 5", "not above √λmax(R) = 5.477", "smallest feasible γ"];
    let n = check_rows(&rows, "hinf", |gamma| gamma < 30f64.sqrt(), &why);
    assert_eq!(n, 4, "γ = 5.0 and 5.4, 2 replicates each");
    let validate = detumble(&["validate", d.join("study.toml").to_str().unwrap(), "--quiet"]);
    assert_eq!(code(&validate), 0, "{}", stderr(&validate));
    assert!(stderr(&validate).contains("= 16 runs, 4 infeasible"), "{}", stderr(&validate));
}

#[test]
fn a_swept_observer_exponent_outside_the_unit_interval_gives_infeasible_rows() {
    let d = tmp("infeasible", "exponent");
    let text = ACROSS.replacen(
        "path = \"controllers.hinf.gamma\"\nvalues = [5.0, 5.4, 5.5, 6.0]",
        "path = \"controllers.backstepping.observer.a1\"\nvalues = [0.04, 1.5, 0.5, -0.2]",
        1,
    );
    assert_ne!(text, ACROSS);
    let o = run(&d, &text);
    assert_eq!(code(&o), 3, "{}", stderr(&o));
    let rows = rows(&d.join("out"), "controllers_backstepping_observer_a1");
    let n = check_rows(&rows, "backstepping", |a1| !(a1 > 0.0 && a1 < 1.0), &["controllers.backstepping.observer.a1"]);
    assert_eq!(n, 4, "a1 = 1.5 and −0.2, 2 replicates each");
}

/// What is wrong in the file itself is refused before anything runs: a fixed γ below its
/// bound, and a swept one whose value in the file (the base document) is below it.
#[test]
fn an_infeasible_gamma_in_the_file_still_refuses_the_study_with_nothing_written() {
    let fixed = ACROSS
        .replacen("path = \"controllers.hinf.gamma\"", "path = \"plant.eps\"", 1)
        .replacen("values = [5.0, 5.4, 5.5, 6.0]", "values = [0.0, 0.5]", 1)
        .replacen("gamma = 6.0", "gamma = 5.0", 1);
    let swept_from_infeasible = ACROSS.replacen("gamma = 6.0", "gamma = 5.0", 1);
    for (name, text) in [("fixed", fixed), ("base", swept_from_infeasible)] {
        assert_ne!(text, ACROSS);
        let d = tmp("infeasible", name);
        let o = run(&d, &text);
        assert_eq!(code(&o), 2, "{name}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("controllers.hinf.gamma: infeasible: γ = 5 is not above"),
            "{name}: {}",
            stderr(&o)
        );
        assert!(!d.join("out").exists(), "{name}: a refused study writes nothing");
    }
}

fn read_parquet(path: &Path) -> Vec<RecordBatch> {
    let reader = ParquetRecordBatchReaderBuilder::try_new(File::open(path).unwrap()).unwrap().build().unwrap();
    reader.collect::<Result<_, _>>().unwrap()
}

#[test]
fn summarize_counts_infeasible_rows_apart_from_failures() {
    let d = tmp("infeasible", "summary");
    assert_eq!(code(&run(&d, ACROSS)), 3);
    let out = d.join("out");
    let s = detumble(&["summarize", out.to_str().unwrap()]);
    assert_eq!(code(&s), 0, "{}", stderr(&s));
    let mut seen = 0;
    for b in read_parquet(&out.join("summary/summary.parquet")) {
        let ctrl = col::<StringArray>(&b, "controller").unwrap();
        let point = col::<UInt64Array>(&b, "design_point").unwrap();
        let metric = col::<StringArray>(&b, "metric").unwrap();
        let n_runs = col::<UInt64Array>(&b, "n_runs").unwrap();
        let n_infeasible = col::<UInt64Array>(&b, "n_infeasible").expect("an n_infeasible column");
        let n_failed = col::<UInt64Array>(&b, "n_failed").unwrap();
        let rate = col::<Float64Array>(&b, "failure_rate").unwrap();
        let n = col::<UInt64Array>(&b, "n").unwrap();
        for i in (0..b.num_rows()).filter(|&i| metric.value(i) == "rms_error_rad") {
            seen += 1;
            let counts = (n_runs.value(i), n_infeasible.value(i), n_failed.value(i), n.value(i));
            let rate = (!rate.is_null(i)).then(|| rate.value(i));
            let whole = point.is_null(i);
            match (ctrl.value(i), whole) {
                // over all points: 8 runs, 4 infeasible, the 4 feasible all ok
                ("hinf", true) => assert_eq!((counts, rate), ((8, 4, 0, 4), Some(0.0))),
                ("backstepping", true) => assert_eq!((counts, rate), ((8, 0, 0, 8), Some(0.0))),
                // γ = 5.0 and 5.4: no feasible run, no failure rate
                ("hinf", false) if point.value(i) < 2 => assert_eq!((counts, rate), ((2, 2, 0, 0), None)),
                (_, false) => assert_eq!((counts, rate), ((2, 0, 0, 2), Some(0.0))),
                other => panic!("unexpected row {other:?}"),
            }
        }
    }
    assert_eq!(seen, 2 + 2 * 4, "two overall rows and one per controller and design point");
    let md = std::fs::read_to_string(out.join("summary/summary.md")).unwrap();
    assert!(md.contains("| infeasible | 4 |"), "{md}");
    assert!(md.contains("| rms_error_rad | hinf | 8 | 4 | 0 % |"), "{md}");
}

/// `run --shard K/N` counts the infeasible runs of its shard: the `hinf` runs have odd
/// run ids (controller index 1 of 2), so shard 1/2 holds all 4 and shard 0/2 none.
#[test]
fn the_final_line_counts_the_infeasible_runs_of_its_shard() {
    let d = tmp("infeasible", "shards");
    let study = d.join("study.toml");
    std::fs::write(&study, ACROSS).unwrap();
    let out = d.join("out");
    for (shard, code_wanted, line) in [("0/2", 0, "0 not ok (0 infeasible)"), ("1/2", 3, "4 not ok (4 infeasible)")] {
        let o = detumble(&["run", study.to_str().unwrap(), "--out", out.to_str().unwrap(), "--shard", shard]);
        assert_eq!(code(&o), code_wanted, "{shard}: {}", stderr(&o));
        assert!(stderr(&o).contains(line), "{shard}: {}", stderr(&o));
    }
}
