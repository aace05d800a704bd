//! `[tune.analysis]` (issue 18, point 6): a candidate's closed-loop H∞ norm over the
//! analysis grid as a tune metric. Known answer: the peak over ω of the largest singular
//! value of the closed loop's frequency response at each grid point, by a frequency sweep
//! (independent of the bounded-real lemma the analysis solves). Then a tune bounded by the norm: every feasible
//! evaluation keeps the bound, the history's constraint column is the analysis of its
//! parameters, and bad `[tune.analysis]` input exits 2 naming the key.

use crate::common::{detumble, tmp};

use std::path::Path;

use detumble::control::design::ControllerConfig;
use detumble::control::lmi::generated::two_link_grid;
use detumble::model::two_link::TwoLinkParams;
use detumble::tune::analysis::Analysis;
use detumble::tune::file::TuneFile;
use detumble::tune::history::{HistoryLayout, read_history};
use nalgebra::{Complex, DMatrix};

/// A tune of the H∞ weights Q1, Q2 (computed-torque form) of the 2-link arm on two short
/// runs, J = the mean RMS error, with `tail` appended (constraints, `[tune.analysis]`).
fn tune_text(form: &str, eps: [f64; 2], tail: &str) -> String {
    format!(
        r#"[study]
name = "analysis_tune"
seed = 3
replicates = 2

[plant]
kind = "two-link"
eps = 0.5

[scenario]
duration_s = 1.0
dt_s = 1e-3
method = "rk4"
initial_q = [0.3, -0.2]

[controllers.hinf]
design = "hinf"
form = "{form}"
q1 = 1.0
q2 = 100.0
r = 1.0
gamma = 2.0

[[tune.parameters]]
path = "controllers.hinf.q1"
lower = 0.1
upper = 10.0
scale = "log"

[[tune.parameters]]
path = "controllers.hinf.q2"
lower = 1.0
upper = 1000.0
scale = "log"

[[tune.objective]]
metric = "rms_error_rad"
statistic = "mean"

[tune.search]
method = "nelder-mead"
budget = 12
seed = 1

[tune.validation]
seed = 4

[tune.analysis]
problem = "two-link"
eps = [{:?}, {:?}]
q1 = 1.0
q2 = 100.0
r = 1.0

[tune.analysis.grid]
range_points = 3
angle_points = 5
{tail}
"#,
        eps[0], eps[1]
    )
}

/// The H∞ norm of ẋ = A x + B w, z = C x (A Hurwitz): the peak over ω of the largest
/// singular value of C (jω I − A)⁻¹ B, by a log sweep refined around its maximum
/// (frequency domain, independent of the bounded-real lemma).
fn sweep_norm(a: &DMatrix<f64>, b: &DMatrix<f64>, c: &DMatrix<f64>) -> f64 {
    let cplx = |m: &DMatrix<f64>| m.map(|x| Complex::new(x, 0.0));
    let (a, b, c) = (cplx(a), cplx(b), cplx(c));
    let n = a.nrows();
    let gain = |w: f64| {
        let m = DMatrix::<Complex<f64>>::identity(n, n) * Complex::new(0.0, w) - &a;
        let x = m.lu().solve(&b).expect("jω not an eigenvalue");
        (&c * x).singular_values().max()
    };
    let (mut lo, mut hi) = (-4.0f64, 4.0f64);
    let mut best = gain(0.0);
    for _ in 0..8 {
        let steps = 1000;
        let (mut arg, mut top) = (lo, 0.0);
        for i in 0..=steps {
            let x = lo + (hi - lo) * i as f64 / steps as f64;
            let g = gain(10f64.powf(x));
            if g > top {
                (arg, top) = (x, g);
            }
        }
        best = f64::max(best, top);
        let step = (hi - lo) / steps as f64;
        (lo, hi) = (arg - 2.0 * step, arg + 2.0 * step);
    }
    best
}

/// The worst sweep norm over the analysis grid (ε, q2 − q1) of the 2-link error system
/// ẍ-form x = [ė; e]: ë = G (u + w), u = K x, z = [√q1 ė; √q2 e; √r u].
fn grid_sweep_norm(k: &DMatrix<f64>, eps: [f64; 2], points: (usize, usize), (q1, q2, r): (f64, f64, f64)) -> f64 {
    let grid = two_link_grid(&TwoLinkParams::default(), eps, points).unwrap();
    let mut worst = 0.0f64;
    for (_, g) in grid {
        let mut a = DMatrix::<f64>::zeros(4, 4);
        let mut b = DMatrix::<f64>::zeros(4, 2);
        for i in 0..2 {
            a[(2 + i, i)] = 1.0;
            for j in 0..2 {
                b[(i, j)] = g[(i, j)];
            }
        }
        let a_cl = &a + &b * k;
        let mut c = DMatrix::<f64>::zeros(6, 4);
        for i in 0..2 {
            c[(i, i)] = q1.sqrt();
            c[(2 + i, 2 + i)] = q2.sqrt();
        }
        let u = k * r.sqrt();
        c.view_mut((4, 0), (2, 4)).copy_from(&u);
        worst = worst.max(sweep_norm(&a_cl, &b, &c));
    }
    worst
}

