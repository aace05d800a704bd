//! Bounded input sizes and the documented exit codes, driving the `detumble` binary:
//! every oversized input is refused quickly with exit 2 and a message naming the key and
//! the limit, before anything is written (an oversized manifest: exit 4, naming it);
//! thread counts are capped; names are identifiers, so no output leaves its folder; ranges
//! whose width overflows are refused; I/O failures exit 1; `simulate` and `run` report a
//! run's ending the same way. One test binary (fast linking).

use crate::common::{detumble, tmp};

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

/// A refused input must come back well before any huge allocation could have happened.
const QUICK: Duration = Duration::from_secs(5);

/// A two-link study of 0.1 s with `study` as the body of its `[study]` table.
fn two_link_study(study: &str) -> String {
    format!(
        r#"[study]
name = "limits"
seed = 1
{study}

[plant]
kind = "two-link"
eps = 0.5

[scenario]
duration_s = 0.1
dt_s = 1e-3
method = "rk4"
initial_q = [1.0471975511965976, -0.5235987755982988]
max_error = 1000.0

[controllers.backstepping]
design = "backstepping"
preset = "paper"

[controllers.hinf]
design = "hinf"
preset = "paper"
"#
    )
}

fn write(dir: &Path, name: &str, bytes: impl AsRef<[u8]>) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn code(o: &Output) -> i32 {
    o.status.code().expect("exit code")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Run `args`, check that it exits `expected` quickly with every one of `needles` in its
/// message, and return the message.
fn refused(args: &[&str], expected: i32, needles: &[&str]) -> String {
    let started = Instant::now();
    let o = detumble(args);
    let elapsed = started.elapsed();
    let msg = stderr(&o);
    assert_eq!(code(&o), expected, "{args:?}: {msg}");
    assert!(elapsed < QUICK, "{args:?} took {elapsed:?}");
    for n in needles {
        assert!(msg.contains(n), "{args:?}: `{n}` not in: {msg}");
    }
    msg
}

/// An existing, empty output folder (a new results folder would go there).
fn existing_out(dir: &Path) -> PathBuf {
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    out
}

fn assert_untouched(out: &Path) {
    let names: Vec<_> = std::fs::read_dir(out).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(names.is_empty(), "{} holds {names:?}", out.display());
}

/// `run` of the study text `text` into an existing folder: refused with exit 2 and the
/// `needles` in the message; the folder is untouched.
fn run_refused(name: &str, text: &str, needles: &[&str]) {
    let d = tmp("limits", name);
    let study = write(&d, "study.toml", text);
    let out = existing_out(&d);
    refused(&["run", study.to_str().unwrap(), "--out", out.to_str().unwrap()], 2, needles);
    assert_untouched(&out);
}

#[test]
fn run_counts_beyond_the_limits_are_refused_before_the_folder_is_touched() {
    // the issue's case: 1e11 replicates (it aborted allocating 400 GB after writing the manifest)
    run_refused("replicates", &two_link_study("replicates = 100000000000"), &["study.replicates", "10000000 runs"]);
    // each count within its own limit, the product not: 1000 points × 10^4 replicates × 2
    let factor = "[[study.factors]]\npath = \"plant.eps\"\nlinspace = { from = 0.0, to = 1.0, steps = 1000 }";
    let product = two_link_study(&format!("replicates = 10000\n{factor}"));
    run_refused("product", &product, &["study: 1000 design points × 10000 replicates × 2 controllers", "10000000"]);
    // a grid whose value counts multiply beyond the design-point limit
    let grid = |path: &str| {
        format!("[[study.factors]]\npath = \"{path}\"\nlinspace = {{ from = 0.1, to = 1.0, steps = 2000 }}")
    };
    let two_factors = format!("{}\n{}", grid("plant.eps"), grid("scenario.max_error"));
    run_refused("grid", &two_link_study(&two_factors), &["study.factors", "1000000 design points"]);
    // sampled counts
    let sampled = "design = \"lhs\"\nsamples = 1000000000000\n[[study.factors]]\npath = \"plant.eps\"\nuniform = { low = 0.0, high = 1.0 }";
    run_refused("samples", &two_link_study(sampled), &["study.samples", "1000000 design points"]);
    let saltelli = sampled.replace("lhs", "saltelli").replace("1000000000000", "100000");
    run_refused("saltelli", &two_link_study(&saltelli), &["study.samples", "65536"]);
}

#[test]
fn oversized_study_files_and_value_lists_are_refused() {
    // a values list above its limit, in a file below the size limit (~300 KB)
    let values = vec!["0"; 150_000].join(",");
    let list = format!("[[study.factors]]\npath = \"plant.eps\"\nvalues = [{values}]");
    run_refused("values", &two_link_study(&list), &["plant.eps.values", "150000 values", "limit of 100000"]);
    // a 48 MB file (the issue's took 2.9 GB to parse): refused before it is read
    let big =
        format!("{}\n{}", two_link_study(""), "# padding padding padding padding padding padding\n".repeat(1_000_000));
    let d = tmp("limits", "big-study");
    let study = write(&d, "study.toml", &big);
    let out = existing_out(&d);
    for cmd in ["run", "simulate"] {
        let args = [cmd, study.to_str().unwrap(), "--out", out.to_str().unwrap()];
        refused(&args, 2, &["study.toml", "limit of 1048576 bytes"]);
    }
    refused(&["validate", study.to_str().unwrap()], 2, &["limit of 1048576 bytes"]);
    assert_untouched(&out);
}

#[test]
fn non_utf8_study_text_is_bad_input() {
    let d = tmp("limits", "utf8");
    let mut bytes = two_link_study("").into_bytes();
    bytes.extend_from_slice(b"# caf\xe9 (Latin-1)\n");
    let study = write(&d, "latin1.toml", bytes);
    let out = existing_out(&d);
    for cmd in ["run", "simulate"] {
        refused(&[cmd, study.to_str().unwrap(), "--out", out.to_str().unwrap()], 2, &["not UTF-8"]);
    }
    refused(&["validate", study.to_str().unwrap()], 2, &["latin1.toml", "not UTF-8"]);
    assert_untouched(&out);
}

/// A serial chain of `n_moving` revolute joints (links l0 … l`n_moving`), the last link named `ee`.
fn chain_urdf(n_moving: usize) -> String {
    let inertial = r#"<inertial><origin xyz="0.1 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>"#;
    let name = |i: usize| if i == n_moving { "ee".to_string() } else { format!("l{i}") };
    let mut xml = String::from("<?xml version=\"1.0\"?>\n<robot name=\"chain\">\n");
    for i in 0..=n_moving {
        xml.push_str(&format!("<link name=\"{}\">{inertial}</link>\n", name(i)));
    }
    for i in 1..=n_moving {
        xml.push_str(&format!(
            "<joint name=\"j{i}\" type=\"revolute\"><parent link=\"{}\"/><child link=\"{}\"/><origin xyz=\"0.2 0 0\" rpy=\"0 0 0\"/><axis xyz=\"0 0 1\"/></joint>\n",
            name(i - 1),
            name(i)
        ));
    }
    xml + "</robot>\n"
}

fn dynamics_args<'a>(model: &'a str, input: &'a Path, output: &'a Path) -> Vec<&'a str> {
    let (input, output) = (input.to_str().unwrap(), output.to_str().unwrap());
    vec!["dynamics", "--model", model, "--fixed", "--ee", "ee", "--input", input, "--output", output]
}

