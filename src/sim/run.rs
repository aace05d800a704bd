//! One closed-loop run from a checked [`RunConfig`]: build the plant pair (true and
//! nominal), the reference, the controller, the disturbances; integrate; collect the
//! metrics and, on request, the time history.
//!
//! Plants have their size in their type (`Plant<2>`, `Plant<13>`): this is the one place
//! that dispatches from the configuration to a monomorphised loop. The controller is
//! always a [`Design`] built over a nominal plant; the one twist is the free-floating
//! space robot, where the design is built over the 7-joint reduced model
//! ([`GeneralizedArm`]: H*, C*) and wrapped by [`JointSpace`] (zero base force), so the
//! loop is `run_plant::<13, SpaceRobot, JointSpace<Design<7, GeneralizedArm>>>`.
//!
//! A URDF plant ([`UrdfPlants`]) takes one of these loops by its joint count: a fixed
//! base `run_plant::<6 | 7, FixedArm<_>, Design<_, FixedArm<_>>>`, a floating base the
//! space robot's two (the same code, so the space robot's own URDF gives its rows). Its
//! rows end with `beta1_kg_m2` and `min_manipulability`
//! ([`crate::sim::path_samples`]). A floating base (the space robot, a URDF arm on a
//! floating base) adds [`FLOATING_BASE_COLUMNS`] after the metrics.
//!
//! Free-floating runs start at zero total momentum: the base rows of the initial
//! velocity are replaced by W_b q̇_m (W_b = −H_bb⁻¹ H_bm of the true plant). They track
//! the fixed-base joint plan ([`SpaceRobot::plan`]) on the joints; the base is not
//! controlled and drifts, so the end effector leaves the Cartesian path by the base's
//! motion (reported by `base_drift_*`, `ee_*`, and the base coordinates' errors).
//! The J*-path plan ([`SpaceRobot::plan_free_floating`]) is not used by default: on the
//! paper path it meets a dynamic singularity at ≈ 5.45 s.

use std::sync::Arc;

use nalgebra::SVector;

use crate::config_error::ConfigError;
use crate::control::backstepping::Backstepping;
use crate::control::design::{ControllerConfig, Design};
use crate::control::joint_space::JointSpace;
use crate::control::{Controller, RefPoint};
use crate::lane::{F64x4, Real};
use crate::model::Plant;
use crate::model::fixed_arm::FixedArm;
use crate::model::space_robot::{GeneralizedArm, SpaceRobot, SpaceRobotMode};
use crate::model::two_link::TwoLink;
use crate::model::urdf_plant::UrdfPlants;
use crate::sim::config::{PlantConfig, RunConfig, ScenarioConfig};
use crate::sim::disturbance::{Disturbances, MeasurementErrors};
use crate::sim::engine::{Actuator, ClosedLoop, Ending, Numerics, RunInputs, StepObserver, simulate_lanes};
use crate::sim::metrics::{CoordinateKind, FAMILIES, MetricsAccumulator, column_info, column_names, nan_max};
use crate::sim::path_samples::sample_along;
use crate::sim::trace::{Trace, TraceRecorder};
use crate::sim::trajectory::{PathPlanner, Reference, build_reference};

/// What one run produced.
#[derive(Debug)]
pub struct RunOutput {
    /// How it ended.
    pub ending: Ending,
    /// Metrics by name, in a fixed order for the plant.
    pub metrics: Vec<(String, f64)>,
    /// The decimated time history, if asked for.
    pub trace: Option<Trace>,
}

/// One run of a study: its configuration, the controller's name, the scenario seed.
pub type RunSpec<'a> = (&'a RunConfig, &'a str, u64);

