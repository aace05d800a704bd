//! `detumble tune` with `[tune.robust]` on the mock plant (issue 17, points 3 and 4): round 0
//! is the plain tune (the same history as the file without `[tune.robust]`), each later
//! round tunes against the worst cases found so far, the per-round table is consistent
//! (`tune.json` and `rounds.parquet`), and the rounds are deterministic whatever the thread
//! count and when killed and rerun. Bad `[tune.robust]` keys exit 2 naming the key.

use crate::common::{bin, detumble, tmp};

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use arrow_array::{Array, BooleanArray, Float64Array, UInt64Array};
use detumble::study::store::canonical_rows;
use detumble::tune::history::{HistoryLayout, read_history};
use detumble::tune::search::HistoryRow;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

/// A mock tune of PD gains over 4 draws of a box (ε in [0, 1], noise amplitude in
/// [0, 0.5] N·m), J = the mean IAE, with `robust` as its `[tune.robust]` table (none when
/// empty).
fn robust_text(dt_s: f64, robust: &str) -> String {
    format!(
        r#"[study]
name = "mock_robust"
seed = 5
replicates = 1
design = "lhs"
samples = 4

[[study.factors]]
path = "plant.eps"
uniform = {{ low = 0.0, high = 1.0 }}

[[study.factors]]
path = "scenario.noise.amplitude_n_m"
uniform = {{ low = 0.0, high = 0.5 }}

[plant]
kind = "mock"
omega_rad_s = 2.0
zeta = 0.05
eps = 0.0

[scenario]
duration_s = 2.0
dt_s = {dt_s}

[scenario.noise]
amplitude_n_m = 0.1

[scenario.pulse]
amplitude_n_m = 5.0
start_s = 1.0
width_s = 0.05

[controllers.pd]
kp = 2.0
kd = 0.5

[metrics]
band_rad = 0.05

[[tune.parameters]]
path = "controllers.pd.kp"
lower = 0.5
upper = 50.0
scale = "log"

[[tune.parameters]]
path = "controllers.pd.kd"
lower = 0.1
upper = 20.0
scale = "log"

[[tune.objective]]
metric = "iae_rad_s"
statistic = "mean"

[[tune.constraints]]
metric = "peak_torque_n_m"
statistic = "max"
upper = 8.0

[tune.validation]
seed = 6
samples = 8

[tune.search]
method = "nelder-mead"
budget = 14
seed = 1
{robust}
"#
    )
}

const ROBUST: &str = "[tune.robust]\nrounds = 3\nbudget = 24\ntolerance = 0.0\n";

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn tune(file: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut a = vec!["tune", file.to_str().unwrap(), "--out", out.to_str().unwrap()];
    a.extend_from_slice(extra);
    detumble(&a)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("tune.json")).unwrap()).unwrap()
}

/// The tune history in `dir` without its wall times.
fn history(dir: &Path) -> Vec<HistoryRow> {
    let layout = HistoryLayout {
        parameters: vec!["controllers.pd.kp".into(), "controllers.pd.kd".into()],
        constraints: vec!["max(peak_torque_n_m)".into()],
        problem: String::new(),
    };
    let mut rows = read_history(&dir.join("history.parquet"), &layout).unwrap();
    for r in &mut rows {
        r.evaluation.wall_time_s = 0.0;
    }
    rows
}

/// Everything deterministic a robust tune leaves: every round's tune history, tune.json,
/// best.toml and the validation rows.
fn outputs(out: &Path) -> String {
    let rounds = json(out)["robust"]["rounds"].as_array().unwrap().len();
    let histories: Vec<String> =
        (0..rounds).map(|r| format!("{:?}", history(&out.join(format!("round-{r}"))))).collect();
    let read = |f: &str| std::fs::read_to_string(out.join(f)).unwrap();
    format!(
        "{histories:?}\n{}\n{}\n{:?}",
        read("tune.json"),
        read("best.toml"),
        canonical_rows(&out.join("validation")).unwrap()
    )
}