#[test]
fn the_norm_is_the_frequency_sweep_peak_over_the_grid() {
    for form in ["computed-torque", "paper-literal"] {
        let (file, _) = TuneFile::load(&tune_text(form, [0.0, 1.0], "")).unwrap();
        let analysis = file.analysis.as_ref().unwrap();
        for x in [[1.0, 100.0], [0.3, 20.0], [5.0, 700.0]] {
            let study = file.candidate_study(&x).unwrap();
            let norm = analysis.norm(&study, "hinf").unwrap();
            // the candidate's own gain, from its controller table
            let table = study.base["controllers"]["hinf"].clone();
            let ControllerConfig::Hinf(params) = table.try_into().unwrap() else { panic!() };
            let k = params.design("", 2).unwrap().linear_gain().unwrap().unwrap();
            let expected = grid_sweep_norm(&k, [0.0, 1.0], (3, 5), (1.0, 100.0, 1.0));
            assert!((norm - expected).abs() < 1e-5 * expected, "{form} {x:?}: BRL {norm}, sweep {expected}");
        }
    }
}

#[test]
fn a_tune_bounded_by_the_norm_keeps_the_bound_on_every_feasible_candidate() {
    let d = tmp("tune_analysis", "bounded");
    let probe = tune_text("computed-torque", [0.0, 1.0], "");
    let (file, _) = TuneFile::load(&probe).unwrap();
    let analysis: &Analysis = file.analysis.as_ref().unwrap();
    let norm_at = |x: &[f64]| analysis.norm(&file.candidate_study(x).unwrap(), "hinf").unwrap();
    // a bound just above the start's norm: the start is feasible, larger gains may not be
    let bound = 1.001 * norm_at(&file.start);
    let constraint =
        format!("[[tune.constraints]]\nmetric = \"closed_loop_hinf_norm\"\nstatistic = \"max\"\nupper = {bound}\n");
    let path = d.join("tune.toml");
    std::fs::write(&path, tune_text("computed-torque", [0.0, 1.0], &constraint)).unwrap();
    let out = d.join("out");
    let o = detumble(&["tune", path.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let layout = HistoryLayout {
        parameters: vec!["controllers.hinf.q1".into(), "controllers.hinf.q2".into()],
        constraints: vec!["max(closed_loop_hinf_norm)".into()],
        problem: String::new(),
    };
    let rows = read_history(&out.join("history.parquet"), &layout).unwrap();
    assert_eq!(rows.len(), 12);
    for r in &rows {
        let norm = r.evaluation.constraints[0];
        assert_eq!(
            norm,
            norm_at(&r.parameters),
            "evaluation {}: the column is the analysis of its parameters",
            r.index
        );
        if file.spec.objective.feasible(&r.evaluation) {
            assert!(norm <= bound, "evaluation {}", r.index);
        }
    }
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("tune.json")).unwrap()).unwrap();
    let c = &j["validation"]["constraints"][0];
    assert_eq!((c["metric"].as_str(), c["met_by_best"].as_bool()), (Some("closed_loop_hinf_norm"), Some(true)), "{c}");
}

fn refused(d: &Path, name: &str, text: &str, key: &str) {
    let path = d.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    let out = d.join(name);
    let o = detumble(&["tune", path.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{name}: {err}");
    assert!(err.contains(key), "{name}: {err}");
    assert!(!out.exists(), "{name}: nothing written");
}

#[test]
fn bad_analysis_input_exits_2_naming_the_key() {
    let d = tmp("tune_analysis", "bad");
    refused(&d, "johansson", &tune_text("johansson", [0.0, 1.0], ""), "tune.analysis");
    refused(&d, "eps", &tune_text("computed-torque", [0.0, 1.5], ""), "tune.analysis.eps[1]");
    let space = tune_text("computed-torque", [0.0, 1.0], "")
        .replace("problem = \"two-link\"\neps = [0.0, 1.0]", "problem = \"space-robot\"\nscale = [1.0, 1.2]");
    refused(&d, "plant", &space, "tune.analysis.problem");
    let unknown =
        tune_text("computed-torque", [0.0, 1.0], "").replace("[tune.analysis.grid]", "bogus = 1\n[tune.analysis.grid]");
    refused(&d, "unknown", &unknown, "tune.analysis");
    // the analysis metric without [tune.analysis]
    let text = tune_text("computed-torque", [0.0, 1.0], "")
        .replace("metric = \"rms_error_rad\"", "metric = \"closed_loop_hinf_norm\"");
    let metric = text[..text.find("[tune.analysis]").unwrap()].to_string();
    refused(&d, "metric", &metric, "tune.objective[0].metric");
}