/// Run `controller` of `cfg` on the scenario drawn from `scenario_seed` (its time history,
/// at most one sample per step, is bounded by [`crate::sim::config::MAX_STEPS`]).
pub fn run(cfg: &RunConfig, controller: &str, scenario_seed: u64, with_trace: bool) -> Result<RunOutput, ConfigError> {
    let ctrl = controller_config(cfg, controller)?;
    let key = format!("controllers.{controller}");
    let out = match &cfg.plant {
        PlantConfig::TwoLink(p) => {
            let nominal = TwoLink::nominal(p);
            let reference = reference::<2, _>(cfg, &nominal, None)?;
            let controller = Design::new(ctrl, nominal, &key)?;
            run_one(TwoLink::true_plant(p), controller, reference, cfg, scenario_seed, with_trace, |_, _, _| {})
        }
        PlantConfig::SpaceRobot(p) => {
            run_floating(SpaceRobot::nominal(p), SpaceRobot::true_plant(p), cfg, ctrl, &key, scenario_seed, with_trace)?
        }
        PlantConfig::Urdf(p) => {
            let mut out = match p.build("plant")? {
                UrdfPlants::Fixed6(nominal, truth) => {
                    run_fixed(nominal, truth, cfg, ctrl, &key, scenario_seed, with_trace)?
                }
                UrdfPlants::Fixed7(nominal, truth) => {
                    run_fixed(nominal, truth, cfg, ctrl, &key, scenario_seed, with_trace)?
                }
                UrdfPlants::Floating(nominal, truth) => {
                    run_floating(nominal, truth, cfg, ctrl, &key, scenario_seed, with_trace)?
                }
            };
            let beta1 = match ctrl {
                ControllerConfig::Backstepping(b) => b.beta1.unwrap_or(f64::NAN),
                ControllerConfig::Hinf(_) | ControllerConfig::User(_) => f64::NAN,
            };
            let sc = &cfg.scenario;
            let along = sample_along(p, &sc.reference, sc.dt_s, sc.duration_s)?;
            out.metrics.push((BETA1_COLUMN.to_string(), beta1));
            out.metrics.push((MANIPULABILITY_COLUMN.to_string(), along.min_manipulability));
            out
        }
    };
    Ok(out)
}

/// Result column of a URDF plant: the smallest manipulability along the reference
/// ([`crate::sim::path_samples::PathSamples::min_manipulability`]).
pub const MANIPULABILITY_COLUMN: &str = "min_manipulability";

/// Result column of a URDF plant: the β1 (kg·m²) of a backstepping run (NaN for H∞), the
/// study's value or the bound sampled along the reference ([`crate::sim::path_samples::sample_along`]).
pub const BETA1_COLUMN: &str = "beta1_kg_m2";

/// One run on a fixed-base arm.
fn run_fixed<const N: usize>(
    nominal: FixedArm<N>,
    truth: FixedArm<N>,
    cfg: &RunConfig,
    ctrl: &ControllerConfig,
    key: &str,
    seed: u64,
    with_trace: bool,
) -> Result<RunOutput, ConfigError> {
    let reference = reference::<N, _>(cfg, &nominal, Some(&nominal))?;
    let controller = Design::new(ctrl, nominal, key)?;
    Ok(run_one(truth, controller, reference, cfg, seed, with_trace, |_, _, _| {}))
}

/// Result columns of a floating-base plant (the space robot, a URDF arm on a floating
/// base), after the metrics: the peak applied torque on the arm joints (N·m), on the base
/// attitude (N·m) and the peak force on the base position (N), apart, where
/// `peak_torque_n_m` pools the joints with the base attitude (Fig 8 shows the joints).
pub const FLOATING_BASE_COLUMNS: [&str; 3] = ["peak_joint_torque_n_m", "peak_base_torque_n_m", "peak_base_force_n"];