#[test]
fn oversized_urdfs_are_refused_by_dynamics_and_by_studies() {
    let d = tmp("limits", "urdf");
    let input = write(&d, "cases.json", r#"{"cases": []}"#);
    let output = d.join("out.json");
    // 65 moving joints: the DOF limit; a 100 000-link chain (52 MB): the size limit;
    // 300 links without joints: the link limit
    let dof = write(&d, "dof.urdf", chain_urdf(65));
    let huge = write(&d, "huge.urdf", chain_urdf(100_000));
    let links: String = (0..300).map(|i| format!("<link name=\"f{i}\"/>")).collect();
    let links = write(&d, "links.urdf", format!("<robot name=\"frames\">{links}</robot>"));
    for (model, needles) in [
        (&dof, ["65 moving <joint> elements (DOF)", "limit of 64"]),
        (&huge, ["bytes", "limit of 4194304"]),
        (&links, ["300 <link> elements", "limit of 256"]),
    ] {
        refused(&dynamics_args(model.to_str().unwrap(), &input, &output), 2, &needles);
        assert!(!output.exists(), "nothing written");
    }
    // within the limits the same chain builds
    let ok = write(&d, "ok.urdf", chain_urdf(64));
    let o = detumble(&dynamics_args(ok.to_str().unwrap(), &input, &output));
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // a study reaches the same check through plant.urdf
    let study = format!(
        "[plant]\nkind = \"space-robot\"\nurdf = {:?}\n[scenario]\nduration_s = 0.1\ndt_s = 1e-3\n\
         [controllers.hinf]\ndesign = \"hinf\"\npreset = \"paper\"\n",
        dof.to_str().unwrap()
    );
    let study = write(&d, "space.toml", study);
    refused(&["validate", study.to_str().unwrap()], 2, &["plant.urdf", "limit of 64"]);
}

/// A `dynamics` case of the fixed-base Table 1 robot with joint rates `qd` rad/s.
fn space_robot_case(qd: f64) -> String {
    format!(
        r#"{{"cases": [{{"inputs": {{"q_joints": [0.1,0.2,0.3,0.4,0.5,0.6,0.7], "qd_joints": [{qd},0,0,0,0,0,0], "tau_joints": [0,0,0,0,0,0,0]}}}}]}}"#
    )
}

#[test]
fn a_non_finite_dynamics_output_is_an_error_naming_quantity_and_case() {
    let d = tmp("limits", "nonfinite");
    let output = d.join("out.json");
    // 1e200 rad/s is finite, its square is not: the bias forces overflow
    let input = write(&d, "cases.json", space_robot_case(1e200));
    let msg = refused(&dynamics_args("space-robot", &input, &output), 2, &["cases[0].outputs.h", "not finite"]);
    assert!(!output.exists(), "nothing written: {msg}");
    let input = write(&d, "cases.json", space_robot_case(1.0));
    let o = detumble(&dynamics_args("space-robot", &input, &output));
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let out: serde_json::Value = serde_json::from_slice(&std::fs::read(&output).unwrap()).unwrap();
    assert!(out["cases"][0]["outputs"]["kinetic_energy"].as_f64().is_some_and(|e| e > 0.0));
}

#[test]
fn io_failures_of_simulate_and_dynamics_exit_1() {
    let d = tmp("limits", "io");
    let file = write(&d, "a_file", "not a folder");
    let under_file = file.join("out");
    let study = write(&d, "study.toml", two_link_study(""));
    let args = ["simulate", study.to_str().unwrap(), "--out", under_file.to_str().unwrap(), "--no-figures"];
    refused(&args, 1, &["a_file"]);
    let input = write(&d, "cases.json", space_robot_case(1.0));
    refused(&dynamics_args("space-robot", &input, &under_file), 1, &["writing", "a_file"]);
    // bad input stays 2
    let missing_ee = ["dynamics", "--model", "space-robot", "--fixed", "--ee", "nope", "--input"];
    let mut args = missing_ee.to_vec();
    args.extend([input.to_str().unwrap(), "--output", under_file.to_str().unwrap()]);
    refused(&args, 2, &["--ee"]);
}

/// The `status`, `fail_time_s` and `fail_reason` of the row of `run_id` in a results folder.
fn row_status(dir: &Path, run_id: u64) -> (String, Option<f64>, Option<String>) {
    use arrow_array::{Array, Float64Array, StringArray, UInt64Array};
    for b in detumble::study::store::read_batches(dir, None).expect("read results") {
        let column = |name: &str| b.column_by_name(name).unwrap().clone();
        let (ids, status) = (column("run_id"), column("status"));
        let (time, reason) = (column("fail_time_s"), column("fail_reason"));
        let ids = ids.as_any().downcast_ref::<UInt64Array>().unwrap();
        let status = status.as_any().downcast_ref::<StringArray>().unwrap();
        let time = time.as_any().downcast_ref::<Float64Array>().unwrap();
        let reason = reason.as_any().downcast_ref::<StringArray>().unwrap();
        if let Some(i) = (0..b.num_rows()).find(|&i| ids.value(i) == run_id) {
            return (
                status.value(i).to_string(),
                time.is_valid(i).then(|| time.value(i)),
                reason.is_valid(i).then(|| reason.value(i).to_string()),
            );
        }
    }
    panic!("no row {run_id} in {}", dir.display())
}

#[test]
fn simulate_and_run_report_a_diverged_run_alike() {
    let d = tmp("limits", "ending");
    // a divergence bound below the initial error: every run diverges at once
    let text = two_link_study("").replace("max_error = 1000.0", "max_error = 1e-3");
    let study = write(&d, "study.toml", &text);
    let results = d.join("results");
    let o = detumble(&["run", study.to_str().unwrap(), "--out", results.to_str().unwrap(), "--threads", "1"]);
    assert_eq!(code(&o), 3, "runs not ok: {}", stderr(&o));
    let sim = d.join("sim");
    let o = detumble(&["simulate", study.to_str().unwrap(), "--out", sim.to_str().unwrap(), "--no-figures"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    for (run_id, controller) in [(0, "backstepping"), (1, "hinf")] {
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(sim.join(controller).join("metrics.json")).unwrap()).unwrap();
        let simulated = (
            m["status"].as_str().unwrap().to_string(),
            m["fail_time_s"].as_f64(),
            m["fail_reason"].as_str().map(str::to_string),
        );
        assert_eq!(simulated.0, "diverged", "{m}");
        assert_eq!(simulated, row_status(&results, run_id), "{controller}");
        assert!(stderr(&o).contains(&format!("{controller}: DIVERGED at t = ")), "{}", stderr(&o));
    }
}

#[test]
fn a_run_beyond_the_step_limit_is_refused_by_every_command_before_it_is_allocated() {
    let d = tmp("limits", "steps");
    // the issue's 1e9 s (validate passed it, run and worst-case then allocated 16 TB), and
    // 6000 s at one step per 1 ms, which only simulate's time-history check refused
    for (name, duration) in [("huge", "1e9"), ("long", "6000.0")] {
        let text = two_link_study("").replace("duration_s = 0.1", &format!("duration_s = {duration}"));
        let study = write(&d, &format!("{name}.toml"), text);
        let out = existing_out(&d);
        let needles = ["scenario.duration_s", "integration steps", "limit of 5000000"];
        refused(&["validate", study.to_str().unwrap()], 2, &needles);
        for cmd in ["run", "simulate"] {
            refused(&[cmd, study.to_str().unwrap(), "--out", out.to_str().unwrap()], 2, &needles);
        }
        assert_untouched(&out);
    }
    // worst-case reads the same study check
    let box_ = "design = \"random\"\nsamples = 2\n[[study.factors]]\npath = \"plant.eps\"\nuniform = { low = 0.0, high = 1.0 }";
    let study = two_link_study(box_).replace("duration_s = 0.1", "duration_s = 1e9");
    let study = write(&d, "worst.toml", study);
    let out = existing_out(&d);
    let args = ["worst-case", study.to_str().unwrap(), "--controller", "hinf", "--metric", "iae_rad_s"];
    refused(&[&args[..], &["--out", out.to_str().unwrap()]].concat(), 2, &["scenario.duration_s", "5000000"]);
    assert_untouched(&out);
}

#[test]
fn a_swarm_and_a_synth_vertex_beyond_their_limits_are_refused() {
    let d = tmp("limits", "swarm");
    let text = crate::tune_cli::tune_text(10, "particles = 1000000000");
    let tune = write(&d, "tune.toml", text.replace("method = \"nelder-mead\"", "method = \"particle-swarm\""));
    let out = existing_out(&d);
    let args = ["tune", tune.to_str().unwrap(), "--out", out.to_str().unwrap()];
    refused(&args, 2, &["tune.search.particles", "2..=65536", "1000000000"]);
    assert_untouched(&out);
    // a 200 × 200 A (3.2 GB in the LMIs)
    let row = format!("[{}]", vec!["0.0"; 200].join(", "));
    let a = format!("[{}]", vec![row.as_str(); 200].join(", "));
    let synth = format!(
        "[synth]\nproblem = \"explicit\"\n[[synth.vertices]]\na = {a}\nb1 = [[1.0]]\nb2 = [[1.0]]\nc1 = [[1.0]]\nd11 = [[0.0]]\nd12 = [[1.0]]\n"
    );
    let synth = write(&d, "synth.toml", synth);
    let args = ["synth", synth.to_str().unwrap(), "--out", out.to_str().unwrap()];
    refused(&args, 2, &["synth.vertices[0].a", "200×200", "limit of 64"]);
    assert_untouched(&out);
}

#[test]
fn a_manifest_beyond_the_run_limit_and_a_folder_without_one_are_refused() {
    let d = tmp("limits", "manifest");
    let folder = d.join("res");
    std::fs::create_dir_all(&folder).unwrap();
    let manifest = r#"{"format": "detumble-results", "study_hash": "0", "n_runs": 1000000000000000}"#;
    write(&folder, "manifest.json", manifest);
    let f = folder.to_str().unwrap();
    let report = d.join("report");
    for args in [vec!["summarize", f], vec!["sensitivity", f], vec!["report", f, "--out", report.to_str().unwrap()]] {
        refused(&args, 4, &["manifest.json", "1000000000000000", "limit of 10000000 runs"]);
    }
    std::fs::remove_file(folder.join("manifest.json")).unwrap();
    for args in [vec!["summarize", f], vec!["sensitivity", f]] {
        refused(&args, 4, &["no manifest.json"]);
    }
    assert!(!report.exists());
}

#[test]
fn threads_and_workers_beyond_the_cap_are_capped_or_refused() {
    let d = tmp("limits", "threads");
    let tune = write(&d, "tune.toml", crate::tune_cli::tune_text(4, ""));
    let out = d.join("tune");
    let o = detumble(&["tune", tune.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "1000000"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("warning: --threads 1000000 capped at"), "{}", stderr(&o));
    let text = crate::tune_cli::tune_text(4, "");
    let study = write(&d, "study.toml", &text[..text.find("[[tune.parameters]]").unwrap()]);
    let out = d.join("worst");
    let args = ["worst-case", study.to_str().unwrap(), "--controller", "pd", "--metric", "iae_rad_s", "--budget", "8"];
    let o = detumble(&[&args[..], &["--threads", "1000000", "--out", out.to_str().unwrap()]].concat());
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("warning: --threads 1000000 capped at"), "{}", stderr(&o));
    // serve refuses (its workers each run a job's processes)
    let root = d.join("serve");
    let args = ["serve", "--root", root.to_str().unwrap(), "--bind", "127.0.0.1:0", "--workers", "1000000"];
    refused(&args, 2, &["--workers 1000000", "more than the limit of"]);
    assert!(!root.exists(), "nothing written");
}

#[test]
fn names_are_identifiers_so_that_no_output_leaves_its_folder() {
    let d = tmp("limits", "names");
    let out = existing_out(&d);
    let escape = d.join("escaped");
    for name in ["../escaped", "/abs/path", "a b", "-x", ".hidden", "", &"n".repeat(65)] {
        let text = two_link_study("").replace("[controllers.hinf]", &format!("[controllers.{name:?}]"));
        let study = write(&d, "study.toml", text);
        let key = format!("controllers.{name}");
        for args in [
            vec!["validate", study.to_str().unwrap()],
            vec!["run", study.to_str().unwrap(), "--out", out.to_str().unwrap()],
            vec!["simulate", study.to_str().unwrap(), "--out", out.to_str().unwrap(), "--no-figures"],
        ] {
            refused(&args, 2, &[&key, "is not a name", "A-Z, a-z, 0-9, _ and -"]);
        }
        assert_untouched(&out);
        assert!(!escape.exists(), "{name}: written outside --out");
    }
    let study = write(&d, "study.toml", two_link_study("").replace("name = \"limits\"", "name = \"my <b>study</b>\""));
    refused(&["validate", study.to_str().unwrap()], 2, &["study.name", "is not a name"]);
    // a name of 64 such characters is one
    let name = format!("A-z_0{}", "9".repeat(59));
    let study =
        write(&d, "study.toml", two_link_study("").replace("[controllers.hinf]", &format!("[controllers.{name}]")));
    let o = detumble(&["validate", study.to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
}

#[test]
fn ranges_whose_width_overflows_are_refused() {
    let d = tmp("limits", "width");
    for (design, range, key) in [
        ("design = \"random\"\nsamples = 2", "uniform = { low = -1.7e308, high = 1.7e308 }", "plant.eps.uniform"),
        ("", "linspace = { from = -1.7e308, to = 1.7e308, steps = 3 }", "plant.eps.linspace"),
    ] {
        let body = format!("{design}\n[[study.factors]]\npath = \"plant.eps\"\n{range}");
        let study = write(&d, "study.toml", two_link_study(&body));
        refused(&["validate", study.to_str().unwrap()], 2, &[key, "overflows to infinity"]);
    }
    let text = crate::tune_cli::tune_text(4, "");
    let wide = text.replacen(
        "lower = 0.5\nupper = 50.0\nscale = \"log\"",
        "lower = -1.7e308\nupper = 1.7e308\nscale = \"linear\"",
        1,
    );
    assert_ne!(wide, text);
    let tune = write(&d, "tune.toml", wide);
    let out = existing_out(&d);
    refused(
        &["tune", tune.to_str().unwrap(), "--out", out.to_str().unwrap()],
        2,
        &["tune.parameters[0].upper", "overflows"],
    );
    let ratio = text.replacen("lower = 0.5\nupper = 50.0", "lower = 1e-300\nupper = 1e300", 1);
    let tune = write(&d, "tune.toml", ratio);
    refused(
        &["tune", tune.to_str().unwrap(), "--out", out.to_str().unwrap()],
        2,
        &["tune.parameters[0].upper", "overflows"],
    );
    assert_untouched(&out);
}