#[test]
fn a_robust_tune_grows_its_worst_case_set_round_by_round_from_the_plain_tune() {
    let d = tmp("tune_robust", "rounds");
    let (plain_file, robust_file) =
        (write(&d, "plain.toml", &robust_text(0.002, "")), write(&d, "robust.toml", &robust_text(0.002, ROBUST)));
    let (plain, robust) = (d.join("plain"), d.join("robust"));
    assert_eq!(tune(&plain_file, &plain, &[]).status.code(), Some(0));
    let o = tune(&robust_file, &robust, &["--progress-secs", "0.000001"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("progress: round 0: 1/14 evaluations") && err.contains("round 0: best J = "), "{err}");

    // round 0 is the plain tune
    assert_eq!(history(&robust.join("round-0")), history(&plain));
    let j = json(&robust);
    let r = &j["robust"];
    let rounds = r["rounds"].as_array().unwrap();
    assert!(!rounds.is_empty() && rounds.len() <= 3, "{r:#}");
    // the plain best of tune.json is round 0's best, in best.toml as pd_plain
    let plain_best = json(&plain)["best"].clone();
    let best_toml: toml::Table = std::fs::read_to_string(robust.join("best.toml")).unwrap().parse().unwrap();
    let controllers = best_toml["controllers"].as_table().unwrap();
    assert_eq!(controllers.keys().collect::<Vec<_>>(), ["pd", "pd_plain", "pd_tuned"]);
    assert_eq!(controllers["pd_plain"]["kp"].as_float(), plain_best["controllers.pd.kp"].as_f64());
    assert_eq!(controllers["pd_tuned"]["kd"].as_float(), j["best"]["controllers.pd.kd"].as_f64());

    for (k, round) in rounds.iter().enumerate() {
        assert_eq!(round["round"], k as u64);
        assert_eq!(round["scenarios_in_set"], k as u64, "round {k} tunes against the worst cases of rounds < k");
        let last = k + 1 == rounds.len();
        // a round goes on only when its worst case beats the set's worst (tolerance 0)
        assert_eq!(round["added"].as_bool(), Some(!last), "{round:#}");
        let gap = &round["gap"];
        let beats = gap == "inf" || gap.as_f64().unwrap() > 0.0;
        if !last {
            assert!(beats, "{round:#}");
            let wc = round["worst_case"].as_f64().unwrap();
            assert!((wc - round["set_worst"].as_f64().unwrap() - gap.as_f64().unwrap()).abs() < 1e-12, "{round:#}");
        }
        // each worst-case search left its own outputs, its worst scenario as a study file
        let wc = robust.join(format!("round-{k}/worst_case"));
        assert!(wc.join("history.parquet").exists() && wc.join("worst_case.json").exists());
        let scenario: toml::Table = std::fs::read_to_string(wc.join("worst.toml")).unwrap().parse().unwrap();
        let eps = scenario["plant"]["eps"].as_float().unwrap();
        assert_eq!(Some(eps), round["scenario"]["plant.eps"].as_f64());
    }
    if rounds.len() < 3 {
        assert!(r["stop"].as_str().unwrap().contains("≤ tolerance"), "{r:#}");
    }
    assert_eq!(r["worst_cases_found"], rounds.len() as u64);
    assert!(r["plain"]["worst_over_found"].as_f64().is_some() && r["robust"]["validation_mean"].as_f64().is_some());

    // the table as Parquet: the same rounds
    let file = std::fs::File::open(robust.join("rounds.parquet")).unwrap();
    let batch = ParquetRecordBatchReaderBuilder::try_new(file).unwrap().build().unwrap().next().unwrap().unwrap();
    assert_eq!(batch.num_rows(), rounds.len());
    let col = |name: &str| batch.column_by_name(name).unwrap_or_else(|| panic!("no column {name}")).clone();
    let evaluations = col("tune_evaluations");
    let evaluations = evaluations.as_any().downcast_ref::<UInt64Array>().unwrap();
    let added = col("added");
    let added = added.as_any().downcast_ref::<BooleanArray>().unwrap();
    let eps = col("plant.eps");
    let eps = eps.as_any().downcast_ref::<Float64Array>().unwrap();
    for (k, round) in rounds.iter().enumerate() {
        assert_eq!(evaluations.value(k), round["tune_evaluations"].as_u64().unwrap());
        assert_eq!(added.value(k), round["added"].as_bool().unwrap());
        assert_eq!(eps.value(k), round["scenario"]["plant.eps"].as_f64().unwrap());
    }
    assert_eq!(eps.null_count(), 0);
}

#[test]
fn a_robust_tune_is_the_same_on_1_and_2_threads_and_when_killed_and_rerun() {
    let d = tmp("tune_robust", "determinism");
    // slower runs, so that the kills land inside the rounds
    let file = write(&d, "robust.toml", &robust_text(0.0001, ROBUST));
    let (one, two, killed) = (d.join("one"), d.join("two"), d.join("killed"));
    assert_eq!(tune(&file, &one, &["--threads", "1"]).status.code(), Some(0));
    assert_eq!(tune(&file, &two, &["--threads", "2"]).status.code(), Some(0));
    assert_eq!(outputs(&one), outputs(&two));
    // kill inside round 0's tune, inside its worst-case search, and inside round 1
    let points =
        [("round-0/history.parquet", 5), ("round-0/worst_case/history.parquet", 3), ("round-1/history.parquet", 4)];
    let mut killed_at = Vec::new();
    for (file_name, rows) in points {
        let mut child = Command::new(bin())
            .args(["tune", file.to_str().unwrap(), "--out", killed.to_str().unwrap()])
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = std::time::Instant::now();
        let len = || std::fs::read(killed.join(file_name)).ok().map_or(0, |_| count_rows(&killed.join(file_name)));
        while len() < rows && t0.elapsed().as_secs() < 120 {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        child.kill().unwrap();
        child.wait().unwrap();
        killed_at.push(len());
    }
    assert!(!killed.join("tune.json").exists(), "the last kill landed before the end ({killed_at:?})");
    let o = tune(&file, &killed, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(outputs(&killed), outputs(&one));
}

/// Rows of a Parquet file (0 while it is not readable).
fn count_rows(path: &Path) -> usize {
    let Ok(file) = std::fs::File::open(path) else { return 0 };
    ParquetRecordBatchReaderBuilder::try_new(file).map_or(0, |b| b.metadata().file_metadata().num_rows() as usize)
}

#[test]
fn bad_robust_keys_exit_2_naming_the_key_and_write_nothing() {
    let d = tmp("tune_robust", "bad");
    let cases = [
        ("[tune.robust]\nrounds = 0\nbudget = 5\ntolerance = 0.0\n", "tune.robust.rounds"),
        ("[tune.robust]\nrounds = 2\nbudget = 0\ntolerance = 0.0\n", "tune.robust.budget"),
        ("[tune.robust]\nrounds = 2\nbudget = 5\ntolerance = -1.0\n", "tune.robust.tolerance"),
        ("[tune.robust]\nrounds = 2\nbudget = 5\ntolerance = 0.0\nmetric = \"nope\"\n", "tune.robust.metric"),
        ("[tune.robust]\nrounds = 2\nbudget = 5\ntolerance = 0.0\nround = 3\n", "tune.robust"),
        ("[tune.robust]\nbudget = 5\ntolerance = 0.0\n", "tune.robust"),
    ];
    for (i, (robust, key)) in cases.iter().enumerate() {
        let file = write(&d, &format!("bad{i}.toml"), &robust_text(0.002, robust));
        let out = d.join(format!("out{i}"));
        let o = tune(&file, &out, &[]);
        assert_eq!(o.status.code(), Some(2), "{robust}: {}", stderr(&o));
        assert!(stderr(&o).contains(key), "{robust}: {}", stderr(&o));
        assert!(!out.exists(), "{robust}: nothing is written");
    }
    // a box without ranges: the worst-case search has nothing to search
    let fixed = robust_text(0.002, ROBUST)
        .replace("design = \"lhs\"\nsamples = 4", "design = \"grid\"")
        .replace("uniform = { low = 0.0, high = 0.5 }", "values = [0.1]")
        .replace("uniform = { low = 0.0, high = 1.0 }", "values = [0.2]")
        .replace("samples = 8", "replicates = 2");
    let file = write(&d, "fixed.toml", &fixed);
    let o = tune(&file, &d.join("fixed"), &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("study.factors"), "{}", stderr(&o));
}
