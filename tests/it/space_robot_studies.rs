//! The space-robot studies of `studies/` through the product's run path
//! ([`detumble::sim::run::run`]): they validate and complete, and the §3.1 acceptance
//! figures hold with margins (measured values in the comments, from these runs at
//! dt = 1e−3 s, RK4).
//!
//! - Acceptance 1: the 20 Hz torque filter costs < 1e−4 m of end-effector tracking on
//!   the nominal plant without impulse (measured 2.7e−5 m computed-torque, 4.9e−5 m
//!   paper-literal, 5.4e−5 m Johansson; < 2e−10 m without the filter).
//! - Acceptance 2: paper preset + impulse + 10 % mass/inertia uncertainty: all three
//!   forms complete. Worst joint recovery into 1e−3 rad after the kick: computed-torque
//!   0.575 s, paper-literal 4.25 s, Johansson 8.76 s; EE error at 15 s 1.0e−11 m,
//!   2.4e−5 m, 1.7e−3 m. The paper's "stable within 0.5 s" is met by none of them at
//!   this band (computed-torque comes closest); paper-literal (ζ ≈ 0.1) rings for ~5 s.
//! - Acceptance 6: free-floating, total momentum constant between impulses.
//! - The floating-base columns: the §3.1 run's arm joints peak at 17.3 N·m (q_3), its
//!   base attitude at 62.6 N·m (base_ry), which `peak_torque_n_m` reports.

use detumble::sim::config::RunConfig;
use detumble::sim::engine::Ending;
use detumble::sim::run::{FLOATING_BASE_COLUMNS, RunOutput, metric_names, run};

fn study(name: &str) -> String {
    std::fs::read_to_string(format!("{}/studies/{name}.toml", env!("CARGO_MANIFEST_DIR"))).expect(name)
}

fn config(text: &str) -> RunConfig {
    RunConfig::from_toml_str(text).expect("valid study")
}

fn metric(out: &RunOutput, name: &str) -> f64 {
    out.metrics.iter().find(|(n, _)| n == name).unwrap_or_else(|| panic!("no metric {name}")).1
}

/// Worst recovery time over the 7 joints (s).
fn joint_recovery(out: &RunOutput) -> f64 {
    (1..=7).map(|i| metric(out, &format!("recovery_time_q_{i}_s"))).fold(0.0, f64::max)
}

const IMPULSE: &str = "[scenario.disturbances.impulse]\nkind = \"pulse\"\ntarget = \"end_effector\"\nforce_n = 200.0\nwidth_s = 0.01\ntimes_s = [1.0]\n";

#[test]
fn every_space_robot_study_validates() {
    for name in [
        "paper_space_robot_hinf",
        "paper_space_robot_forms",
        "backstepping_space_robot",
        "space_robot_free_floating",
        "hinf_2link",
    ] {
        let cfg = config(&study(name));
        assert!(!cfg.controllers.is_empty(), "{name}");
        assert!(detumble::sim::run::metric_names(&cfg).iter().any(|n| n == "recovery_time_s"));
    }
}

/// Acceptance 2 and metrics item 5: the paper scenario with all three forms.
#[test]
fn paper_scenario_three_forms_complete_and_recover() {
    let text = study("paper_space_robot_forms");
    assert!(text.contains(IMPULSE));
    let cfg = config(&text);
    let mut report = Vec::new();
    for (name, max_recovery_s, max_final_ee_m) in
        [("computed_torque", 0.8, 1e-6), ("paper_literal", 6.0, 1e-4), ("johansson", 15.0, 5e-3)]
    {
        let out = run(&cfg, name, 0, false).expect("run");
        assert_eq!(out.ending, Ending::Completed, "{name}");
        let rec = joint_recovery(&out);
        let ee_final = metric(&out, "ee_final_error_m");
        report.push(format!(
            "{name}: joint recovery {rec:.3} s (worst coordinate {:.3} s), EE recovery {:.3} s, EE error max {:.3e} m, at 15 s {ee_final:.3e} m",
            metric(&out, "recovery_time_s"),
            metric(&out, "ee_recovery_time_s"),
            metric(&out, "ee_max_error_m"),
        ));
        // The kick does leave the band (else the recovery time would be trivially 0).
        assert!(metric(&out, "peak_error_after_onset_rad") > 1e-3, "{name}");
        assert!(rec > 0.0 && rec < max_recovery_s, "{name}: {rec}");
        assert!(ee_final < max_final_ee_m, "{name}: {ee_final:e}");
    }
    eprintln!("{}", report.join("\n"));
}

