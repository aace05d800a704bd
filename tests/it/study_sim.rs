//! Integration tests of the study engine and `simulate` on the REAL simulator
//! (`plant.kind = "two-link"`), driving the `detumble` binary. The mock-plant engine
//! tests are in `study_engine.rs`; the malformed real-plant studies
//! (`tests/data/bad_studies/sim_*.toml`) are checked there too, by
//! `bad_studies_fail_naming_the_key_and_leave_the_folder_untouched`.
//!
//! Budget: a few seconds of CPU in all (2 s runs for the study, one 50 s run for S1).

use crate::common::{detumble, root, tmp};

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

use arrow_array::{StringArray, UInt64Array};
use detumble::study::spec::scenario_seed;
use detumble::study::store::{canonical_rows, col, read_batches, read_manifest};

fn code(o: &Output) -> i32 {
    o.status.code().expect("exit code")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn python(script: &str, args: &[&str]) -> Output {
    Command::new("python3").arg("-c").arg(script).args(args).output().expect("python3")
}

/// A short paired study on the real 2-link arm: ε × pulse amplitude × 2 noise replicates
/// × {backstepping (paper), H∞ computed-torque (paper weights)} = 5 × 2 × 2 × 2 = 40 runs
/// of 2 s, one pulse on both joints at 0.5 s, noise ±1e−2 N·m (large enough that the
/// replicates differ).
const PAIRED: &str = include_str!("../data/sim_paired_short.toml");

const N_PAIRED: u64 = 40;

/// The numeric (and null) members of a flat, pretty-printed JSON object, parsed from their
/// text with `str::parse::<f64>` (exact). serde_json as built here (without its
/// `float_roundtrip` feature) may parse a float 1 ulp off, which a bit-for-bit comparison
/// cannot afford.
fn json_numbers(text: &str) -> BTreeMap<String, Option<f64>> {
    let mut m = BTreeMap::new();
    for line in text.lines() {
        let Some((k, v)) = line.trim().split_once("\": ") else { continue };
        let v = v.trim_end_matches(',');
        let value = if v == "null" {
            None
        } else if let Ok(x) = v.parse::<f64>() {
            Some(x)
        } else {
            continue;
        };
        m.insert(k.trim_start_matches('"').to_string(), value);
    }
    m
}

fn run(study: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut a = vec!["run", study.to_str().unwrap(), "--out", out.to_str().unwrap()];
    a.extend_from_slice(extra);
    detumble(&a)
}

#[test]
fn paired_real_study_rows_are_identical_for_threads_and_shards_and_pairs_share_seeds() {
    let d = tmp("sim-test", "paired");
    let s = d.join("paired.toml");
    std::fs::write(&s, PAIRED).unwrap();
    let (t1, t2, sh) = (d.join("t1"), d.join("t2"), d.join("shards"));
    let o = run(&s, &t1, &["--threads", "1"]);
    assert_eq!(code(&o), 0, "every run ok → exit 0: {}", stderr(&o));
    let o = run(&s, &t2, &["--threads", "2", "--chunk-rows", "7"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    for k in 0..3 {
        let o = run(&s, &sh, &["--threads", "1", "--shard", &format!("{k}/3")]);
        assert_eq!(code(&o), 0, "shard {k}/3: {}", stderr(&o));
    }
    let r1 = canonical_rows(&t1).unwrap();
    assert_eq!(r1.iter().map(|r| r.0).collect::<Vec<_>>(), (0..N_PAIRED).collect::<Vec<_>>(), "every run_id once");
    assert!(r1 == canonical_rows(&t2).unwrap(), "1 vs 2 threads: rows differ");
    assert!(r1 == canonical_rows(&sh).unwrap(), "1 thread vs 3 shards: rows differ");
    for dir in [&t1, &t2, &sh] {
        let m = read_manifest(dir).unwrap();
        assert_eq!(m["complete"], serde_json::json!(true), "{}: {m}", dir.display());
        assert_eq!(m["runs_written"].as_u64(), Some(N_PAIRED));
    }

    // status, pairing and seeds
    let mut by_scenario: BTreeMap<u64, Vec<(String, u64)>> = BTreeMap::new();
    let mut rms: BTreeMap<(u64, String), f64> = BTreeMap::new();
    for b in read_batches(&t1, None).unwrap() {
        let id = col::<UInt64Array>(&b, "run_id").unwrap();
        let sid = col::<UInt64Array>(&b, "scenario_id").unwrap();
        let seed = col::<UInt64Array>(&b, "seed").unwrap();
        let ctrl = col::<StringArray>(&b, "controller").unwrap();
        let st = col::<StringArray>(&b, "status").unwrap();
        let why = col::<StringArray>(&b, "fail_reason").unwrap();
        let e = col::<arrow_array::Float64Array>(&b, "rms_error_rad").expect("rms_error_rad column");
        for i in 0..b.num_rows() {
            assert_eq!(st.value(i), "ok", "run {}: {} ({})", id.value(i), st.value(i), why.value(i));
            assert_eq!(sid.value(i), id.value(i) / 2, "run_id = scenario_id · 2 + controller");
            assert_eq!(seed.value(i), scenario_seed(314_159, sid.value(i)), "seed of scenario {}", sid.value(i));
            assert!(e.value(i).is_finite() && e.value(i) > 0.0);
            by_scenario.entry(sid.value(i)).or_default().push((ctrl.value(i).to_string(), seed.value(i)));
            rms.insert((sid.value(i), ctrl.value(i).to_string()), e.value(i));
        }
    }
    assert_eq!(by_scenario.len() as u64, N_PAIRED / 2);
    let mut seeds = std::collections::BTreeSet::new();
    for (sid, runs) in &by_scenario {
        let names: Vec<&str> = runs.iter().map(|r| r.0.as_str()).collect();
        assert_eq!(names, ["backstepping", "hinf"], "scenario {sid}: both controllers, sorted by name");
        assert_eq!(runs[0].1, runs[1].1, "scenario {sid}: paired runs share the scenario seed");
        assert!(seeds.insert(runs[0].1), "scenario {sid}: seed reused by another scenario");
    }
    // The seed reaches the simulator: the two noise replicates of a design point differ.
    for dp in 0..N_PAIRED / 4 {
        for c in ["backstepping", "hinf"] {
            let (a, b) = (rms[&(2 * dp, c.to_string())], rms[&(2 * dp + 1, c.to_string())]);
            assert_ne!(
                a.to_bits(),
                b.to_bits(),
                "design point {dp}, {c}: replicates identical (noise not drawn from the seed?)"
            );
        }
    }

    // `simulate --seed <row's seed>` on the file's base point (ε = 0.5, 15 N·m = design
    // point 5; scenario 11 = its replicate 1) reproduces the study's rows bit for bit.
    let sim = d.join("simulate");
    let mut compared = 0;
    for b in read_batches(&t1, None).unwrap() {
        let sid = col::<UInt64Array>(&b, "scenario_id").unwrap();
        let seed = col::<UInt64Array>(&b, "seed").unwrap();
        let ctrl = col::<StringArray>(&b, "controller").unwrap();
        for i in (0..b.num_rows()).filter(|&i| sid.value(i) == 11) {
            let f = |name: &str| col::<arrow_array::Float64Array>(&b, name).unwrap().value(i);
            assert_eq!(
                (f("plant_eps"), f("scenario_disturbances_pulse_amplitude_n_m")),
                (0.5, 15.0),
                "scenario 11 is the base point"
            );
            let c = ctrl.value(i);
            let out = sim.join(c);
            let o = detumble(&[
                "simulate",
                s.to_str().unwrap(),
                "--controller",
                c,
                "--seed",
                &seed.value(i).to_string(),
                "--out",
                out.to_str().unwrap(),
                "--no-figures",
            ]);
            assert_eq!(code(&o), 0, "{}", stderr(&o));
            let text = std::fs::read_to_string(out.join("metrics.json")).unwrap();
            assert!(text.contains("\"status\": \"ok\""), "{c}: {text}");
            let m = json_numbers(&text);
            for (field, column) in b.schema().fields().iter().zip(b.columns()) {
                let Some(&json) = m.get(field.name().as_str()) else { continue };
                let Some(a) = column.as_any().downcast_ref::<arrow_array::Float64Array>() else { continue };
                let row = (!arrow_array::Array::is_null(a, i)).then(|| a.value(i)).filter(|x| x.is_finite());
                assert_eq!(
                    row.map(f64::to_bits),
                    json.map(f64::to_bits),
                    "{c}: {} run row {row:?} vs simulate {json:?}",
                    field.name()
                );
                compared += 1;
            }
        }
    }
    assert!(compared > 2 * 40, "compared {compared} metric values");

    // The folder reads as one table from Python (pyarrow), with the expected types.
    let py = Command::new("python3")
        .args([
            root().join("scripts/read_results.py").to_str().unwrap(),
            sh.to_str().unwrap(),
            "--engine",
            "pyarrow",
            "--expect-rows",
            &N_PAIRED.to_string(),
        ])
        .output()
        .expect("python3");
    assert!(py.status.success(), "{}\n{}", String::from_utf8_lossy(&py.stdout), stderr(&py));
}

const TRAJECTORY_CHECK: &str = r#"
import sys, json, pyarrow.parquet as pq
d = sys.argv[1]
t = pq.read_table(d + "/trajectory.parquet")
cols = set(t.column_names)
want = ["t_s", "q_1_rad", "q_2_rad", "dq_1_rad_s", "dq_2_rad_s", "tau_cmd_1_n_m", "tau_cmd_2_n_m",
        "tau_1_n_m", "tau_2_n_m", "dist_1_n_m", "dist_2_n_m", "phi_1", "phi_2", "phi_hat_1", "phi_hat_2"]
missing = [c for c in want if c not in cols]
assert not missing, f"missing columns {missing} in {sorted(cols)}"
ts = t.column("t_s").to_pylist()
assert ts[0] == 0.0 and abs(ts[-1] - 50.0) < 1e-9, (ts[0], ts[-1])
assert t.num_rows == 50001, t.num_rows  # record_every_s = 1e-3 over 50 s
q1 = t.column("q_1_rad").to_pylist()
assert abs(q1[0] - 1.0471975511965976) < 1e-12, q1[0]
tau = t.column("tau_1_n_m").to_pylist() + t.column("tau_2_n_m").to_pylist()
assert max(abs(x) for x in tau) <= 2.0 + 1e-12, "the 2 N·m clip"
cmd = t.column("tau_cmd_1_n_m").to_pylist()
assert max(abs(x) for x in cmd) > 2.0, "S1 demands more than the clip at the start"
dist = t.column("dist_1_n_m").to_pylist() + t.column("dist_2_n_m").to_pylist()
assert all(x == 0.0 for x in dist), "S1 has no pulses and no noise"
meta = pq.read_metadata(d + "/trajectory.parquet").metadata
assert b"detumble.study" in meta and b"detumble.controller" in meta, meta.keys()
m = json.load(open(d + "/metrics.json"))
assert m["status"] == "ok" and m["controller"] == "backstepping", m
print(json.dumps({k: m[k] for k in ["settling_time_q_1_s", "settling_time_q_2_s", "final_error_rad", "peak_torque_n_m"]}))
"#;

#[test]
fn simulate_paper_s1_writes_the_trajectory_metrics_and_figures() {
    let d = tmp("sim-test", "simulate");
    let out = d.join("s1");
    let study = root().join("studies/paper_2link_s1.toml");
    let o = detumble(&["simulate", study.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let py = python(TRAJECTORY_CHECK, &[out.to_str().unwrap()]);
    assert!(py.status.success(), "{}\n{}", String::from_utf8_lossy(&py.stdout), stderr(&py));
    let m: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&py.stdout).trim()).unwrap();
    eprintln!("S1: {m}");
    // The spec's independent implementation: |q_j| < 1e−2 rad after ≈ 6.0 s (q1), 5.5 s (q2);
    // |q(50 s)| ≈ 1.0e−4 rad; peak applied torque 2 N·m.
    let get = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
    assert!((5.5..6.5).contains(&get("settling_time_q_1_s")), "{m}");
    assert!((5.0..6.0).contains(&get("settling_time_q_2_s")), "{m}");
    assert!(get("final_error_rad") < 3e-4, "{m}");
    assert!((get("peak_torque_n_m") - 2.0).abs() < 1e-12, "{m}");
    for fig in ["fig11_joint_angles", "fig12_joint_velocities", "fig13_control_torque", "fig14_observer_error"] {
        let png = std::fs::read(out.join(format!("{fig}.png"))).unwrap_or_else(|e| panic!("{fig}.png: {e}"));
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 1000, "{fig}.png");
        let svg = std::fs::read_to_string(out.join(format!("{fig}.svg"))).unwrap_or_else(|e| panic!("{fig}.svg: {e}"));
        assert!(svg.contains("<svg") && svg.trim_end().ends_with("</svg>"), "{fig}.svg");
    }
}

#[test]
fn simulate_of_a_paired_study_writes_one_folder_per_controller() {
    let d = tmp("sim-test", "simulate-paired");
    let s = d.join("paired.toml");
    std::fs::write(&s, PAIRED).unwrap();
    let out = d.join("out");
    let o = detumble(&["simulate", s.to_str().unwrap(), "--out", out.to_str().unwrap(), "--no-figures", "--seed", "7"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    for c in ["backstepping", "hinf"] {
        assert!(out.join(c).join("trajectory.parquet").is_file(), "{c}/trajectory.parquet");
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(c).join("metrics.json")).unwrap()).unwrap();
        assert_eq!(m["status"], "ok", "{c}: {m}");
        assert_eq!(m["controller"], c);
        assert!(!out.join("fig11_joint_angles.png").exists() && !out.join("figures.md").exists(), "--no-figures");
    }
}

#[test]
fn malformed_simulate_input_exits_non_zero_naming_the_key_and_writes_nothing() {
    let d = tmp("sim-test", "simulate-bad");
    let s1 = std::fs::read_to_string(root().join("studies/paper_2link_s1.toml")).unwrap();
    let cases = [
        ("eps", s1.replace("eps = 0.5", "eps = 2.0"), "plant.eps"),
        ("dt", s1.replace("dt_s = 1e-4", "dt_s = -1e-4"), "scenario.dt_s"),
        (
            "a1",
            format!("{s1}\n[controllers.backstepping.observer]\na1 = 1.2\n"),
            "controllers.backstepping.observer.a1",
        ),
        (
            "gamma",
            format!("{s1}\n[controllers.hinf]\ndesign = \"hinf\"\nr = 30.0\ngamma = 1.9\n"),
            "controllers.hinf.gamma",
        ),
    ];
    for (name, text, key) in &cases {
        assert_ne!(text, &s1, "{name}: the replacement did not apply");
        let f = d.join(format!("{name}.toml"));
        std::fs::write(&f, text).unwrap();
        // a folder that does not exist stays absent, an existing empty one stays empty
        let absent = d.join(format!("{name}-absent"));
        let empty = d.join(format!("{name}-empty"));
        std::fs::create_dir_all(&empty).unwrap();
        for out in [&absent, &empty] {
            let o = detumble(&["simulate", f.to_str().unwrap(), "--out", out.to_str().unwrap()]);
            assert_ne!(code(&o), 0, "{name}: exit code");
            assert!(stderr(&o).contains(key), "{name}: message does not name `{key}`: {}", stderr(&o));
        }
        assert!(!absent.exists(), "{name}: --out created");
        assert_eq!(std::fs::read_dir(&empty).unwrap().count(), 0, "{name}: --out written to");
    }
    // the H∞ feasibility message gives the bound √30
    let o = detumble(&["simulate", d.join("gamma.toml").to_str().unwrap(), "--out", d.join("g").to_str().unwrap()]);
    assert!(stderr(&o).contains("5.477"), "{}", stderr(&o));
}

#[test]
fn shipped_two_link_studies_validate_with_their_design_tables() {
    for (file, runs) in
        [("eps_pulse_sweep_2link.toml", 2112usize), ("gain_sweep_2link.toml", 512), ("default.toml", 320)]
    {
        let path = root().join("studies").join(file);
        let o = detumble(&["validate", path.to_str().unwrap()]);
        assert_eq!(code(&o), 0, "{file}: {}", stderr(&o));
        let out = String::from_utf8(o.stdout).unwrap();
        assert_eq!(out.lines().count(), runs + 1, "{file}: header + one line per run");
        // paired: consecutive runs (same scenario) share the seed; the next scenario does not
        let rows: Vec<Vec<&str>> = out.lines().skip(1).take(4).map(|l| l.split('\t').collect()).collect();
        assert_eq!((rows[0][4], rows[1][4]), ("backstepping", "hinf"), "{file}");
        assert_eq!(rows[0][5], rows[1][5], "{file}: paired seed");
        assert_ne!(rows[0][5], rows[2][5], "{file}: next scenario, new seed");
    }
}

/// `simulate --run-id N` replays row N of a results folder (issue 27 point 4): for the
/// rows of a random shard K/105 of `eps_pulse_sweep_2link` (20 or 21 rows spread over
/// every design point's region, both controllers, many replicates; backstepping's run in
/// SIMD lanes by `run`, one by one by `simulate`), `metrics.json` equals the row bit for
/// bit (compared as f64 bits, NaN as null), from the folder as from the study's name; a
/// folder whose `study.toml` was edited is refused (exit 4), a run id out of range exit 2.
#[test]
fn simulate_run_id_replays_random_rows_of_eps_pulse_sweep_bit_for_bit() {
    let d = tmp("sim-test", "replay");
    let results = d.join("results");
    let k = (crate::common::Rng(27).next().abs() * 105.0) as u64;
    let o =
        detumble(&["run", "eps_pulse_sweep_2link", "--out", results.to_str().unwrap(), "--shard", &format!("{k}/105")]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    let folder = results.to_str().unwrap();
    let mut replayed = 0;
    for b in read_batches(&results, None).unwrap() {
        let id = col::<UInt64Array>(&b, "run_id").unwrap();
        let ctrl = col::<StringArray>(&b, "controller").unwrap();
        let status = col::<StringArray>(&b, "status").unwrap();
        for i in 0..b.num_rows() {
            let run_id = id.value(i).to_string();
            // every other row from the study's name, the others from the folder
            let source = if replayed % 2 == 0 { folder } else { "eps_pulse_sweep_2link" };
            let out = d.join(format!("replay-{run_id}"));
            let args = ["simulate", source, "--run-id", &run_id, "--out", out.to_str().unwrap(), "--no-figures"];
            let o = detumble(&args);
            assert_eq!(code(&o), 0, "{args:?}: {}", stderr(&o));
            let text = std::fs::read_to_string(out.join("metrics.json")).unwrap();
            let m: serde_json::Value = serde_json::from_str(&text).unwrap();
            assert_eq!((m["controller"].as_str(), m["status"].as_str()), (Some(ctrl.value(i)), Some(status.value(i))));
            let numbers = json_numbers(&text);
            let mut compared = 0;
            for (field, column) in b.schema().fields().iter().zip(b.columns()) {
                let Some(&json) = numbers.get(field.name().as_str()) else { continue };
                let Some(a) = column.as_any().downcast_ref::<arrow_array::Float64Array>() else { continue };
                let row = (!arrow_array::Array::is_null(a, i)).then(|| a.value(i)).filter(|x| x.is_finite());
                assert_eq!(
                    row.map(f64::to_bits),
                    json.map(f64::to_bits),
                    "run {run_id}: {} row {row:?} vs replay {json:?}",
                    field.name()
                );
                compared += 1;
            }
            assert!(compared > 20, "run {run_id}: compared {compared} values");
            replayed += 1;
        }
    }
    assert!(replayed >= 20, "replayed {replayed} rows");

    // --controller: the same scenario with the other controller
    let out = d.join("other");
    let o = detumble(&[
        "simulate",
        folder,
        "--run-id",
        &k.to_string(),
        "--controller",
        "hinf",
        "--out",
        out.to_str().unwrap(),
        "--no-figures",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(std::fs::read_to_string(out.join("metrics.json")).unwrap().contains("\"controller\": \"hinf\""));
    // out of range, and a folder whose study.toml is not its manifest's study
    let o = detumble(&["simulate", folder, "--run-id", "2112", "--out", out.to_str().unwrap()]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("--run-id"), "{}", stderr(&o));
    let toml = results.join("study.toml");
    std::fs::write(&toml, std::fs::read_to_string(&toml).unwrap().replace("seed = 20261215", "seed = 1")).unwrap();
    let o = detumble(&["simulate", folder, "--run-id", "0", "--out", out.to_str().unwrap()]);
    assert_eq!(code(&o), 4, "{}", stderr(&o));
    assert!(stderr(&o).contains("study_hash"), "{}", stderr(&o));
}
