//! Closed-loop tracking of the §3.1 end-effector path by the H∞ designs on the 13-DOF
//! space robot (free-flying, nominal model, no disturbance, no torque filter, starting
//! on the plan): the end effector must follow the planned path to < 1e−6 m.
//!
//! Also, informationally (printed with `--nocapture`), the 200 N, 10 ms end-effector
//! impulse at t = 1 s of Figs 8–9 for the three forms.
//!
//! The acceptance figures of the §3.1 studies (filter cost, recovery after the impulse
//! with mass uncertainty, free-floating momentum conservation, backstepping on this
//! plant) are asserted through the product's run path, on the study files themselves,
//! in `tests/it/space_robot_studies.rs`.

use std::sync::Arc;

use nalgebra::{SVector, Vector3};

use detumble::control::hinf::{Hinf, HinfForm, HinfParams};
use detumble::integrator::Method;
use detumble::model::Plant;
use detumble::model::space_robot::{SpaceRobot, SpaceRobotMode};
use detumble::sim::disturbance::{DisturbanceConfig, Disturbances, MeasurementErrors, PulseConfig, Target};
use detumble::sim::engine::{Actuator, ClosedLoop, Ending, Numerics, Sample, StepObserver, simulate};
use detumble::sim::trajectory::{PathParams, Reference};

/// Largest end-effector deviation from the planned Cartesian path and from the
/// end effector at q_d; largest joint and base errors; peak settling after `t_mark`.
#[derive(Default)]
struct Tracking {
    path: PathParams,
    max_ee_vs_path_m: f64,
    max_ee_vs_ref_m: f64,
    max_error: f64,
    max_tau: f64,
    /// Last time the EE error exceeded 1 mm (s).
    last_above_1mm_s: f64,
    peak_ee_error_m: f64,
}

impl StepObserver<13> for Tracking {
    fn observe(&mut self, s: &Sample<13>) {
        let ee = Vector3::new(s.outputs[0], s.outputs[1], s.outputs[2]);
        let ee_ref = Vector3::new(s.reference_outputs[0], s.reference_outputs[1], s.reference_outputs[2]);
        let (x_d, _, _) = self.path.ee_point(s.t);
        let e_path = (ee - x_d).norm();
        self.max_ee_vs_path_m = self.max_ee_vs_path_m.max(e_path);
        self.max_ee_vs_ref_m = self.max_ee_vs_ref_m.max((ee - ee_ref).norm());
        self.max_error = self.max_error.max(s.error.amax());
        self.max_tau = self.max_tau.max(s.tau_applied.amax());
        self.peak_ee_error_m = self.peak_ee_error_m.max(e_path);
        if e_path > 1e-3 {
            self.last_above_1mm_s = s.t;
        }
    }
}

fn run(form: HinfForm, impulse: bool, dt_s: f64) -> (Ending, Tracking) {
    let duration_s = 15.0;
    let nominal = SpaceRobot::paper(SpaceRobotMode::FreeFlying);
    let path = PathParams::default();
    let reference = nominal.plan(&path, dt_s, duration_s).expect("plan");
    let params = HinfParams { form: Some(form), ..Default::default() };
    let controller = Hinf::<13, _>::new(&params, nominal.clone()).expect("design");
    let mut q0 = vec![0.0; 14];
    let mut r0 = detumble::control::RefPoint::<13>::at_rest(vec![0.0; 14]);
    reference.at(0.0, &mut r0);
    q0.copy_from_slice(&r0.q);
    let disturbances: Vec<DisturbanceConfig> = if impulse {
        vec![DisturbanceConfig::Pulse(PulseConfig {
            target: Target::EndEffector,
            amplitude_n_m: None,
            force_n: Some(200.0),
            direction: None,
            width_s: 0.01,
            times_s: vec![1.0],
            period_s: None,
            start_s: 0.0,
            joints: None,
        })]
    } else {
        vec![]
    };
    let mut cl = ClosedLoop::new(
        nominal.clone(),
        controller,
        Arc::new(reference),
        Disturbances::build(disturbances.iter(), Default::default(), duration_s, 0),
        MeasurementErrors::build(None),
        Actuator { limit: SVector::repeat(f64::INFINITY), lowpass_hz: None },
    );
    let mut x = cl.initial_state(&q0, &r0.v);
    let numerics = rk4(dt_s, duration_s);
    let mut obs = Tracking { path, ..Default::default() };
    let end = simulate(&mut cl, &mut x, &numerics, &mut [&mut obs]);
    // The plant's own invariants along the way are the multibody tests' business; here
    // only that the base quaternion stayed unit.
    let q = &x[..14];
    let n = (q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6]).sqrt();
    assert!((n - 1.0).abs() < 1e-12);
    let _ = cl.plant_mut().nq();
    (end, obs)
}

/// Nominal model, no impulse, filter off, starting on the plan: the end effector stays on
/// the path to < 1e−6 m.
fn assert_tracks_the_path(form: HinfForm, name: &str) {
    let (end, t) = run(form, false, 1e-3);
    eprintln!(
        "{name}: {end:?}, max |EE − path| {:.2e} m, max |EE − EE(q_d)| {:.2e} m, max |q ⊖ q_d| {:.2e}, max |τ| {:.1}",
        t.max_ee_vs_path_m, t.max_ee_vs_ref_m, t.max_error, t.max_tau
    );
    assert_eq!(end, Ending::Completed);
    assert!(t.max_ee_vs_path_m < 1e-6, "{name}: {:e}", t.max_ee_vs_path_m);
}

