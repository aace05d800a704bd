//! `detumble dynamics` against Pinocchio (`tests/reference/pinocchio_reference.py`)
//! on the shipped space robot (floating and fixed) and third-party arms
//! (Franka Panda 7-DOF, Panda with its prismatic fingers as a tree, Kinova
//! Jaco 6-DOF). Norm-wise relative agreement 1e−8 on every output, the
//! Coriolis matrix `C` included (against `computeCoriolisMatrix`, converted).
//!
//! Needs `python3` with `pin` (Pinocchio) and `numpy`; it FAILS if they are
//! missing (`PYTHON` overrides the interpreter).

use crate::common::Rng;

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::{Value, json};

const TOL: f64 = 1e-8;

impl Rng {
    fn values(&mut self, n: usize, scale: f64) -> Vec<f64> {
        (0..n).map(|_| self.next() * scale).collect()
    }
    fn rotation(&mut self) -> Vec<Vec<f64>> {
        let (x, y, z, w) = (self.next(), self.next(), self.next(), self.next());
        let n = (x * x + y * y + z * z + w * w).sqrt();
        let (x, y, z, w) = (x / n, y / n, z / n, w / n);
        vec![
            vec![1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            vec![2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            vec![2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ]
    }
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn cases(n_joints: usize, floating: bool, prismatic: &[usize], seed: u64) -> Value {
    let mut rng = Rng(seed);
    let mut out = Vec::new();
    for _ in 0..8 {
        let mut q = rng.values(n_joints, 2.5);
        for &k in prismatic {
            q[k] = 0.02 + 0.015 * rng.next();
        }
        let mut inputs = json!({
            "q_joints": q,
            "qd_joints": rng.values(n_joints, 1.5),
            "tau_joints": rng.values(n_joints, 10.0),
        });
        if floating {
            inputs["base_position"] = json!(rng.values(3, 3.0));
            inputs["base_R"] = json!(rng.rotation());
            inputs["base_lin_vel_world"] = json!(rng.values(3, 0.5));
            inputs["base_ang_vel_world"] = json!(rng.values(3, 0.2));
        }
        out.push(json!({ "inputs": inputs }));
    }
    json!({ "cases": out })
}

fn python() -> String {
    std::env::var("PYTHON").unwrap_or_else(|_| "python3".into())
}

fn flatten(v: &Value, out: &mut Vec<f64>) {
    match v {
        Value::Number(n) => out.push(n.as_f64().unwrap()),
        Value::Array(a) => a.iter().for_each(|x| flatten(x, out)),
        other => panic!("unexpected JSON value {other}"),
    }
}

/// Runs ours (`ours_model`, a path or `space-robot`) and Pinocchio (`urdf`) and compares.
#[allow(clippy::too_many_arguments)]
fn compare(
    label: &str,
    ours_model: &str,
    urdf: &Path,
    floating: bool,
    ee: &str,
    n_joints: usize,
    prismatic: &[usize],
    seed: u64,
) {
    let dir = std::env::temp_dir().join(format!("detumble_dynref_{}_{label}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("cases.json");
    let ours = dir.join("ours.json");
    let reference = dir.join("pinocchio.json");
    std::fs::write(&input, cases(n_joints, floating, prismatic, seed).to_string()).unwrap();
    let mode = if floating { "--floating" } else { "--fixed" };

    let st = dynamics(&["--model", ours_model, mode, "--ee", ee], &input, &ours);
    assert!(st.status.success(), "{label}: detumble dynamics failed: {}", String::from_utf8_lossy(&st.stderr));

    let script = root().join("tests/reference/pinocchio_reference.py");
    let st = Command::new(python())
        .arg(&script)
        .arg("--model")
        .arg(urdf)
        .args([mode, "--ee", ee, "--input"])
        .arg(&input)
        .arg("--output")
        .arg(&reference)
        .output()
        .unwrap_or_else(|e| {
            panic!("{label}: cannot run `{}` (python3 with `pip install pin` is required): {e}", python())
        });
    assert!(
        st.status.success(),
        "{label}: the Pinocchio reference failed (python3 with `pip install pin numpy` is required):\n{}",
        String::from_utf8_lossy(&st.stderr)
    );

    let a: Value = serde_json::from_str(&std::fs::read_to_string(&ours).unwrap()).unwrap();
    let b: Value = serde_json::from_str(&std::fs::read_to_string(&reference).unwrap()).unwrap();
    let (ca, cb) = (a["cases"].as_array().unwrap(), b["cases"].as_array().unwrap());
    assert_eq!(ca.len(), cb.len());
    let mut expected_keys =
        vec!["M", "h", "C", "qdd", "qdd_joints", "ee_position", "ee_rotation", "J_ee", "kinetic_energy"];
    if floating {
        expected_keys.extend([
            "M_joints",
            "H_star",
            "J_star",
            "com_position",
            "linear_momentum",
            "angular_momentum_com",
        ]);
    }
    let mut worst = 0.0f64;
    for (k, (x, y)) in ca.iter().zip(cb).enumerate() {
        for key in &expected_keys {
            let (mut u, mut w) = (Vec::new(), Vec::new());
            flatten(&x["outputs"][key], &mut u);
            flatten(&y["outputs"][key], &mut w);
            assert_eq!(u.len(), w.len(), "{label} case {k} {key}: sizes differ");
            let diff: f64 = u.iter().zip(&w).map(|(p, q)| (p - q) * (p - q)).sum::<f64>().sqrt();
            let norm: f64 = w.iter().map(|p| p * p).sum::<f64>().sqrt();
            let rel = diff / norm.max(1e-12);
            worst = worst.max(rel);
            assert!(rel < TOL, "{label} case {k} {key}: relative error {rel:.3e}\n ours {u:?}\n pinocchio {w:?}");
        }
    }
    eprintln!("{label}: worst relative error {worst:.2e} over {} cases", ca.len());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn space_robot_floating_matches_pinocchio() {
    let urdf = root().join("models/space_robot.urdf");
    compare("sr_floating_dh", "space-robot", &urdf, true, "ee", 7, &[], 1);
    compare("sr_floating_urdf", urdf.to_str().unwrap(), &urdf, true, "ee", 7, &[], 2);
}

#[test]
fn space_robot_fixed_matches_pinocchio() {
    let urdf = root().join("models/space_robot.urdf");
    compare("sr_fixed_dh", "space-robot", &urdf, false, "ee", 7, &[], 3);
}

#[test]
fn panda_arm_matches_pinocchio() {
    let urdf = root().join("tests/data/panda_arm.urdf");
    let p = urdf.to_str().unwrap();
    compare("panda_arm_fixed", p, &urdf, false, "panda_hand_tcp", 7, &[], 4);
    compare("panda_arm_floating", p, &urdf, true, "panda_hand_tcp", 7, &[], 5);
}

#[test]
fn panda_with_fingers_tree_matches_pinocchio() {
    let urdf = root().join("tests/data/panda.urdf");
    let p = urdf.to_str().unwrap();
    compare("panda_tree_fixed", p, &urdf, false, "panda_leftfinger", 9, &[7, 8], 6);
    compare("panda_tree_floating", p, &urdf, true, "panda_rightfinger", 9, &[7, 8], 7);
}

/// Path of a robot description shipped by the `example-robot-data` package
/// (for descriptions we do not copy into `tests/data`).
fn example_robot_data(rel: &str) -> PathBuf {
    let script = root().join("tests/reference/pinocchio_reference.py");
    let out = Command::new(python()).arg(&script).args(["--erd-path", rel]).output().unwrap_or_else(|e| {
        panic!("cannot run `{}` (python3 with `pip install pin example-robot-data` is required): {e}", python())
    });
    assert!(
        out.status.success(),
        "example-robot-data is required (`pip install example-robot-data`):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8(out.stdout).unwrap().trim())
}

#[test]
fn kinova_from_example_robot_data_matches_pinocchio() {
    // Kinova Jaco 2 (6 DOF, continuous joints, transmissions), BSD, read from
    // the installed example-robot-data rather than copied here.
    let urdf = example_robot_data("kinova_description/robots/kinova.urdf");
    let p = urdf.to_str().unwrap();
    compare("kinova_fixed", p, &urdf, false, "j2s6s200_end_effector", 6, &[], 8);
    compare("kinova_floating", p, &urdf, true, "j2s6s200_end_effector", 6, &[], 9);
}

/// `detumble dynamics <args> --input <input> --output <output>`.
fn dynamics(args: &[&str], input: &Path, output: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_detumble"))
        .args(["dynamics"].iter().chain(args))
        .arg("--input")
        .arg(input)
        .arg("--output")
        .arg(output)
        .output()
        .unwrap()
}

#[test]
fn bad_input_names_the_field() {
    let dir = std::env::temp_dir().join(format!("detumble_dynref_{}_bad", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("bad.json");
    let mut c = cases(7, true, &[], 10);
    c["cases"][1]["inputs"]["qd_joints"] = json!([1.0, 2.0]);
    std::fs::write(&input, c.to_string()).unwrap();
    let out = dynamics(&["--model", "space-robot", "--floating", "--ee", "ee"], &input, &dir.join("o.json"));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cases[1].inputs.qd_joints"), "{err}");
    let mut c = cases(7, true, &[], 11);
    c["cases"][0]["inputs"]["base_R"] = json!([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]]);
    std::fs::write(&input, c.to_string()).unwrap();
    let out = dynamics(&["--model", "space-robot", "--floating", "--ee", "ee"], &input, &dir.join("o.json"));
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cases[0].inputs.base_R"));
    let out = dynamics(&["--model", "space-robot", "--fixed", "--ee", "hand"], &input, &dir.join("o.json"));
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--ee"));
    let _ = std::fs::remove_dir_all(&dir);
}
