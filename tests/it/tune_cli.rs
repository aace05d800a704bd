//! `detumble tune` on the mock plant: a malformed `[tune]` refused before anything is
//! written, the outputs of a tune (history, tune.json, best.toml, validation/, the
//! convergence plot), `detumble run best.toml` reproducing validation/, resume from a
//! truncated history, and the same history on 1 and 2 threads.

use crate::common::{detumble, tmp};

use std::path::{Path, PathBuf};
use std::process::Output;

use detumble::study::store::canonical_rows;
use detumble::study::summary::RunTable;
use detumble::tune::history::{HistoryLayout, read_history, write_history};
use detumble::tune::search::HistoryRow;

/// A mock tune: PD gains kp, kd (log scale) minimising the mean IAE over 6 training runs
/// (ε uniform in [0, 1], torque noise), peak torque ≤ 20 N·m; validation: 12 runs drawn
/// with another seed. `tune_extra` is appended to `[tune.search]`.
pub(crate) fn tune_text(budget: u64, tune_extra: &str) -> String {
    format!(
        r#"[study]
name = "mock_tune"
seed = 5
replicates = 2
design = "random"
samples = 3

[[study.factors]]
path = "plant.eps"
uniform = {{ low = 0.0, high = 1.0 }}

[plant]
kind = "mock"
omega_rad_s = 2.0
zeta = 0.05
eps = 0.0

[scenario]
duration_s = 2.0
dt_s = 0.002

[scenario.noise]
amplitude_n_m = 0.1

[controllers.pd]
kp = 4.0
kd = 2.0

[controllers.other]
kp = 1.0
kd = 1.0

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
upper = 20.0

[tune.validation]
seed = 6
replicates = 4

[tune.search]
method = "nelder-mead"
budget = {budget}
seed = 1
{tune_extra}
"#
    )
}

fn write(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("tune.toml");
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

fn layout() -> HistoryLayout {
    HistoryLayout {
        parameters: vec!["controllers.pd.kp".into(), "controllers.pd.kd".into()],
        constraints: vec!["max(peak_torque_n_m)".into()],
        problem: String::new(),
    }
}

/// The history without its wall times (the one value that is not deterministic).
fn history(out: &Path) -> Vec<HistoryRow> {
    let mut rows = read_history(&out.join("history.parquet"), &layout()).unwrap();
    for r in &mut rows {
        r.evaluation.wall_time_s = 0.0;
    }
    rows
}

fn json(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("tune.json")).unwrap()).unwrap()
}