/// Metrics item 5: the recovery window opens at the end-effector impulse's onset, and
/// `ee_final_error_m` is the error at the end time (15 s).
#[test]
fn recovery_is_timed_from_the_end_effector_impulse() {
    let text = study("paper_space_robot_hinf");
    let cfg = config(&text);
    let with = run(&cfg, "hinf_paper", 0, true).expect("run");
    // Shift the impulse by 2 s: the recovery time (from onset) stays about the same.
    let later = config(&text.replace("times_s = [1.0]", "times_s = [3.0]"));
    let shifted = run(&later, "hinf_paper", 0, false).expect("run");
    let (a, b) = (joint_recovery(&with), joint_recovery(&shifted));
    eprintln!("paper preset: joint recovery {a:.3} s after an impulse at 1 s, {b:.3} s after one at 3 s");
    assert!(a > 1.0 && b > 1.0 && (a - b).abs() < 1.5, "{a} {b}");
    // ee_final_error_m is the trace's last EE error, at t = 15 s.
    let tr = with.trace.as_ref().expect("trace");
    let t = tr.column("t_s").expect("t");
    assert!((t[t.len() - 1] - 15.0).abs() < 1e-9);
    let last = |c: &str| *tr.column(c).unwrap_or_else(|| panic!("{c}")).last().unwrap();
    let d: f64 = ["x", "y", "z"]
        .iter()
        .map(|a| (last(&format!("ee_{a}_m")) - last(&format!("ref_ee_{a}_m"))).powi(2))
        .sum::<f64>()
        .sqrt();
    let m = metric(&with, "ee_final_error_m");
    assert!((d - m).abs() <= 1e-12 + 1e-9 * m, "{d:e} vs {m:e}");
}

/// Acceptance 1: the cost of the 20 Hz torque filter, nominal plant, no impulse.
#[test]
fn torque_filter_costs_little_tracking() {
    let text = study("paper_space_robot_forms")
        .replace(IMPULSE, "")
        .replace("mass_factor = 1.1", "mass_factor = 1.0")
        .replace("inertia_factor = 1.1", "inertia_factor = 1.0");
    let filtered = config(&text);
    let unfiltered = config(&text.replace("torque_filter_hz = 20.0\n", ""));
    assert_eq!(unfiltered.scenario.torque_filter_hz, None);
    for name in ["computed_torque", "paper_literal", "johansson"] {
        let f = run(&filtered, name, 0, false).expect("run");
        let u = run(&unfiltered, name, 0, false).expect("run");
        assert_eq!(f.ending, Ending::Completed);
        let (ef, eu) = (metric(&f, "ee_max_error_m"), metric(&u, "ee_max_error_m"));
        eprintln!(
            "{name}: max EE error {eu:.2e} m unfiltered, {ef:.2e} m with the 20 Hz filter (RMS {:.2e} m), RMS error over the angles {:.2e} rad",
            metric(&f, "ee_rms_error_m"),
            metric(&f, "rms_error_rad")
        );
        assert!(eu < 1e-8, "{name}: {eu:e}");
        assert!(ef < 1e-4, "{name}: {ef:e}");
    }
}

