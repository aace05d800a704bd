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
//! Free-floating runs start at zero total momentum: the base rows of the initial
//! velocity are replaced by W_b q̇_m (W_b = −H_bb⁻¹ H_bm of the true plant). They track
//! the fixed-base joint plan ([`SpaceRobot::plan`]) on the joints; the base is not
//! controlled and drifts, so the end effector leaves the Cartesian path by the base's
//! motion (reported by `base_drift_*`, `ee_*`, and the base coordinates' errors).
//! The J*-path plan ([`SpaceRobot::plan_free_floating`]) is not used by default: on the
//! paper path it meets a dynamic singularity at ≈ 5.45 s.

use std::sync::Arc;

use nalgebra::SVector;

use crate::control::Controller;
use crate::control::design::Design;
use crate::model::Plant;
use crate::model::space_robot::{GeneralizedArm, JointSpace, SpaceRobot, SpaceRobotMode};
use crate::model::two_link::TwoLink;
use crate::sim::config::{PlantConfig, ReferenceConfig, RunConfig};
use crate::sim::config_error::ConfigError;
use crate::sim::disturbance::{Disturbances, MeasurementErrors};
use crate::sim::engine::{Actuator, ClosedLoop, Ending, Numerics, StepObserver, simulate};
use crate::sim::metrics::MetricsAccumulator;
use crate::sim::trace::{Trace, TraceRecorder};
use crate::sim::trajectory::{Reference, Rest};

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

/// Run `controller` of `cfg` on the scenario drawn from `scenario_seed`.
pub fn run(cfg: &RunConfig, controller: &str, scenario_seed: u64, with_trace: bool) -> Result<RunOutput, ConfigError> {
    let ctrl = cfg
        .controllers
        .get(controller)
        .ok_or_else(|| ConfigError::new("controllers", format!("no controller named {controller:?}")))?;
    let key = format!("controllers.{controller}");
    match &cfg.plant {
        PlantConfig::TwoLink(p) => {
            let reference = rest_reference::<2, _>(&cfg.scenario.reference, &TwoLink::nominal(p));
            let controller = Design::new(ctrl, TwoLink::nominal(p), &key)?;
            run_plant(TwoLink::true_plant(p), controller, reference, cfg, scenario_seed, with_trace, |_, _, _| {})
        }
        PlantConfig::SpaceRobot(p) => {
            let nominal = SpaceRobot::nominal(p);
            let reference: Arc<dyn Reference<13>> = match &cfg.scenario.reference {
                ReferenceConfig::EePath(path) => Arc::new(
                    nominal
                        .plan(path, cfg.scenario.dt_s, cfg.scenario.duration_s)
                        .map_err(|e| ConfigError::new("scenario.reference", e.to_string()))?,
                ),
                other => rest_reference::<13, _>(other, &nominal),
            };
            let true_plant = SpaceRobot::true_plant(p);
            match p.mode {
                SpaceRobotMode::FreeFlying => {
                    let controller = Design::new(ctrl, nominal, &key)?;
                    run_plant(true_plant, controller, reference, cfg, scenario_seed, with_trace, |_, _, _| {})
                }
                SpaceRobotMode::FreeFloating => {
                    let controller = JointSpace::new(Design::<7, _>::new(ctrl, GeneralizedArm::new(nominal), &key)?);
                    run_plant(true_plant, controller, reference, cfg, scenario_seed, with_trace, zero_momentum)
                }
            }
        }
    }
}

/// Metric names of a plant (the same for every controller of a study).
pub fn metric_names(cfg: &RunConfig) -> Vec<String> {
    match &cfg.plant {
        PlantConfig::TwoLink(p) => names_for::<2, _>(&TwoLink::nominal(p), cfg),
        PlantConfig::SpaceRobot(p) => names_for::<13, _>(&SpaceRobot::nominal(p), cfg),
    }
}