/// The values of [`FLOATING_BASE_COLUMNS`], from a run's per-coordinate `peak_torque_<c>_<u>`
/// columns: the base's coordinates are the `base_*` ones, its attitude the angles among
/// them; the other coordinates are the arm's joints. NaN where any of them is NaN.
fn floating_base_peaks(metrics: &[(String, f64)]) -> [f64; 3] {
    let mut peaks = [0.0; 3];
    for (name, value) in metrics {
        let Some(c) = column_info(name).filter(|i| i.family.stem == "peak_torque").and_then(|i| i.coordinate) else {
            continue;
        };
        let slot = match (c.starts_with("base_"), CoordinateKind::of(c)) {
            (false, _) => 0,
            (true, CoordinateKind::Angle) => 1,
            (true, CoordinateKind::Length) => 2,
        };
        peaks[slot] = nan_max(peaks[slot], *value);
    }
    peaks
}

/// One run on the space robot, or on a URDF arm on a floating base: the whole robot under
/// a free-flying design, or the joints under a free-floating one (see the module docs),
/// with [`FLOATING_BASE_COLUMNS`] after the metrics.
fn run_floating(
    nominal: SpaceRobot,
    truth: SpaceRobot,
    cfg: &RunConfig,
    ctrl: &ControllerConfig,
    key: &str,
    seed: u64,
    with_trace: bool,
) -> Result<RunOutput, ConfigError> {
    let reference = reference::<13, _>(cfg, &nominal, Some(&nominal))?;
    let mut out = match nominal.mode() {
        SpaceRobotMode::FreeFlying => {
            let controller = Design::new(ctrl, nominal, key)?;
            run_one(truth, controller, reference, cfg, seed, with_trace, |_, _, _| {})
        }
        SpaceRobotMode::FreeFloating => {
            let controller = JointSpace::new(Design::<7, _>::new(ctrl, GeneralizedArm::new(nominal), key)?);
            run_one(truth, controller, reference, cfg, seed, with_trace, zero_momentum)
        }
    };
    let peaks = floating_base_peaks(&out.metrics);
    out.metrics.extend(FLOATING_BASE_COLUMNS.iter().zip(peaks).map(|(n, v)| (n.to_string(), v)));
    Ok(out)
}

/// [`run_plant`] of one run (f64).
fn run_one<const N: usize, P: Plant<N>, C: Controller<N>>(
    truth: P,
    controller: C,
    reference: Arc<dyn Reference<N>>,
    cfg: &RunConfig,
    seed: u64,
    with_trace: bool,
    adjust_v0: impl Fn(&P, &[f64], &mut SVector<f64, N>),
) -> RunOutput {
    let mut outputs = run_plant(truth, controller, vec![reference], &[cfg], &[seed], with_trace, adjust_v0);
    outputs.pop().expect("one run")
}

/// The reference of `cfg` on the (nominal) `plant` ([`build_reference`]).
fn reference<const N: usize, P: Plant<N>>(
    cfg: &RunConfig,
    plant: &P,
    planner: Option<&dyn PathPlanner<N>>,
) -> Result<Arc<dyn Reference<N>>, ConfigError> {
    build_reference(&cfg.scenario.reference, cfg.scenario.dt_s, cfg.scenario.duration_s, plant, planner)
}

