//! µs per CRBA, RNEA and ABA call (and per Coriolis matrix and per M a + C w pass,
//! `mass_coriolis_product`) for the 13-DOF floating space robot and
//! 7-DOF fixed-base arms (the space robot's arm, the Franka Panda), with
//! Pinocchio's figures alongside when `python3` with `pin` is available
//! (measured through its Python bindings, so they include the call overhead).
//!
//! For reference, Pinocchio 4.1's C++ (`crba`, `rnea`, `aba` on the same
//! models, g++ -O3, best of 200 batches, measured on the 2-core development
//! machine, Dec 2026): 13-DOF floating 0.48 / 0.91 / 2.19 µs (baseline x86-64),
//! 0.45 / 0.96 / 2.12 µs (-march=native); 7-DOF fixed 0.37 / 0.79 / 1.81 µs.
//!
//! `cargo bench --bench dynamics` (plain `Instant` loop, `harness = false`).

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

use detumble::model::multibody::*;
use nalgebra::DVector;

fn per_call_us(n: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..n / 10 {
        f();
    }
    // best of 200 short batches: on a shared machine the minimum is the
    // uncontended cost (preemptions only ever add time)
    let batch = (n / 200).max(1);
    let mut best = f64::INFINITY;
    for _ in 0..200 {
        let t0 = Instant::now();
        for _ in 0..batch {
            f();
        }
        best = best.min(t0.elapsed().as_secs_f64() * 1e6 / batch as f64);
    }
    best
}

fn pinocchio(urdf: &PathBuf, floating: bool) -> Option<serde_json::Value> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/reference/pinocchio_reference.py");
    let out = std::process::Command::new(std::env::var("PYTHON").unwrap_or_else(|_| "python3".into()))
        .arg(script)
        .arg("--model")
        .arg(urdf)
        .arg(if floating { "--floating" } else { "--fixed" })
        .arg("--bench")
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

fn bench(label: &str, model: &MultibodyModel, urdf: Option<PathBuf>) {
    let mut data = MultibodyData::new(model);
    let mut q = DVector::from_fn(model.nq(), |i, _| 0.3 + 0.1 * i as f64);
    normalize_config(model, q.as_mut_slice());
    let v = DVector::from_fn(model.nv(), |i, _| 0.2 - 0.05 * i as f64);
    let a = DVector::from_fn(model.nv(), |i, _| -0.1 + 0.07 * i as f64);
    let (q, v, a) = (q.as_slice(), v.as_slice(), a.as_slice());
    let n = 500_000;
    let t_crba = per_call_us(n, || {
        black_box(crba(model, &mut data, black_box(q)));
    });
    let t_rnea = per_call_us(n, || {
        black_box(rnea(model, &mut data, black_box(q), black_box(v), black_box(a)));
    });
    let t_aba = per_call_us(n, || {
        black_box(aba(model, &mut data, black_box(q), black_box(v), black_box(a)));
    });
    let t_cor = per_call_us(n / 10, || {
        black_box(coriolis_matrix(model, &mut data, black_box(q), black_box(v)));
    });
    let t_mcw = per_call_us(n, || {
        black_box(mass_coriolis_product(model, &mut data, black_box(q), black_box(v), black_box(a), black_box(a)));
    });
    println!(
        "{label:<40} nv={:>2}  CRBA {t_crba:6.3} µs  RNEA {t_rnea:6.3} µs  ABA {t_aba:6.3} µs  (Coriolis matrix {t_cor:6.3} µs, M a + C w {t_mcw:6.3} µs)",
        model.nv()
    );
    if let Some(p) = urdf.and_then(|u| pinocchio(&u, model.is_floating())) {
        let g = |k: &str| p[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "{:<40}        Pinocchio (Python bindings): CRBA {:6.3} µs  RNEA {:6.3} µs  ABA {:6.3} µs  (call overhead ≤ {:.3} µs)",
            "",
            g("crba"),
            g("rnea"),
            g("aba"),
            g("call_overhead_upper_bound")
        );
        println!(
            "{:<40}        ratio ours/Pinocchio-Python: CRBA {:.2}  RNEA {:.2}  ABA {:.2}",
            "",
            t_crba / g("crba"),
            t_rnea / g("rnea"),
            t_aba / g("aba")
        );
    } else {
        println!("{:<40}        (Pinocchio not available: python3 -c 'import pinocchio' failed)", "");
    }
    println!(
        "{:<40}        ratio ours/Pinocchio-C++ quoted for the 13-DOF robot (0.51, 1.0, 2.0 µs): {:.2} {:.2} {:.2}",
        "",
        t_crba / 0.51,
        t_rnea / 1.0,
        t_aba / 2.0
    );
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let sr_urdf = root.join("models/space_robot.urdf");
    bench("space robot, floating (13 DOF)", &MultibodyModel::space_robot(RootJoint::Floating), Some(sr_urdf.clone()));
    bench("space robot arm, fixed base (7 DOF)", &MultibodyModel::space_robot(RootJoint::Fixed), Some(sr_urdf));
    let panda = root.join("tests/data/panda_arm.urdf");
    let m = MultibodyModel::from_urdf_file(&panda, RootJoint::Fixed).expect("panda_arm.urdf");
    bench("Franka Panda, fixed base (7 DOF)", &m, Some(panda));
}
