//! The paper's §3.2 scenarios on the 2-link arm with backstepping + FTISMDO, run through
//! the library API (`RunConfig` → `sim::run::run`) from the shipped study files.
//!
//! S1 (Figs 11–14): ε = 0.5 and the measurement errors of eq. 67, RK4, dt = 1e−4 s, 50 s.
//! The figures are those of an independent implementation of the same reading
//! (`docs/paper.md`): |q(50 s)| ≈ 1e−4 rad, |q_j| < 1e−2 rad after
//! ≈ 6.0 s (q1) and 5.5 s (q2), RMS q ≈ 0.137, 0.068 rad, peak applied torque 2 N·m.
//! S2 (Figs 15–18): S1 plus the one-shot and periodic pulses and the torque noise.
//!
//! Measured figures are printed with `--nocapture`.

use detumble::sim::config::RunConfig;
use detumble::sim::engine::Ending;
use detumble::sim::run::{RunOutput, run};

const S1: &str = include_str!("../../studies/paper_2link_s1.toml");
const S2: &str = include_str!("../../studies/paper_2link_s2.toml");

/// The same scenario with a second controller, `printed`: the paper preset with eq. 50's
/// signs (controller tables are the last tables of the study files).
fn with_printed_law(study: &str) -> String {
    format!("{study}\n[controllers.printed]\ndesign = \"backstepping\"\npreset = \"paper\"\nlaw = \"printed\"\n")
}

fn run_named(text: &str, controller: &str) -> RunOutput {
    let cfg = RunConfig::from_toml_str(text).expect("study parses");
    cfg.validate().expect("study is valid");
    run(&cfg, controller, 0, true).expect("run builds")
}

fn metric(out: &RunOutput, name: &str) -> f64 {
    out.metrics.iter().find(|(n, _)| n == name).unwrap_or_else(|| panic!("no metric {name}")).1
}

fn column<'a>(out: &'a RunOutput, name: &str) -> &'a [f64] {
    let trace = out.trace.as_ref().expect("trace requested");
    trace.column(name).unwrap_or_else(|| panic!("no column {name} in {:?}", trace.names()))
}

/// max |q_j| over t ≥ `from` s, from the recorded time history.
fn max_abs_after(out: &RunOutput, q: &str, from: f64) -> f64 {
    let t = column(out, "t_s");
    column(out, q).iter().zip(t).filter(|&(_, &t)| t >= from - 1e-9).fold(0.0f64, |m, (q, _)| m.max(q.abs()))
}

#[test]
fn s1_reproduces_the_reference_figures() {
    let out = run_named(S1, "backstepping");
    assert_eq!(out.ending, Ending::Completed);
    let q_end = [metric(&out, "final_error_q_1_rad"), metric(&out, "final_error_q_2_rad")];
    let settle = [metric(&out, "settling_time_q_1_s"), metric(&out, "settling_time_q_2_s")];
    let rms = [metric(&out, "rms_error_q_1_rad"), metric(&out, "rms_error_q_2_rad")];
    let peak = metric(&out, "peak_torque_n_m");
    let demanded =
        column(&out, "tau_cmd_1_n_m").iter().chain(column(&out, "tau_cmd_2_n_m")).fold(0.0f64, |m, t| m.max(t.abs()));
    eprintln!(
        "S1: |q(50 s)| = [{:.3e}, {:.3e}] rad, settling (1e−2 rad) = {settle:.4?} s, \
         RMS q = {rms:.5?} rad, peak applied {peak:.4} N·m, peak demanded {demanded:.3} N·m",
        q_end[0], q_end[1]
    );
    assert!(q_end[0] < 3e-4 && q_end[1] < 3e-4, "|q(50 s)| = {q_end:?}");
    assert!((settle[0] - 6.0).abs() < 0.5, "q1 settles at {} s", settle[0]);
    assert!((settle[1] - 5.5).abs() < 0.5, "q2 settles at {} s", settle[1]);
    assert_eq!(metric(&out, "settling_censored"), 0.0);
    assert!((rms[0] / 0.137 - 1.0).abs() < 0.05, "RMS q1 = {}", rms[0]);
    assert!((rms[1] / 0.068 - 1.0).abs() < 0.05, "RMS q2 = {}", rms[1]);
    assert!(peak <= 2.0 + 1e-12, "applied torque peaked at {peak} N·m");
}

#[test]
fn s2_converges() {
    let out = run_named(S2, "backstepping");
    assert_eq!(out.ending, Ending::Completed);
    let tail = [max_abs_after(&out, "q_1_rad", 45.0), max_abs_after(&out, "q_2_rad", 45.0)];
    eprintln!(
        "S2: max |q| over [45, 50] s = [{:.3e}, {:.3e}] rad, |q(50 s)| = [{:.3e}, {:.3e}] rad, \
         RMS q = [{:.4}, {:.4}] rad, recovery (1e−2 rad) = {:.3} s",
        tail[0],
        tail[1],
        metric(&out, "final_error_q_1_rad"),
        metric(&out, "final_error_q_2_rad"),
        metric(&out, "rms_error_q_1_rad"),
        metric(&out, "rms_error_q_2_rad"),
        metric(&out, "recovery_time_s"),
    );
    assert!(tail[0] < 1e-2 && tail[1] < 1e-2, "max |q| over the last 5 s = {tail:?}");
}