fn names_for<const N: usize, P: Plant<N>>(plant: &P, cfg: &RunConfig) -> Vec<String> {
    MetricsAccumulator::<N>::new(
        cfg.metrics.clone(),
        &plant.coordinate_names(),
        &plant.output_names(),
        &[],
        cfg.scenario.dt_s,
        cfg.scenario.duration_s,
    )
    .names()
}

fn rest_reference<const N: usize, P: Plant<N>>(r: &ReferenceConfig, plant: &P) -> Arc<dyn Reference<N>> {
    let q = match r {
        ReferenceConfig::Hold { q } => q.clone(),
        _ => {
            let mut q = vec![0.0; plant.nq()];
            plant.neutral_config(&mut q);
            q
        }
    };
    Arc::new(Rest { q })
}

/// Free-floating initial velocity: base rows W_b q̇_m, so the total momentum is zero.
fn zero_momentum(plant: &SpaceRobot, q0: &[f64], v0: &mut SVector<f64, 13>) {
    let vm = v0.fixed_rows::<7>(6).into_owned();
    let vb = GeneralizedArm::new(plant.clone()).base_velocity(q0, &vm);
    v0.fixed_rows_mut::<6>(0).copy_from(&vb);
}

/// One closed loop of `controller` on `true_plant`; `adjust_v0` may amend the initial
/// velocity (given the true plant and q0) after the configuration's defaults.
fn run_plant<const N: usize, P: Plant<N>, C: Controller<N>>(
    true_plant: P,
    controller: C,
    reference: Arc<dyn Reference<N>>,
    cfg: &RunConfig,
    scenario_seed: u64,
    with_trace: bool,
    adjust_v0: impl Fn(&P, &[f64], &mut SVector<f64, N>),
) -> Result<RunOutput, ConfigError> {
    let sc = &cfg.scenario;
    let coordinate_names = true_plant.coordinate_names();
    let output_names = true_plant.output_names();
    let nq = true_plant.nq();
    let disturbances =
        Disturbances::<N>::build(sc.disturbances.values(), sc.disturbance_channel, sc.duration_s, scenario_seed);
    let actuator = Actuator {
        limit: SVector::repeat(sc.torque_limit_nm.unwrap_or(f64::INFINITY)),
        lowpass_hz: sc.torque_filter_hz,
    };
    let mut r0 = crate::control::RefPoint::<N>::at_rest(vec![0.0; true_plant.nq()]);
    reference.at(0.0, &mut r0);
    let q0 = sc.initial_q.clone().unwrap_or_else(|| r0.q.clone());
    let mut v0 = sc.initial_v.as_deref().map_or(r0.v, SVector::from_column_slice);
    adjust_v0(&true_plant, &q0, &mut v0);
    let onsets = disturbances.pulse_onsets_s();
    let mut cl = ClosedLoop::new(
        true_plant,
        controller,
        reference,
        disturbances,
        MeasurementErrors::build(sc.measurement_errors.as_ref()),
        actuator,
    );
    let mut metrics = MetricsAccumulator::<N>::new(
        cfg.metrics.clone(),
        &coordinate_names,
        &output_names,
        &onsets,
        sc.dt_s,
        sc.duration_s,
    );
    let mut recorder = with_trace.then(|| {
        TraceRecorder::<N>::new(&coordinate_names, &output_names, nq, sc.dt_s, sc.duration_s, sc.record_every())
    });
    let numerics = Numerics {
        dt_s: sc.dt_s,
        n_steps: sc.n_steps(),
        method: sc.method,
        control_every: sc.control_every(),
        max_velocity: sc.max_velocity,
        max_error: sc.max_error,
    };
    let mut x = cl.initial_state(&q0, &v0);
    let ending = {
        let mut observers: Vec<&mut dyn StepObserver<N>> = vec![&mut metrics];
        if let Some(r) = recorder.as_mut() {
            observers.push(r);
        }
        simulate(&mut cl, &mut x, &numerics, &mut observers)
    };
    Ok(RunOutput { ending, metrics: metrics.finish(), trace: recorder.map(TraceRecorder::finish) })
}