/// Four runs of backstepping designs on the 2-link arm in the four lanes of [`F64x4`]
/// (no time histories), with the same outputs as four calls of [`run`]; `None` when they
/// cannot share a batch: another plant or design, a configuration error, different
/// numerics (step, duration, method, control period, bounds, filter on or off) or a
/// different structure of the controller (law, ‖ẋ2‖ source, observer channel,
/// differentiator order). Everything else (ε, gains, disturbances, seeds, initial
/// state, limits) may differ between lanes.
pub fn run_lanes(runs: &[RunSpec; 4]) -> Option<Vec<RunOutput>> {
    let cfgs: Vec<&RunConfig> = runs.iter().map(|r| r.0).collect();
    let (sc0, num0) = (&cfgs[0].scenario, numerics(&cfgs[0].scenario));
    let same = cfgs.iter().all(|c| {
        numerics(&c.scenario) == num0 && c.scenario.torque_filter_hz.is_some() == sc0.torque_filter_hz.is_some()
    });
    if !same {
        return None;
    }
    let mut trues = Vec::with_capacity(4);
    let (mut nominals, mut controllers, mut references) = (Vec::new(), Vec::new(), Vec::new());
    for &(cfg, name, _) in runs {
        let (PlantConfig::TwoLink(p), Ok(ControllerConfig::Backstepping(params))) =
            (&cfg.plant, controller_config(cfg, name))
        else {
            return None;
        };
        trues.push(TwoLink::true_plant(p));
        nominals.push(TwoLink::nominal(p));
        controllers.push(Backstepping::new(params, TwoLink::nominal(p)).ok()?);
        references.push(reference::<2, _>(cfg, &TwoLink::nominal(p), None).ok()?);
    }
    let controller = Backstepping::<2, TwoLink<F64x4>, F64x4>::pack(&controllers, TwoLink::pack(&nominals))?;
    let seeds: Vec<u64> = runs.iter().map(|r| r.2).collect();
    Some(run_plant(TwoLink::<F64x4>::pack(&trues), controller, references, &cfgs, &seeds, false, |_, _, _| {}))
}

fn controller_config<'a>(cfg: &'a RunConfig, controller: &str) -> Result<&'a ControllerConfig, ConfigError> {
    cfg.controllers
        .get(controller)
        .ok_or_else(|| ConfigError::new("controllers", format!("no controller named {controller:?}")))
}

/// The numerical settings of a scenario.
fn numerics(sc: &ScenarioConfig) -> Numerics {
    Numerics {
        dt_s: sc.dt_s,
        n_steps: sc.n_steps(),
        method: sc.method,
        control_every: sc.control_every(),
        max_velocity: sc.max_velocity,
        max_error: sc.max_error,
    }
}

/// Metric names of a plant (the same for every controller of a study).
pub fn metric_names(cfg: &RunConfig) -> Vec<String> {
    let coordinates = match &cfg.plant {
        PlantConfig::TwoLink(p) => TwoLink::nominal(p).coordinate_names(),
        PlantConfig::SpaceRobot(p) => SpaceRobot::nominal(p).coordinate_names(),
        PlantConfig::Urdf(p) => match p.build("plant") {
            Ok(UrdfPlants::Fixed6(n, _)) => n.coordinate_names(),
            Ok(UrdfPlants::Fixed7(n, _)) => n.coordinate_names(),
            Ok(UrdfPlants::Floating(n, _)) => n.coordinate_names(),
            Err(_) => Vec::new(),
        },
    };
    let mut names = column_names(FAMILIES, &coordinates);
    if cfg.plant.floating_base() {
        names.extend(FLOATING_BASE_COLUMNS.map(String::from));
    }
    if matches!(cfg.plant, PlantConfig::Urdf(_)) {
        names.push(BETA1_COLUMN.to_string());
        names.push(MANIPULABILITY_COLUMN.to_string());
    }
    names
}

/// Free-floating initial velocity: base rows W_b q̇_m, so the total momentum is zero.
fn zero_momentum(plant: &SpaceRobot, q0: &[f64], v0: &mut SVector<f64, 13>) {
    let vm = v0.fixed_rows::<7>(6).into_owned();
    let vb = GeneralizedArm::new(plant.clone()).base_velocity(q0, &vm);
    v0.fixed_rows_mut::<6>(0).copy_from(&vb);
}