#[test]
fn s2_printed_law_fails_where_the_sign_consistent_one_converges() {
    let text = with_printed_law(S2);
    let good = run_named(&text, "backstepping");
    let bad = run_named(&text, "printed");
    let tail = |o: &RunOutput| max_abs_after(o, "q_1_rad", 45.0).max(max_abs_after(o, "q_2_rad", 45.0));
    let (g, b) = (tail(&good), tail(&bad));
    eprintln!("S2 max |q| over [45, 50] s: sign-consistent {g:.3e} rad, printed {b:.3e} rad ({:?})", bad.ending);
    assert!(g < 1e-2, "sign-consistent law: {g}");
    assert!(b > 1e-2, "printed law converged anyway: {b}");
}

#[test]
fn s1_with_the_printed_coupling_stops_at_an_indefinite_mass_matrix() {
    // eq. 63 as printed (M2 = m1 r1 l1 cos(q2 − q1)): det M < 0 for |cos(q2 − q1)| > 0.39,
    // so the arm cannot reach q = 0 (cos = 1) without crossing a singular mass matrix.
    let text = S1.replacen("eps = 0.5", "eps = 0.5\ncoupling = \"printed\"", 1);
    assert_ne!(text, S1);
    let out = run_named(&text, "backstepping");
    eprintln!("S1, printed coupling: {:?}", out.ending);
    match out.ending {
        Ending::Diverged { t_s, .. } => assert!(t_s < 10.0, "stopped at {t_s} s"),
        other => panic!("expected a mass-matrix fault, got {other:?}"),
    }
}

/// S2 over 0–0.3 s without noise, by the Rust run and by scripts/reference_2link.py with
/// `options`; prints and checks the largest difference of every column, within `q_tol` for
/// the angles (rad) and `rest_tol` for the rates and torques.
fn s2_against_python_reference(options: &[&str], q_tol: f64, rest_tol: f64) {
    // The script implements the same reading independently. The noise is drawn from
    // another generator there, so it is off in both; the dynamics are discontinuous, so two
    // implementations agree to round-off only for a while, then drift.
    let text = S2.replacen("duration_s = 50.0", "duration_s = 0.3", 1).replacen(
        "amplitude_n_m = 4e-6",
        "amplitude_n_m = 0.0",
        1,
    );
    assert!(text.contains("duration_s = 0.3") && text.contains("amplitude_n_m = 0.0"), "S2 file changed shape");
    let out = run_named(&text, "backstepping");
    assert_eq!(out.ending, Ending::Completed);
    let csv =
        std::env::temp_dir().join(format!("detumble-python-reference-{}-{}.csv", std::process::id(), options.len()));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/reference_2link.py");
    let status = std::process::Command::new("python3")
        .args([script, "--duration", "0.3", "--no-noise", "--trajectory"])
        .arg(&csv)
        .args(options)
        .stdout(std::process::Stdio::null())
        .status()
        .expect("python3 runs (the CI installs it)");
    assert!(status.success(), "{script} {options:?} failed");
    let table = std::fs::read_to_string(&csv).expect("reference trajectory");
    let _ = std::fs::remove_file(&csv);
    let mut lines = table.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().expect("number")).collect()).collect();
    assert_eq!(rows.len(), column(&out, "t_s").len(), "1 ms samples over 0–0.3 s");
    for (c, name) in header.iter().enumerate() {
        let ours = column(&out, name);
        let worst = rows.iter().zip(ours).map(|(r, o)| (r[c] - o).abs()).fold(0.0f64, f64::max);
        eprintln!("{name}: max |Rust − Python {options:?}| over 0–0.3 s = {worst:.2e}");
        let tolerance = if name.starts_with("q_") || *name == "t_s" { q_tol } else { rest_tol };
        assert!(worst <= tolerance, "{name} differs by {worst:e}");
    }
}

#[test]
fn s2_agrees_with_the_scalar_python_reference_to_round_off_over_0_3_s() {
    // Plain Python floats, libm's pow and sin, the closed-form 2×2 algebra in our order:
    // to the bit for ≈ 0.55 s when measured. q̇ and τ see the sgn terms through 1/M (≈ 25
    // for joint 2): a looser bound.
    s2_against_python_reference(&[], 1e-12, 1e-9);
}

#[test]
fn s2_agrees_with_the_numpy_reference_over_0_3_s() {
    // The numpy per-step implementation the benchmark times (per_run --numpy): LAPACK's LU
    // solve rounds differently from the closed form, and the chattering observer (|s|^0.04
    // near s = 0) amplifies it, measured 1.4e−11 rad in q, 7e−11 rad/s in q̇, 5.4e−8 N·m in
    // τ. A different reading (β1 = 0.02438 for ε = 0.5's bound) moves q by 3.5e−6 rad.
    s2_against_python_reference(&["--numpy"], 1e-10, 1e-6);
}