/// Acceptance 6: free-floating, zero base force; total momentum zero until the kick at
/// 1 s and constant after it, to 1e−9 of the momentum the kick gives.
#[test]
fn free_floating_momentum_is_conserved_between_impulses() {
    let cfg = config(&study("space_robot_free_floating"));
    for name in ["hinf_paper", "hinf_computed_torque", "backstepping"] {
        let out = run(&cfg, name, 0, true).expect("run");
        assert_eq!(out.ending, Ending::Completed, "{name}");
        let tr = out.trace.as_ref().expect("trace");
        let t = tr.column("t_s").unwrap();
        let cols: Vec<&[f64]> = ["x_n_s", "y_n_s", "z_n_s", "rx_n_m_s", "ry_n_m_s", "rz_n_m_s"]
            .iter()
            .map(|c| tr.column(&format!("momentum_{c}")).unwrap_or_else(|| panic!("momentum_{c}")))
            .collect();
        // Unactuated base: the applied base force is zero throughout.
        let base_tau: Vec<&String> = tr.names().iter().filter(|n| n.starts_with("tau_base_")).collect();
        assert_eq!(base_tau.len(), 6, "{:?}", tr.names());
        for n in base_tau {
            assert!(tr.column(n).unwrap().iter().all(|&x| x == 0.0), "{name}: {n}");
        }
        let h = |k: usize| -> [f64; 6] { std::array::from_fn(|i| cols[i][k]) };
        let dist =
            |a: [f64; 6], b: [f64; 6], r: std::ops::Range<usize>| r.map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt();
        let before: Vec<usize> = (0..t.len()).filter(|&k| t[k] <= 1.0 + 1e-9).collect();
        let after: Vec<usize> = (0..t.len()).filter(|&k| t[k] >= 1.02 - 1e-9).collect();
        let h0 = h(before[0]);
        let h1 = h(after[0]);
        let zero = [0.0; 6];
        // The kick: 200 N × 10 ms = 2 N·s of linear momentum.
        let p_kick = dist(h1, zero, 0..3);
        let l_kick = dist(h1, zero, 3..6);
        assert!((p_kick - 2.0).abs() < 1e-6, "{name}: {p_kick}");
        let (mut drift_before, mut drift_after) = ([0.0f64; 2], [0.0f64; 2]);
        for &k in &before {
            drift_before[0] = drift_before[0].max(dist(h(k), h0, 0..3));
            drift_before[1] = drift_before[1].max(dist(h(k), h0, 3..6));
        }
        for &k in &after {
            drift_after[0] = drift_after[0].max(dist(h(k), h1, 0..3));
            drift_after[1] = drift_after[1].max(dist(h(k), h1, 3..6));
        }
        eprintln!(
            "free-floating {name}: |h(0)| = {:.1e}; kick {p_kick:.6} N·s, {l_kick:.4} N·m·s; drift before {:.1e} N·s / {:.1e} N·m·s, after {:.1e} / {:.1e}; metrics {:.1e} / {:.1e}; base drift {:.4} m, EE off the path at 15 s by {:.3} m, joint recovery {:.3} s",
            dist(h0, zero, 0..6),
            drift_before[0],
            drift_before[1],
            drift_after[0],
            drift_after[1],
            metric(&out, "linear_momentum_drift_n_s"),
            metric(&out, "angular_momentum_drift_n_m_s"),
            metric(&out, "base_drift_max_m"),
            metric(&out, "ee_final_error_m"),
            joint_recovery(&out),
        );
        assert!(dist(h0, zero, 0..6) < 1e-9 * p_kick, "{name}: initial momentum");
        assert!(drift_before[0] < 1e-9 * p_kick && drift_before[1] < 1e-9 * l_kick, "{name}: {drift_before:?}");
        assert!(drift_after[0] < 1e-9 * p_kick && drift_after[1] < 1e-9 * l_kick, "{name}: {drift_after:?}");
        // The metrics (max over both conserved segments) agree.
        assert!(metric(&out, "linear_momentum_drift_n_s") < 1e-9 * p_kick);
        assert!(metric(&out, "angular_momentum_drift_n_m_s") < 1e-9 * l_kick);
        // The joints track the fixed-base plan; the base, unactuated, drifts.
        assert!(joint_recovery(&out) < 6.0, "{name}");
        assert!(metric(&out, "peak_error_after_onset_base_rz_rad") > 1e-2, "{name}: the base should rotate");
    }
}

/// Backstepping (tracking form) on the §3.1 scenario, gains of the study.
#[test]
fn backstepping_on_the_space_robot_recovers() {
    let cfg = config(&study("backstepping_space_robot"));
    let out = run(&cfg, "backstepping", 0, false).expect("run");
    assert_eq!(out.ending, Ending::Completed);
    let rec = joint_recovery(&out);
    let ee = metric(&out, "ee_final_error_m");
    eprintln!("backstepping on the space robot: joint recovery {rec:.3} s, EE error at 15 s {ee:.2e} m");
    assert!(rec > 0.0 && rec < 0.3, "{rec}");
    assert!(ee < 1e-6, "{ee:e}");
}