/// One closed loop of `controller` on `true_plant`, for the runs `cfgs` (one per lane of
/// `T`, with numerics checked equal by the caller); `adjust_v0` may amend a run's initial
/// velocity (given the true plant and q0) after the configuration's defaults.
fn run_plant<const N: usize, P: Plant<N, T>, C: Controller<N, T>, T: Real>(
    true_plant: P,
    controller: C,
    references: Vec<Arc<dyn Reference<N>>>,
    cfgs: &[&RunConfig],
    scenario_seeds: &[u64],
    with_trace: bool,
    adjust_v0: impl Fn(&P, &[f64], &mut SVector<f64, N>),
) -> Vec<RunOutput> {
    let coordinate_names = true_plant.coordinate_names();
    let output_names = true_plant.output_names();
    let nq = true_plant.nq();
    let mut runs = Vec::with_capacity(T::LANES);
    let (mut q0, mut v0) = (vec![T::zero(); nq], SVector::<T, N>::zeros());
    let mut metrics = Vec::with_capacity(T::LANES);
    let mut recorders = Vec::with_capacity(T::LANES);
    let mut errors = Vec::with_capacity(T::LANES);
    for (l, ((cfg, reference), &seed)) in cfgs.iter().zip(references).zip(scenario_seeds).enumerate() {
        let sc = &cfg.scenario;
        let disturbances =
            Disturbances::<N>::build(sc.disturbances.values(), sc.disturbance_channel, sc.duration_s, seed);
        metrics.push(MetricsAccumulator::<N>::new(
            cfg.metrics.clone(),
            &coordinate_names,
            &output_names,
            &disturbances.pulse_onsets_s(),
            sc.dt_s,
            sc.duration_s,
        ));
        recorders.push(with_trace.then(|| {
            TraceRecorder::<N>::new(&coordinate_names, &output_names, nq, sc.dt_s, sc.duration_s, sc.record_every())
        }));
        let mut r0 = RefPoint::<N>::at_rest(vec![0.0; nq]);
        reference.at(0.0, &mut r0);
        let q0_l = sc.initial_q.clone().unwrap_or_else(|| r0.q.clone());
        let mut v0_l = sc.initial_v.as_deref().map_or(r0.v, SVector::from_column_slice);
        adjust_v0(&true_plant, &q0_l, &mut v0_l);
        for (q, q_l) in q0.iter_mut().zip(&q0_l) {
            *q = q.with_lane(l, *q_l);
        }
        for (v, v_l) in v0.iter_mut().zip(&v0_l) {
            *v = v.with_lane(l, *v_l);
        }
        errors.push(MeasurementErrors::build(sc.measurement_errors.as_ref()));
        runs.push(RunInputs::new(reference, disturbances));
    }
    let lane_value = |f: fn(&ScenarioConfig) -> f64| T::from_lanes(|l| f(&cfgs[l].scenario));
    let actuator = Actuator {
        limit: SVector::repeat(lane_value(|sc| sc.torque_limit_n_m.unwrap_or(f64::INFINITY))),
        lowpass_hz: cfgs[0].scenario.torque_filter_hz.map(|_| lane_value(|sc| sc.torque_filter_hz.unwrap_or(0.0))),
    };
    let mut cl = ClosedLoop::with_runs(true_plant, controller, MeasurementErrors::pack(&errors), runs, actuator);
    let mut x = cl.initial_state(&q0, &v0);
    let endings = {
        let mut observers: Vec<Vec<&mut dyn StepObserver<N>>> = metrics
            .iter_mut()
            .zip(recorders.iter_mut())
            .map(|(m, r)| {
                let mut lane: Vec<&mut dyn StepObserver<N>> = vec![m];
                if let Some(r) = r.as_mut() {
                    lane.push(r);
                }
                lane
            })
            .collect();
        let mut lanes: Vec<&mut [&mut dyn StepObserver<N>]> = observers.iter_mut().map(|o| o.as_mut_slice()).collect();
        simulate_lanes(&mut cl, &mut x, &numerics(&cfgs[0].scenario), &mut lanes)
    };
    endings
        .into_iter()
        .zip(metrics)
        .zip(recorders)
        .map(|((ending, m), r)| RunOutput { ending, metrics: m.finish(), trace: r.map(TraceRecorder::finish) })
        .collect()
}
