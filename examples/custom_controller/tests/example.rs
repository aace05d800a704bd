//! The example binary on its shipped files: its study runs the user's PD and the built-in
//! designs on the same draws (paired rows) and in `simulate` and `worst-case`, a misspelt design is refused naming its key,
//! and its tune improves the PD's validation objective beyond the CI.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use detumble::study::store::canonical_rows;

fn example(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(file)
}

fn custom_controller(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_custom_controller"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run the example binary")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("detumble-custom-controller-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A canonical row's `column=value` cells (strings unquoted; a `fail_reason` may be cut).
fn cells(row: &str) -> BTreeMap<&str, &str> {
    row.split(';').filter_map(|c| c.split_once('=')).map(|(k, v)| (k, v.trim_matches('"'))).collect()
}

#[test]
fn the_study_runs_the_users_pd_and_the_built_in_designs_on_the_same_draws() {
    let out = scratch("run");
    let study = example("pd_vs_builtin_2link.toml");
    let o = custom_controller(&["run", study.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = canonical_rows(&out).unwrap();
    assert_eq!(rows.len(), 3 * 12);
    // per scenario: one row of each controller, all with the scenario's seed
    let mut by_scenario: BTreeMap<String, Vec<(String, String, String)>> = BTreeMap::new();
    for (_, row) in &rows {
        let c = cells(row);
        let entry = (c["controller"].to_string(), c["seed"].to_string(), c["status"].to_string());
        by_scenario.entry(c["scenario_id"].to_string()).or_default().push(entry);
    }
    assert_eq!(by_scenario.len(), 12);
    for runs in by_scenario.values() {
        let mut names: Vec<&str> = runs.iter().map(|r| r.0.as_str()).collect();
        names.sort();
        assert_eq!(names, ["backstepping", "hinf", "pd"], "{runs:?}");
        assert!(runs.iter().all(|r| r.1 == runs[0].1), "one seed per draw: {runs:?}");
        assert!(runs.iter().all(|r| r.2 == "ok"), "{runs:?}");
    }
    // the built-in designs' rows are those of the same study without the PD (a user's
    // design changes nothing of theirs)
    let text = std::fs::read_to_string(&study).unwrap();
    let (head, _) = text.split_once("[controllers.pd]").unwrap();
    let (_, tail) = text.split_once("[controllers.hinf]").unwrap();
    let builtin = out.with_extension("builtin.toml");
    std::fs::write(&builtin, format!("{head}[controllers.hinf]{tail}")).unwrap();
    let plain = scratch("plain");
    let o = custom_controller(&["run", builtin.to_str().unwrap(), "--out", plain.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let metrics_of = |rows: &[(u64, String)]| -> BTreeMap<(String, String), String> {
        rows.iter()
            .map(|(_, r)| {
                let c = cells(r);
                let key = (c["scenario_id"].to_string(), c["controller"].to_string());
                let values: Vec<String> = c
                    .iter()
                    .filter(|(k, _)| !["run_id", "controller"].contains(k))
                    .map(|(k, v)| format!("{k}={v}"))
                    .collect();
                (key, values.join(";"))
            })
            .collect()
    };
    let with_pd = metrics_of(&rows);
    let without = metrics_of(&canonical_rows(&plain).unwrap());
    assert_eq!(without.len(), 2 * 12);
    for (key, values) in &without {
        assert_eq!(with_pd.get(key), Some(values), "{key:?}");
    }
    // `simulate` runs the PD alone, with its time history
    let sim = scratch("simulate");
    let o = custom_controller(&[
        "simulate",
        study.to_str().unwrap(),
        "--controller",
        "pd",
        "--no-figures",
        "--out",
        sim.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let metrics = [sim.join("metrics.json"), sim.join("pd/metrics.json")];
    assert!(metrics.iter().any(|m| m.exists()), "no metrics.json in {}", sim.display());
    // `worst-case` searches the study's box for the PD's largest error after the pulse
    let worst = scratch("worst");
    let o = custom_controller(&[
        "worst-case",
        study.to_str().unwrap(),
        "--controller",
        "pd",
        "--metric",
        "peak_error_after_onset_rad",
        "--budget",
        "12",
        "--out",
        worst.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let w: toml::Table = std::fs::read_to_string(worst.join("worst.toml")).unwrap().parse().unwrap();
    assert_eq!(w["controllers"]["pd"]["design"].as_str(), Some("pd_compensated"));
    for d in [&out, &plain, &sim, &worst] {
        let _ = std::fs::remove_dir_all(d);
    }
    let _ = std::fs::remove_file(builtin);
}

#[test]
fn an_unknown_design_or_a_bad_gain_is_refused_naming_its_key() {
    let text = std::fs::read_to_string(example("pd_vs_builtin_2link.toml")).unwrap();
    let dir = scratch("bad");
    std::fs::create_dir_all(&dir).unwrap();
    for (bad, key) in [
        (text.replace("\"pd_compensated\"", "\"pd_compensatd\""), "controllers.pd.design"),
        (text.replace("kp = 2.0", "kp = \"high\""), "controllers.pd"),
        // the design's own check (`UserDesign::validate`), as for a built-in design's
        (text.replace("kp = 2.0", "kp = -2.0"), "controllers.pd.kp: must be finite and > 0"),
    ] {
        let file = dir.join("bad.toml");
        std::fs::write(&file, bad).unwrap();
        let o = custom_controller(&["validate", file.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{stderr}");
        assert!(stderr.contains(key), "{key}: {stderr}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_tune_improves_the_pds_validation_objective_beyond_its_ci() {
    let out = scratch("tune");
    let file = example("tune_pd_2link.toml");
    let o = custom_controller(&["tune", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("tune.json")).unwrap()).unwrap();
    let val = &j["validation"];
    let value = |v: &serde_json::Value| v["value"].as_f64().unwrap();
    assert!(value(&val["best"]) < value(&val["start"]), "{j}");
    assert!(val["start_minus_best"]["ci95"][0].as_f64().unwrap() > 0.0, "beyond the CI: {j}");
    assert_ne!(j["best"]["controllers.pd.kp"], j["start"]["controllers.pd.kp"], "{j}");
    // the report of the tune folder
    let report = out.join("report");
    let o = custom_controller(&["report", out.to_str().unwrap(), "--out", report.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let _ = std::fs::remove_dir_all(&out);
}
