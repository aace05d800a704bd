//! `detumble synth`: what it writes for a generated and an explicit problem, a malformed
//! synth file refused (exit 2, the key named, nothing written), an infeasible problem
//! (exit 3, status without numbers), and the `lmi` controller in the comparison study.

use crate::common::{detumble, root, tmp};

use serde_json::Value;

fn code(o: &std::process::Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn read_json(p: &std::path::Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn synth_2link_writes_gamma_gain_and_a_passing_grid_check() {
    let d = tmp("synth", "two_link");
    let out = d.join("out");
    let o =
        detumble(&["synth", root().join("studies/synth_2link.toml").to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let j = read_json(&out.join("synth.json"));
    assert_eq!(j["status"], "optimal");
    let gamma = j["gamma"].as_f64().unwrap();
    let k: Vec<Vec<f64>> = serde_json::from_value(j["k"].clone()).unwrap();
    assert_eq!((k.len(), k[0].len()), (2, 4));
    assert_eq!(j["vertices"], 16);
    assert!(j["iterations"].as_u64().unwrap() > 0 && j["solve_time_s"].as_f64().unwrap() > 0.0);
    let grid = &j["grid_check"];
    assert_eq!(grid["points"], 21 * 37);
    let worst = grid["worst_norm"].as_f64().unwrap();
    assert!(worst <= gamma && worst > 0.5 * gamma, "worst {worst}, γ {gamma}");
    assert!(grid["max_real_eigenvalue"].as_f64().unwrap() < 0.0);
    assert_eq!(grid["passed"], true);
    assert!(grid["worst_at"]["eps"].is_f64() && grid["worst_at"]["angle_rad"].is_f64());
    // gain.toml holds the same K, usable as a controller's `k`
    let gain: toml::Table = std::fs::read_to_string(out.join("gain.toml")).unwrap().parse().unwrap();
    let k_toml: Vec<Vec<f64>> = gain["k"].clone().try_into().unwrap();
    assert_eq!(k_toml, k);
    eprintln!("γ_min = {gamma}, K = {k:?}, worst grid norm {worst}");
}

#[test]
fn malformed_synth_files_exit_2_naming_the_key_and_write_nothing() {
    let d = tmp("synth", "malformed");
    let vertex = "a = [[0.0, 1.0], [-1.0, -1.0]]\nb1 = [[0.0], [1.0]]\nb2 = [[0.0], [1.0]]\nc1 = [[1.0, 0.0], [0.0, 0.0]]\nd11 = [[0.0], [0.0]]\nd12 = [[0.0], [1.0]]\n";
    let cases = [
        ("[synth]\nproblem = \"two-link\"\n", "synth.eps"),
        ("[synth]\nproblem = \"two-link\"\neps = [0.0, 2.0]\n", "synth.eps[1]"),
        ("[synth]\nproblem = \"two-link\"\neps = [0.0, 1.0]\nq2 = -1.0\n", "synth.q2"),
        ("[synth]\nproblem = \"two-link\"\neps = [0.0, 1.0]\nscale = [1.0, 2.0]\n", "synth.scale"),
        ("[synth]\nproblem = \"two-link\"\neps = [0.0, 1.0]\ngamma = 3.0\n", "synth.gamma"),
        ("[synth]\nproblem = \"magic\"\n", "synth.problem"),
        ("[synth]\nproblem = \"explicit\"\n", "synth.vertices"),
        (
            &format!(
                "[synth]\nproblem = \"explicit\"\n[[synth.vertices]]\n{vertex}[[synth.vertices]]\n{}",
                vertex.replace("b2 = [[0.0], [1.0]]", "b2 = [[0.0, 1.0], [1.0, 0.0]]")
            ),
            "synth.vertices[1].b2",
        ),
        (
            &format!(
                "[synth]\nproblem = \"explicit\"\n[[synth.vertices]]\n{}",
                vertex.replace("a = [[0.0, 1.0], [-1.0, -1.0]]", "a = [[0.0, 1.0], [-1.0]]")
            ),
            "synth.vertices[0].a[1]",
        ),
        (&format!("[synth]\nproblem = \"explicit\"\n[[synth.vertices]]\n{vertex}e = 1\n"), "synth.vertices[0].e"),
    ];
    for (i, (text, key)) in cases.iter().enumerate() {
        let file = d.join(format!("bad{i}.toml"));
        std::fs::write(&file, text).unwrap();
        let out = d.join(format!("out{i}"));
        let o = detumble(&["synth", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        assert_eq!(code(&o), 2, "case {i}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("{key}:")) || stderr(&o).contains(&format!("{key} ")),
            "case {i}: expected key {key}: {}",
            stderr(&o)
        );
        assert!(!out.exists(), "case {i}: something written");
    }
}

#[test]
fn explicit_infeasible_problem_exits_3_with_status_and_no_numbers() {
    let d = tmp("synth", "infeasible");
    // an unstable mode (ẋ1 = x1) that u cannot reach
    let text = "[synth]\nproblem = \"explicit\"\n[[synth.vertices]]\na = [[1.0, 0.0], [0.0, -1.0]]\nb1 = [[1.0], [1.0]]\nb2 = [[0.0], [1.0]]\nc1 = [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]\nd11 = [[0.0], [0.0], [0.0]]\nd12 = [[0.0], [0.0], [1.0]]\n";
    let file = d.join("infeasible.toml");
    std::fs::write(&file, text).unwrap();
    let out = d.join("out");
    let o = detumble(&["synth", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(code(&o), 3, "{}", stderr(&o));
    let j = read_json(&out.join("synth.json"));
    assert_eq!(j["status"], "infeasible");
    assert!(j["gamma"].is_null() && j["k"].is_null() && j["grid_check"].is_null());
    assert!(!out.join("gain.toml").exists());
}

#[test]
fn lmi_controller_runs_in_the_comparison_study() {
    let d = tmp("synth", "comparison");
    let out = d.join("results");
    let o = detumble(&["run", "lmi_vs_closed_form_2link", "--out", out.to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = detumble(&["summarize", out.to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let md = std::fs::read_to_string(out.join("summary/summary.md")).unwrap();
    for c in ["hinf_lmi", "hinf_computed_torque", "backstepping"] {
        assert!(md.contains(c), "{c} missing from the summary:\n{md}");
    }
}

#[test]
fn lmi_form_gain_is_checked_at_validation() {
    let d = tmp("synth", "gain_check");
    let base = std::fs::read_to_string(root().join("studies/lmi_vs_closed_form_2link.toml")).unwrap();
    let start = base.find("k = [").expect("the study has a gain");
    let end = start + base[start..].find("\n]\n").unwrap() + 2;
    for (i, (gain, reason)) in [
        ("k = [[1.0, 0.0, 1.0, 0.0]]", "needs 2 values"),
        ("k = [[1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 1.0]]", "does not stabilise"),
        ("k = [[-1.0, 0.0, -1.0], [0.0, -1.0, 0.0, -1.0]]", "needs 4 values"),
    ]
    .iter()
    .enumerate()
    {
        let file = d.join(format!("bad{i}.toml"));
        std::fs::write(&file, format!("{}{gain}{}", &base[..start], &base[end..])).unwrap();
        let o = detumble(&["validate", file.to_str().unwrap()]);
        assert_eq!(code(&o), 2, "case {i}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("controllers.hinf_lmi.k") && stderr(&o).contains(reason),
            "case {i}: {}",
            stderr(&o)
        );
    }
}

#[test]
fn synth_space_robot_solves_one_coordinate_and_writes_the_13_dof_gain() {
    let d = tmp("synth", "space_robot");
    let out = d.join("out");
    let file = root().join("studies/synth_space_robot.toml");
    let o = detumble(&["synth", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let j = read_json(&out.join("synth.json"));
    let k: Vec<Vec<f64>> = serde_json::from_value(j["k"].clone()).unwrap();
    assert_eq!((k.len(), k[0].len()), (13, 26));
    let (kv, kp) = (k[0][0], k[0][13]);
    assert!(kv < 0.0 && kp < 0.0);
    for (i, row) in k.iter().enumerate() {
        for (c, x) in row.iter().enumerate() {
            let expected = if c == i {
                kv
            } else if c == i + 13 {
                kp
            } else {
                0.0
            };
            assert_eq!(*x, expected, "K[{i}][{c}]");
        }
    }
    assert!(j["grid_check"]["worst_norm"].as_f64().unwrap() <= j["gamma"].as_f64().unwrap());
    // a matrix weight would couple the coordinates: refused
    let text = std::fs::read_to_string(&file).unwrap().replace("q1 = 1.0", &format!("q1 = {:?}", vec![1.0; 13]));
    let bad = d.join("bad.toml");
    std::fs::write(&bad, text).unwrap();
    let o = detumble(&["synth", bad.to_str().unwrap(), "--out", d.join("bad_out").to_str().unwrap()]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("synth.q1: must be a number"), "{}", stderr(&o));
}