#[test]
fn a_malformed_tune_exits_2_naming_the_key_and_writes_nothing() {
    let d = tmp("tune_cli", "malformed");
    let good = tune_text(10, "");
    let cases = [
        (good.replace("controllers.pd.kd\"\nlower", "controllers.pd.kx\"\nlower"), "tune.parameters[1].path"),
        (good.replace("lower = 0.5\nupper = 50.0", "lower = 50.0\nupper = 50.0"), "tune.parameters[0].lower"),
        (good.replace("lower = 0.1\nupper = 20.0", "lower = 0.0\nupper = 20.0"), "tune.parameters[1].lower"),
        (good.replace("statistic = \"mean\"", "statistic = \"median\""), "tune.objective[0].statistic"),
        (good.replace("budget = 10", "budget = 0"), "tune.search.budget"),
        (good.replace("statistic = \"mean\"", "statistic = \"quantile\"\nq = 1.5"), "tune.objective[0].q"),
        (good.replace("seed = 6", "seed = 5"), "tune.validation.seed"),
        (good.replace("replicates = 4", "replicates = 4\ndraws = 3"), "tune.validation"),
        (good.replace("lower = 0.5\nupper = 50.0", "lower = 5.0\nupper = 50.0"), "tune.parameters[0]"),
    ];
    // an existing output folder with a file in it: left as it was
    let out = d.join("out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("keep.txt"), "mine").unwrap();
    for (text, key) in cases {
        assert_ne!(text, good, "the case changes the file ({key})");
        let o = tune(&write(&d, &text), &out, &[]);
        assert_eq!(o.status.code(), Some(2), "{key}: {}", stderr(&o));
        assert!(stderr(&o).contains(key), "{key} not named: {}", stderr(&o));
        let entries: Vec<_> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(entries, ["keep.txt"], "{key}: nothing written");
        let fresh = d.join("fresh");
        assert_eq!(tune(&write(&d, &text), &fresh, &[]).status.code(), Some(2));
        assert!(!fresh.exists(), "{key}: --out not created");
    }
}

#[test]
fn a_tune_improves_on_its_start_and_best_toml_reproduces_its_validation() {
    let d = tmp("tune_cli", "outputs");
    let file = write(&d, &tune_text(25, ""));
    let out = d.join("out");
    let o = tune(&file, &out, &["--threads", "2"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let j = json(&out);
    assert_eq!(j["evaluations"], 25, "{j}");
    assert_eq!(j["stop"], "evaluation budget spent");
    let (train, val) = (&j["training"], &j["validation"]);
    let value = |v: &serde_json::Value| v["value"].as_f64().unwrap();
    assert!(value(&train["best"]) < value(&train["start"]), "{j}");
    assert!(value(&val["best"]) < value(&val["start"]), "{j}");
    let diff = &val["start_minus_best"];
    assert!((value(diff) - (value(&val["start"]) - value(&val["best"]))).abs() < 1e-9, "{j}");
    assert!(diff["ci95"][0].as_f64().unwrap() > 0.0, "the improvement is beyond its CI: {j}");
    assert_ne!(j["best"], j["start"]);
    // the constraint on validation: the max peak torque of each controller's validation runs
    let table = RunTable::read(&out.join("validation")).unwrap();
    let peak = table.metrics.iter().position(|m| m == "peak_torque_n_m").unwrap();
    let max_of = |name: &str| {
        let c = table.controllers.iter().position(|n| n == name).unwrap();
        (0..table.len())
            .filter(|&i| table.controller[i] == c)
            .map(|i| table.metric_values[peak][i])
            .fold(f64::MIN, f64::max)
    };
    let constraint = &val["constraints"][0];
    assert_eq!(
        (constraint["metric"].as_str(), constraint["statistic"].as_str()),
        (Some("peak_torque_n_m"), Some("max"))
    );
    assert_eq!(constraint["start"].as_f64(), Some(max_of("pd")), "{j}");
    assert_eq!(constraint["best"].as_f64(), Some(max_of("pd_tuned")), "{j}");
    assert_eq!(constraint["met_by_best"].as_bool(), Some(max_of("pd_tuned") <= 20.0), "{j}");
    assert_eq!(val["best_feasible"].as_bool(), Some(max_of("pd_tuned") <= 20.0 && val["failed_runs"]["best"] == 0));
    for f in ["history.parquet", "best.toml", "convergence.png", "convergence.svg", "validation/summary/summary.md"] {
        assert!(out.join(f).exists(), "{f}");
    }
    // the history: 25 rows, its best the tune.json's
    let rows = history(&out);
    assert_eq!(rows.len(), 25);
    let best = j["best_index"].as_u64().unwrap() as usize;
    assert_eq!(j["best"]["controllers.pd.kp"].as_f64(), Some(rows[best].parameters[0]));
    // best.toml: the tuned and the starting controller, on 12 validation draws each
    let best_toml: toml::Table = std::fs::read_to_string(out.join("best.toml")).unwrap().parse().unwrap();
    let controllers = best_toml["controllers"].as_table().unwrap();
    assert_eq!(controllers.keys().collect::<Vec<_>>(), ["pd", "pd_tuned"]);
    assert_eq!(controllers["pd"]["kp"].as_float(), Some(4.0));
    assert_eq!(controllers["pd_tuned"]["kp"].as_float(), Some(rows[best].parameters[0]));
    assert_eq!(best_toml["study"]["seed"].as_integer(), Some(6));
    // `detumble run best.toml` reproduces validation/
    let again = d.join("again");
    let o = detumble(&["run", out.join("best.toml").to_str().unwrap(), "--out", again.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let rows = canonical_rows(&out.join("validation")).unwrap();
    assert_eq!(rows.len(), 2 * 12);
    assert_eq!(canonical_rows(&again).unwrap(), rows);
    // a rerun replays everything and changes nothing
    let before = std::fs::read(out.join("tune.json")).unwrap();
    let o = tune(&file, &out, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("(25 replayed)"), "{}", stderr(&o));
    assert_eq!(std::fs::read(out.join("tune.json")).unwrap(), before);
}

#[test]
fn the_history_of_a_tune_on_other_draws_is_refused_not_replayed() {
    // same parameters, start and objective (same columns and first candidates), another plant:
    // its recorded costs are not this tune's
    let d = tmp("tune_cli", "other_problem");
    let out = d.join("out");
    let first = write(&d, &tune_text(4, ""));
    assert_eq!(tune(&first, &out, &[]).status.code(), Some(0));
    let before = std::fs::read(out.join("history.parquet")).unwrap();
    let other = d.join("other.toml");
    std::fs::write(&other, tune_text(4, "").replace("omega_rad_s = 2.0", "omega_rad_s = 2.5")).unwrap();
    let o = tune(&other, &out, &[]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(stderr(&o).contains("the history of another problem"), "{}", stderr(&o));
    assert_eq!(std::fs::read(out.join("history.parquet")).unwrap(), before, "the history is untouched");
}

#[test]
fn a_tune_resumed_from_a_truncated_history_ends_as_an_uninterrupted_one() {
    let d = tmp("tune_cli", "resume");
    let file = write(&d, &tune_text(20, ""));
    let (full, cut) = (d.join("full"), d.join("cut"));
    assert_eq!(tune(&file, &full, &[]).status.code(), Some(0));
    let recorded = read_history(&full.join("history.parquet"), &layout()).unwrap();
    std::fs::create_dir_all(&cut).unwrap();
    write_history(&cut.join("history.parquet"), &layout(), &recorded[..7]).unwrap();
    let o = tune(&file, &cut, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("(7 replayed)"), "{}", stderr(&o));
    assert_eq!(format!("{:?}", history(&cut)), format!("{:?}", history(&full)));
    // the replayed rows are the recorded ones, wall times included: not evaluated again
    let resumed = read_history(&cut.join("history.parquet"), &layout()).unwrap();
    assert_eq!(format!("{:?}", &resumed[..7]), format!("{:?}", &recorded[..7]));
    let read = |dir: &Path, f: &str| std::fs::read_to_string(dir.join(f)).unwrap();
    assert_eq!(read(&cut, "best.toml"), read(&full, "best.toml"));
    assert_eq!(read(&cut, "tune.json"), read(&full, "tune.json"));
    // a history of another tune is refused (exit 4), not replayed
    let other = write(&d, &tune_text(20, "").replace("kp = 4.0", "kp = 5.0"));
    let o = tune(&other, &cut, &[]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
}

#[test]
fn the_same_tune_on_1_and_2_threads_has_the_same_history() {
    let d = tmp("tune_cli", "threads");
    let file = write(&d, &tune_text(12, ""));
    let (one, two) = (d.join("one"), d.join("two"));
    assert_eq!(tune(&file, &one, &["--threads", "1"]).status.code(), Some(0));
    let o = tune(&file, &two, &["--threads", "2", "--progress-secs", "0.000001"]);
    assert_eq!(o.status.code(), Some(0));
    assert_eq!(format!("{:?}", history(&one)), format!("{:?}", history(&two)));
    assert_eq!(canonical_rows(&one.join("validation")).unwrap(), canonical_rows(&two.join("validation")).unwrap());
    // progress lines, then the final line
    let err = stderr(&o);
    assert!(err.contains("progress: 1/12 evaluations") && err.contains("12/12 evaluations, best J = "), "{err}");
}

#[test]
fn a_tune_killed_at_three_points_and_rerun_ends_as_an_uninterrupted_one() {
    let d = tmp("tune_cli", "sigkill");
    // slower runs (1e5 Euler steps each), so that the kills land inside the search
    let file = write(&d, &tune_text(16, "").replace("dt_s = 0.002", "dt_s = 0.00002"));
    let (full, killed) = (d.join("full"), d.join("killed"));
    assert_eq!(tune(&file, &full, &[]).status.code(), Some(0));
    for k in [2, 6, 11] {
        let mut child = std::process::Command::new(crate::common::bin())
            .args(["tune", file.to_str().unwrap(), "--out", killed.to_str().unwrap()])
            .stdin(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let history = killed.join("history.parquet");
        let t0 = std::time::Instant::now();
        while read_history(&history, &layout()).map_or(0, |h| h.len()) < k && t0.elapsed().as_secs() < 60 {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        child.kill().unwrap();
        child.wait().unwrap();
    }
    let kept = read_history(&killed.join("history.parquet"), &layout()).unwrap().len();
    assert!((11..16).contains(&kept), "the last kill landed inside the search ({kept} rows)");
    let o = tune(&file, &killed, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains(&format!("({kept} replayed)")), "{}", stderr(&o));
    assert_eq!(format!("{:?}", history(&killed)), format!("{:?}", history(&full)));
    let read = |dir: &Path, f: &str| std::fs::read_to_string(dir.join(f)).unwrap();
    assert_eq!(read(&killed, "best.toml"), read(&full, "best.toml"));
    assert_eq!(canonical_rows(&killed.join("validation")).unwrap(), canonical_rows(&full.join("validation")).unwrap());
}

#[test]
fn candidates_below_the_gamma_bound_are_infeasible_rows_and_never_the_best() {
    let d = tmp("tune_cli", "gamma");
    // the IAE falls as γ falls (u = −(kp + 1/γ)·x − kd·x'); γ ≤ 1 cannot be built
    let text = tune_text(20, "").replace("kp = 4.0\nkd = 2.0\n", "kp = 4.0\nkd = 2.0\ngamma = 2.0\n").replace(
        "path = \"controllers.pd.kp\"\nlower = 0.5\nupper = 50.0",
        "path = \"controllers.pd.gamma\"\nlower = 0.2\nupper = 5.0",
    );
    let out = d.join("out");
    let o = tune(&write(&d, &text), &out, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let layout =
        HistoryLayout { parameters: vec!["controllers.pd.gamma".into(), "controllers.pd.kd".into()], ..layout() };
    let rows = read_history(&out.join("history.parquet"), &layout).unwrap();
    let infeasible: Vec<&HistoryRow> = rows.iter().filter(|r| r.parameters[0] <= 1.0).collect();
    assert!(!infeasible.is_empty(), "the search tried γ ≤ 1");
    for r in &infeasible {
        let reason = r.evaluation.status.reason().unwrap_or_default();
        assert_eq!(r.evaluation.status.label(), "infeasible", "{r:?}");
        assert!(reason.contains("controllers.pd.gamma") && reason.contains("feasibility bound"), "{reason}");
    }
    let best = json(&out)["best"]["controllers.pd.gamma"].as_f64().unwrap();
    assert!(best > 1.0 && best < 1.2, "the best is feasible, near the bound: {best}");
}

#[test]
fn a_tune_file_given_to_run_points_to_tune() {
    let d = tmp("tune_cli", "run_a_tune_file");
    let file = d.join("tune.toml");
    std::fs::write(&file, tune_text(5, "")).unwrap();
    let out = d.join("out");
    let o = detumble(&["run", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("tune:") && err.contains("detumble tune"), "{err}");
    assert!(!out.exists(), "nothing written");
}

/// A tune of budget 6 rerun with budget 25 into the same folder: the history grows, its
/// best changes, and the rerun re-validates (issue 27 point 6): `best.toml`, `tune.json`
/// and `validation/` are those of a tune of budget 25 from scratch.
#[test]
fn a_tune_continued_with_a_larger_budget_revalidates_its_new_best() {
    let d = tmp("tune_cli", "continued");
    let (out, fresh) = (d.join("out"), d.join("fresh"));
    assert_eq!(tune(&write(&d, &tune_text(6, "")), &out, &[]).status.code(), Some(0));
    let old_best = std::fs::read_to_string(out.join("best.toml")).unwrap();
    let file = write(&d, &tune_text(25, ""));
    let o = tune(&file, &out, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("(6 replayed)") && stderr(&o).contains("re-validated"), "{}", stderr(&o));
    assert_eq!(tune(&file, &fresh, &[]).status.code(), Some(0));
    let read = |dir: &Path, f: &str| std::fs::read_to_string(dir.join(f)).unwrap();
    assert_ne!(read(&out, "best.toml"), old_best, "the best changed with the budget");
    assert_eq!(read(&out, "best.toml"), read(&fresh, "best.toml"));
    assert_eq!(json(&out), json(&fresh));
    assert_eq!(canonical_rows(&out.join("validation")).unwrap(), canonical_rows(&fresh.join("validation")).unwrap());
    assert!(!out.join(".validation-old-best").exists(), "the old best's validation is removed");
    // a further rerun: nothing to re-validate
    let o = tune(&file, &out, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(!stderr(&o).contains("re-validated"), "{}", stderr(&o));
}

/// A tune rerun that is refused (exit 4: its `validation/` is no results folder) rewrites
/// nothing: not the history, `best.toml` nor `tune.json` (issue 28 point 7).
#[test]
fn a_refused_tune_rerun_rewrites_nothing() {
    let d = tmp("tune_cli", "refused");
    let out = d.join("out");
    assert_eq!(tune(&write(&d, &tune_text(6, "")), &out, &[]).status.code(), Some(0));
    std::fs::remove_file(out.join("validation/manifest.json")).unwrap();
    let files = ["history.parquet", "best.toml", "tune.json"];
    let before: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(out.join(f)).unwrap()).collect();
    let o = tune(&write(&d, &tune_text(25, "")), &out, &[]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(stderr(&o).contains("validation"), "{}", stderr(&o));
    for (f, bytes) in files.iter().zip(&before) {
        assert!(std::fs::read(out.join(f)).unwrap() == *bytes, "{f} rewritten by a refused rerun");
    }
}

/// While a process holds the tune folder's lock, a tune into it is refused at once (exit
/// 4, naming `detumble tune` and the holder's PID), before it evaluates anything.
#[test]
fn a_second_tune_into_a_locked_folder_is_refused_at_once() {
    let d = tmp("tune_cli", "locked");
    let out = d.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let held =
        std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(out.join("tune.lock")).unwrap();
    held.try_lock().expect("the test takes the lock");
    std::fs::write(out.join("tune.lock"), "424242\n").unwrap();
    let o = tune(&write(&d, &tune_text(6, "")), &out, &[]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(stderr(&o).contains("another `detumble tune`") && stderr(&o).contains("424242"), "{}", stderr(&o));
    assert!(!out.join("history.parquet").exists(), "nothing evaluated");
    drop(held);
    let o = tune(&write(&d, &tune_text(6, "")), &out, &[]);
    assert_eq!(o.status.code(), Some(0), "the lock is released with its holder: {}", stderr(&o));
}