/// RK4 at `dt_s` for `duration_s`, continuous control, loose divergence bounds.
fn rk4(dt_s: f64, duration_s: f64) -> Numerics {
    Numerics {
        dt_s,
        n_steps: (duration_s / dt_s).round() as usize,
        method: Method::Rk4,
        control_every: 1,
        max_velocity: 1e3,
        max_error: 1e3,
    }
}

#[test]
fn johansson_tracks_the_path_on_the_nominal_model() {
    assert_tracks_the_path(HinfForm::Johansson, "johansson");
}

#[test]
fn computed_torque_tracks_the_path_on_the_nominal_model() {
    assert_tracks_the_path(HinfForm::ComputedTorque, "computed-torque");
}

/// Figs 8–9 scenario, reported not asserted (slow: run with `--ignored --nocapture`).
#[test]
#[ignore]
fn impulse_response_of_the_three_forms() {
    for form in [HinfForm::Johansson, HinfForm::ComputedTorque, HinfForm::PaperLiteral] {
        let (end, t) = run(form, true, 1e-3);
        eprintln!(
            "{form:?} with 200 N × 10 ms at 1 s: {end:?}, peak |EE − path| {:.3e} m, last above 1 mm at {:.3} s, max |τ| {:.1}",
            t.peak_ee_error_m, t.last_above_1mm_s, t.max_tau
        );
    }
}

/// Free-floating: the H∞ design on the 7 joints through H* (GeneralizedArm), zero base
/// force, tracking the fixed-base joint plan while the base drifts at zero momentum.
/// (The J*-based plan of the same path meets a dynamic singularity: see
/// `free_floating_path_plan_meets_a_singularity`.)
#[test]
fn free_floating_joint_space_tracking() {
    use detumble::control::joint_space::JointSpace;
    use detumble::model::space_robot::GeneralizedArm;
    let duration_s = 15.0;
    let dt_s = 1e-3;
    let robot = SpaceRobot::paper(SpaceRobotMode::FreeFloating);
    let path = PathParams::default();
    let reference = robot.plan(&path, dt_s, duration_s).expect("plan");
    for form in [HinfForm::Johansson, HinfForm::ComputedTorque] {
        let params = HinfParams { form: Some(form), ..Default::default() };
        let inner = Hinf::<7, _>::new(&params, GeneralizedArm::new(robot.clone())).expect("design");
        let mut r0 = detumble::control::RefPoint::<13>::at_rest(vec![0.0; 14]);
        reference.at(0.0, &mut r0);
        let mut cl = ClosedLoop::new(
            robot.clone(),
            JointSpace::new(inner),
            Arc::new(reference.clone()),
            Disturbances::build([].iter(), Default::default(), duration_s, 0),
            MeasurementErrors::build(None),
            Actuator { limit: SVector::repeat(f64::INFINITY), lowpass_hz: None },
        );
        let mut x = cl.initial_state(&r0.q, &r0.v);
        let numerics = rk4(dt_s, duration_s);
        struct Watch(Tracking, f64, f64, f64);
        impl StepObserver<13> for Watch {
            fn observe(&mut self, s: &Sample<13>) {
                self.0.observe(s);
                self.1 = self.1.max(s.momentum.unwrap().iter().map(|x| x.abs()).fold(0.0, f64::max));
                self.2 = self.2.max(Vector3::new(s.outputs[6], s.outputs[7], s.outputs[8]).norm());
                self.3 = self.3.max(s.error.fixed_rows::<7>(6).amax());
            }
        }
        let mut obs = Watch(Tracking { path: path.clone(), ..Default::default() }, 0.0, 0.0, 0.0);
        let end = simulate(&mut cl, &mut x, &numerics, &mut [&mut obs]);
        eprintln!(
            "free-floating {form:?}: {end:?}, max |joint error| {:.2e} rad, max |momentum| {:.1e}, base drift up to {:.4} m, EE off the path by up to {:.3} m",
            obs.3, obs.1, obs.2, obs.0.max_ee_vs_path_m
        );
        assert_eq!(end, Ending::Completed);
        assert!(obs.3 < 1e-6, "{:e}", obs.3);
        assert!(obs.1 < 1e-8, "{:e}", obs.1);
    }
}

#[test]
fn free_floating_path_plan_meets_a_singularity() {
    let robot = SpaceRobot::paper(SpaceRobotMode::FreeFloating);
    let err = robot.plan_free_floating(&PathParams::default(), 1e-3, 15.0).unwrap_err();
    eprintln!("free-floating J* plan: {err}");
    // A short move stays regular and tracks.
    let short = PathParams { move_s: 3.0, hold_s: 0.0, end_m: [5.7, -0.3, 0.15], ..Default::default() };
    let table = robot.plan_free_floating(&short, 1e-3, 3.0).expect("short plan");
    let mut r = detumble::control::RefPoint::<13>::at_rest(vec![0.0; 14]);
    let mut rb = robot.clone();
    for k in 0..=30 {
        let t = 0.1 * k as f64;
        table.at(t, &mut r);
        let (x, _) = rb.ee_pose(&r.q);
        assert!((x - short.ee_point(t).0).norm() < 1e-6);
    }
}