/// The H∞ forms on the 2-link S2 scenario complete (recovery reported).
#[test]
fn hinf_forms_on_the_two_link_arm_complete() {
    let cfg = config(&study("hinf_2link"));
    for name in cfg.controllers.keys() {
        let out = run(&cfg, name, 0, false).expect("run");
        eprintln!(
            "2-link S2 {name}: {:?}, recovery {:.3} s (censored {}), RMS error {:.3e} rad, saturated {:.3}",
            out.ending,
            metric(&out, "recovery_time_s"),
            metric(&out, "recovery_censored"),
            metric(&out, "rms_error_rad"),
            metric(&out, "saturated_fraction")
        );
        assert_eq!(out.ending, Ending::Completed, "{name}");
    }
}

/// The numbers behind the backstepping study's β1 choice (informational, slow-ish):
/// sup ‖M_true − M0‖₂ and ‖M0⁻¹‖₂ along the planned path, 10 % heavier arm.
#[test]
#[ignore]
fn delta_m_bound_along_the_plan() {
    use detumble::control::RefPoint;
    use detumble::model::Plant;
    use detumble::model::space_robot::SpaceRobotParams;
    use detumble::sim::trajectory::{PathParams, Reference};
    let p = SpaceRobotParams { mass_factor: 1.1, inertia_factor: 1.1, ..Default::default() };
    let (mut nominal, mut truth) = (p.build_nominal("plant").unwrap(), p.build_true("plant").unwrap());
    let plan = nominal.plan(&PathParams::default(), 1e-3, 15.0).unwrap();
    let mut r = RefPoint::<13>::at_rest(vec![0.0; 14]);
    let (mut dm, mut inv) = (0.0f64, 0.0f64);
    for k in 0..=150 {
        plan.at(0.1 * k as f64, &mut r);
        let m0 = nominal.mass_matrix(&r.q);
        let d = truth.mass_matrix(&r.q) - m0;
        let ev = d.symmetric_eigen().eigenvalues;
        dm = dm.max(ev.iter().map(|x| x.abs()).fold(0.0, f64::max));
        inv = inv.max(1.0 / m0.symmetric_eigen().eigenvalues.min());
    }
    eprintln!("along the plan: sup ‖ΔM‖₂ = {dm:.4} kg·m², sup ‖M0⁻¹‖₂ = {inv:.4}");
}

/// A floating base's own columns split `peak_torque_*` by what it acts on: the arm's joints
/// (Fig 8's torques), the base attitude, the base position; after the metrics, as
/// `metric_names` lists them. Free-floating, the base takes no control torque.
#[test]
fn floating_base_columns_split_the_peak_torque_between_joints_and_base() {
    for (name, free_floating) in [("paper_space_robot_hinf", false), ("space_robot_free_floating", true)] {
        let cfg = config(&study(name));
        let out = run(&cfg, "hinf_paper", 1, false).unwrap();
        let names: Vec<String> = out.metrics.iter().map(|(n, _)| n.clone()).collect();
        assert_eq!(names, metric_names(&cfg), "{name}");
        assert_eq!(names[names.len() - 3..], FLOATING_BASE_COLUMNS.map(String::from), "{name}");
        let peak = |coords: &[&str], unit: &str| {
            coords.iter().map(|c| metric(&out, &format!("peak_torque_{c}_{unit}"))).fold(0.0, f64::max)
        };
        let joints = peak(&["q_1", "q_2", "q_3", "q_4", "q_5", "q_6", "q_7"], "n_m");
        let attitude = peak(&["base_rx", "base_ry", "base_rz"], "n_m");
        assert_eq!(metric(&out, "peak_joint_torque_n_m"), joints, "{name}");
        assert_eq!(metric(&out, "peak_base_torque_n_m"), attitude, "{name}");
        assert_eq!(metric(&out, "peak_base_force_n"), metric(&out, "peak_torque_n"), "{name}");
        assert_eq!(metric(&out, "peak_torque_n_m"), joints.max(attitude), "{name}: the pooled column");
        if free_floating {
            assert_eq!(attitude, 0.0, "{name}: an unactuated base");
        } else {
            assert!((joints - 17.27).abs() < 0.01 && (attitude - 62.57).abs() < 0.01, "{name}: {joints} {attitude}");
        }
    }
}
