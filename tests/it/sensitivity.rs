//! Sobol indices (`detumble sensitivity`, `detumble::study::sensitivity`) against the
//! analytic indices of the Ishigami function, run through the study engine on a test
//! executor, and the command on a mock Saltelli study.

use crate::common::{detumble, root, tmp};

use std::f64::consts::PI;

use detumble::config_error::ConfigError;
use detumble::study::runner::{RunOptions, run_study};
use detumble::study::sensitivity::sensitivity;
use detumble::study::spec::Study;
use detumble::study::summary::RunTable;
use detumble::study::{Executor, RunOutcome, RunStatus};

const A: f64 = 7.0;
const B: f64 = 0.1;

/// The Ishigami function y = sin x₁ + a sin² x₂ + b x₃⁴ sin x₁ of `plant.x1..x3` as the
/// one metric `y` of one controller `f`.
struct Ishigami;

fn inputs(doc: &toml::Table) -> Result<[f64; 3], ConfigError> {
    let plant = doc.get("plant").and_then(|p| p.as_table()).ok_or_else(|| ConfigError::new("plant", "missing"))?;
    let x = |k: &str| plant.get(k).and_then(|v| v.as_float()).ok_or_else(|| ConfigError::new(k, "missing"));
    Ok([x("x1")?, x("x2")?, x("x3")?])
}

impl Executor for Ishigami {
    fn validate(&self, doc: &toml::Table) -> Result<(), ConfigError> {
        inputs(doc).map(|_| ())
    }
    fn controllers(&self, _doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        Ok(vec!["f".into()])
    }
    fn metric_names(&self, _doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        Ok(vec!["y".into()])
    }
    fn run(&self, doc: &toml::Table, _controller: &str, _scenario_seed: u64) -> RunOutcome {
        let [x1, x2, x3] = inputs(doc).expect("validated");
        let y = x1.sin() + A * x2.sin().powi(2) + B * x3.powi(4) * x1.sin();
        RunOutcome { status: RunStatus::Ok, fail_time_s: None, fail_reason: None, metrics: vec![y] }
    }
}

/// The analytic (S1, ST) of x₁, x₂, x₃ (Ishigami & Homma 1990; Sobol' & Levitan 1999).
fn analytic() -> [(f64, f64); 3] {
    let v1 = 0.5 * (1.0 + B * PI.powi(4) / 5.0).powi(2);
    let v2 = A * A / 8.0;
    let v13 = B * B * PI.powi(8) * 8.0 / 225.0;
    let v = v1 + v2 + v13;
    [(v1 / v, (v1 + v13) / v), (v2 / v, v2 / v), (0.0, v13 / v)]
}

/// The Saltelli base sample size N of the test: 2¹² = 4096 rows, (3 + 2) · N = 20480 runs.
const N: usize = 1 << 12;

#[test]
fn ishigami_indices_match_the_analytic_values_within_their_cis_at_n_4096() {
    let factor =
        |x: &str| format!("[[study.factors]]\npath = \"plant.{x}\"\nuniform = {{ low = {}, high = {PI} }}\n", -PI);
    let text = format!(
        "[study]\nname = \"ishigami\"\nseed = 11\ndesign = \"saltelli\"\nsamples = {N}\n{}{}{}\
         [plant]\nx1 = 0.0\nx2 = 0.0\nx3 = 0.0\n[controllers.f]\n",
        factor("x1"),
        factor("x2"),
        factor("x3")
    );
    let study = Study::load(&text, &Ishigami).expect("valid study");
    assert_eq!(study.n_runs(), 5 * N as u64);
    let dir = tmp("sensitivity", "ishigami");
    let out = dir.join("results");
    run_study(&study, &Ishigami, &out, &RunOptions::default()).expect("study runs");
    let table = RunTable::read(&out).unwrap();
    let s = sensitivity(&table).unwrap();
    assert_eq!(s.len(), 3, "one row per factor");
    for (x, (s1, st)) in s.iter().zip(analytic()) {
        let name = &table.factors[x.factor];
        assert_eq!(x.n, N as u64);
        let (f, t) = (x.first_order, x.total);
        assert!(f.ci95_low <= s1 && s1 <= f.ci95_high, "{name}: S1 = {s1:.4}, estimated {f:?}");
        assert!(t.ci95_low <= st && st <= t.ci95_high, "{name}: ST = {st:.4}, estimated {t:?}");
        assert!(f.ci95_high - f.ci95_low < 0.1 && t.ci95_high - t.ci95_low < 0.1, "{name}: CIs narrow: {f:?} {t:?}");
    }
    // the same indices whatever the thread count (bootstrap seeded from the study)
    let one = dir.join("one_thread");
    run_study(&study, &Ishigami, &one, &RunOptions { threads: Some(1), ..Default::default() }).unwrap();
    assert_eq!(sensitivity(&RunTable::read(&one).unwrap()).unwrap(), s);
}

#[test]
fn the_command_writes_the_indices_and_refuses_a_design_that_is_not_saltelli() {
    let dir = tmp("sensitivity", "command");
    let salt = dir.join("saltelli");
    let study = root().join("tests/data/mock_saltelli.toml");
    assert_eq!(detumble(&["run", study.to_str().unwrap(), "--out", salt.to_str().unwrap()]).status.code(), Some(0));
    let o = detumble(&["sensitivity", salt.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let parquet = salt.join("summary/sensitivity.parquet");
    let rows = detumble::study::store::read_chunks(&[parquet], None).unwrap();
    let n: usize = rows.iter().map(|b| b.num_rows()).sum();
    // 3 sampled factors × the mock's metrics with values (settling time may have none)
    assert!(n >= 3 * 7 && n.is_multiple_of(3), "{n} rows");
    let grid = dir.join("grid");
    let gstudy = root().join("tests/data/mock_grid.toml");
    // mock_grid's panic_at = 1 points end as `error` runs: exit 3
    assert_eq!(detumble(&["run", gstudy.to_str().unwrap(), "--out", grid.to_str().unwrap()]).status.code(), Some(3));
    let o = detumble(&["sensitivity", grid.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("design = \"grid\"") && err.contains("saltelli"), "{err}");
    assert!(!grid.join("summary").exists(), "nothing written");
}
