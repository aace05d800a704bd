//! The run configuration: what a study file says about plant, scenario, controllers and
//! metrics (everything but its `[study]` table), typed, with every check done once.
//!
//! Parsing goes through `serde_path_to_error`, so a wrong type or an unknown key is
//! reported with its dotted path (`scenario.dt_s: invalid type: string "x", expected f64`);
//! range checks name their key the same way.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::config_error::{ConfigError, check};
use crate::control::design::ControllerConfig;
use crate::integrator::Method;
use crate::model::space_robot::{SpaceRobotMode, SpaceRobotParams};
use crate::model::two_link::TwoLinkParams;
use crate::model::urdf_plant::UrdfParams;
use crate::sim::disturbance::{Channel, DisturbanceConfig, MeasurementErrorConfig};
use crate::sim::metrics::MetricsConfig;
use crate::sim::path_samples::sample_along;
pub use crate::sim::trajectory::ReferenceConfig;

/// One closed-loop setting: a plant, a scenario, named controllers and metric thresholds.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The plant (`kind = "two-link"`, `"space-robot"` or `"urdf"`).
    pub plant: PlantConfig,
    /// Duration, step, disturbances, reference, initial state.
    pub scenario: ScenarioConfig,
    /// Controllers by name; each runs on the same scenario (sorted by name).
    pub controllers: BTreeMap<String, ControllerConfig>,
    /// Metric thresholds (bands).
    #[serde(default)]
    pub metrics: MetricsConfig,
}

/// Which plant, and its parameters.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum PlantConfig {
    /// The 2-link arm of §3.2 (eq. 62–66).
    TwoLink(TwoLinkParams),
    /// The 13-DOF space robot of §3.1 (Table 1).
    SpaceRobot(SpaceRobotParams),
    /// Any URDF arm, on a fixed or a floating base.
    Urdf(UrdfParams),
}

impl PlantConfig {
    /// Number of coordinates the controllers act on: all of them, but for a free-floating
    /// base only the joints (the base is unactuated).
    pub fn controlled_dof(&self) -> Result<usize, ConfigError> {
        Ok(if self.free_floating() { self.joints()? } else { self.dof()? })
    }

    /// Whether the base floats unactuated.
    pub fn free_floating(&self) -> bool {
        match self {
            PlantConfig::TwoLink(_) => false,
            PlantConfig::SpaceRobot(p) => p.mode == SpaceRobotMode::FreeFloating,
            PlantConfig::Urdf(p) => p.base == crate::model::urdf_plant::UrdfBase::FreeFloating,
        }
    }

    /// sup_q ‖M_true(q) − M0(q)‖₂ (kg·m²) where it is known in closed form: the 2-link
    /// arm's at its ε (eq. 66); the default of backstepping's β1 (a URDF plant's is
    /// sampled along its reference: [`crate::sim::path_samples::sample_along`]).
    pub fn mass_uncertainty_bound(&self) -> Option<f64> {
        match self {
            PlantConfig::TwoLink(p) => Some(p.delta_m_norm_bound()),
            PlantConfig::SpaceRobot(_) | PlantConfig::Urdf(_) => None,
        }
    }

    /// Number of generalised coordinates.
    pub fn dof(&self) -> Result<usize, ConfigError> {
        match self {
            PlantConfig::TwoLink(_) => Ok(2),
            PlantConfig::SpaceRobot(_) => Ok(13),
            PlantConfig::Urdf(p) => p.dof("plant"),
        }
    }

    /// Whether the plant has a floating base (actuated or not): six `base_*` coordinates.
    pub fn floating_base(&self) -> bool {
        match self {
            PlantConfig::TwoLink(_) => false,
            PlantConfig::SpaceRobot(_) => true,
            PlantConfig::Urdf(p) => p.floating(),
        }
    }

    /// Number of joints (the generalised coordinates but a floating base's six).
    pub fn joints(&self) -> Result<usize, ConfigError> {
        Ok(self.dof()? - if self.floating_base() { 6 } else { 0 })
    }

    /// Length of the configuration vector (a floating base's quaternion has 4 entries).
    pub fn nq(&self) -> Result<usize, ConfigError> {
        Ok(self.dof()? + usize::from(self.joints()? != self.dof()?))
    }
}

fn default_dt() -> f64 {
    1e-4
}
fn default_record() -> f64 {
    1e-3
}
fn default_bound() -> f64 {
    1e3
}

/// Everything about one scenario but the plant.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Simulated time (s).
    pub duration_s: f64,
    /// Integration step (s). Default 1e−4.
    #[serde(default = "default_dt")]
    pub dt_s: f64,
    /// `rk4` (default) or `euler`.
    #[serde(default)]
    pub method: Method,
    /// Digital controller period (s), a multiple of dt, with zero-order hold. Default: continuous.
    pub control_period_s: Option<f64>,
    /// Time-history decimation (s), a multiple of dt. Default 1e−3.
    #[serde(default = "default_record")]
    pub record_every_s: f64,
    /// Per-coordinate actuator limit |τ_i| (N·m / N). Default: none.
    pub torque_limit_n_m: Option<f64>,
    /// First-order low-pass cut-off on the commanded force (Hz). Default: none.
    pub torque_filter_hz: Option<f64>,
    /// Where joint pulses and noise enter: `torque` (default) or `kinematic`.
    #[serde(default)]
    pub disturbance_channel: Channel,
    /// Disturbance sources by name.
    #[serde(default)]
    pub disturbances: BTreeMap<String, DisturbanceConfig>,
    /// Sinusoidal measurement errors (eq. 67). Default: none.
    pub measurement_errors: Option<MeasurementErrorConfig>,
    /// Initial configuration (length nq). Default: on the reference at t = 0.
    pub initial_q: Option<Vec<f64>>,
    /// Initial generalised velocity (length N). Default: the reference's.
    pub initial_v: Option<Vec<f64>>,
    /// The reference. Default: rest at the plant's neutral configuration.
    #[serde(default)]
    pub reference: ReferenceConfig,
    /// Divergence bound on |v_i| (rad/s or m/s). Default 1e3.
    #[serde(default = "default_bound")]
    pub max_velocity: f64,
    /// Divergence bound on |q ⊖ q_d|_i (rad or m). Default 1e3.
    #[serde(default = "default_bound")]
    pub max_error: f64,
}

/// Most integration steps of a run (`duration_s / dt_s`). What a run allocates grows with
/// them (its planned reference, noise samples, pulse onsets, and a recorded time history of
/// at most one sample per step: about 100 columns of f64 for the space robot, some 4 GB).
pub const MAX_STEPS: usize = 5_000_000;

/// `x` is a positive integer multiple of `dt`; returns the multiple.
fn steps_of(key: &str, x: f64, dt: f64) -> Result<usize, ConfigError> {
    check::positive(key, x)?;
    let k = (x / dt).round();
    if k < 1.0 || ((x / dt) - k).abs() > 1e-9 * k {
        return Err(ConfigError::new(key, format!("{x} s is not a positive multiple of dt = {dt} s")));
    }
    Ok(k as usize)
}

impl ScenarioConfig {
    /// Number of integration steps.
    pub fn n_steps(&self) -> usize {
        (self.duration_s / self.dt_s).round() as usize
    }
    /// Steps per controller update.
    pub fn control_every(&self) -> usize {
        self.control_period_s.map_or(1, |p| (p / self.dt_s).round() as usize)
    }
    /// Steps per recorded sample.
    pub fn record_every(&self) -> usize {
        (self.record_every_s / self.dt_s).round().max(1.0) as usize
    }

    /// All scenario checks for a plant with `n` coordinates and `nq` configuration entries.
    pub fn validate(&self, n: usize, nq: usize) -> Result<(), ConfigError> {
        check::positive("scenario.dt_s", self.dt_s)?;
        let steps = steps_of("scenario.duration_s", self.duration_s, self.dt_s)?;
        if steps > MAX_STEPS {
            return Err(ConfigError::new(
                "scenario.duration_s",
                format!(
                    "{} s at dt = {} s is {steps} integration steps, more than the limit of {MAX_STEPS}: \
                     simulate a shorter run or take a longer step",
                    self.duration_s, self.dt_s
                ),
            ));
        }
        steps_of("scenario.record_every_s", self.record_every_s, self.dt_s)?;
        if let Some(p) = self.control_period_s {
            steps_of("scenario.control_period_s", p, self.dt_s)?;
        }
        if let Some(l) = self.torque_limit_n_m {
            check::positive("scenario.torque_limit_n_m", l)?;
        }
        if let Some(f) = self.torque_filter_hz {
            check::positive("scenario.torque_filter_hz", f)?;
            if 2.0 * std::f64::consts::PI * f * self.dt_s > 1.0 {
                return Err(ConfigError::new(
                    "scenario.torque_filter_hz",
                    format!("{f} Hz is too fast for dt = {} s (need 2π f dt ≤ 1)", self.dt_s),
                ));
            }
        }
        check::positive("scenario.max_velocity", self.max_velocity)?;
        check::positive("scenario.max_error", self.max_error)?;
        for (name, d) in &self.disturbances {
            d.validate(&format!("scenario.disturbances.{name}"), n, self.dt_s)?;
        }
        if let Some(m) = &self.measurement_errors {
            m.validate("scenario.measurement_errors", n)?;
        }
        if let Some(q) = &self.initial_q {
            check::length("scenario.initial_q", q.len(), nq)?;
        }
        if let Some(v) = &self.initial_v {
            check::length("scenario.initial_v", v.len(), n)?;
        }
        if let ReferenceConfig::Hold { q } = &self.reference {
            check::length("scenario.reference.q", q.len(), nq)?;
        }
        Ok(())
    }
}

impl RunConfig {
    /// Parse and check a run document (a study file without its `[study]` table): every
    /// check, the controllers' included.
    pub fn from_table(doc: &toml::Table) -> Result<Self, ConfigError> {
        let cfg = Self::parse(doc)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Parse and check a run document but for whether each controller can be built from
    /// its values ([`RunConfig::check_controller`]); a wrong type or unknown key anywhere,
    /// the controllers' tables included, is still an error here.
    pub fn from_table_but_controllers(doc: &toml::Table) -> Result<Self, ConfigError> {
        let cfg = Self::parse(doc)?;
        cfg.validate_but_controllers()?;
        Ok(cfg)
    }

    /// The typed document (types and unknown keys checked), plant defaults filled.
    fn parse(doc: &toml::Table) -> Result<Self, ConfigError> {
        let mut cfg: RunConfig = serde_path_to_error::deserialize(toml::Value::Table(doc.clone())).map_err(|e| {
            let path = e.path().to_string();
            ConfigError::new(
                if path == "." { "(document)".to_string() } else { path },
                e.into_inner().message().trim().to_string(),
            )
        })?;
        cfg.fill_plant_defaults()?;
        Ok(cfg)
    }

    /// Parse and check TOML text (a `[study]` table, if present, is ignored here).
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let mut doc: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ConfigError::new("(file)", format!("not valid TOML: {}", e.message())))?;
        doc.remove("study");
        Self::from_table(&doc)
    }

    /// Controller settings whose default comes from the plant: backstepping's β1 is the
    /// plant's mass-uncertainty bound where one is known (so that it follows ε), or, on a
    /// URDF plant, the bound sampled along the reference ([`sample_along`]).
    fn fill_plant_defaults(&mut self) -> Result<(), ConfigError> {
        let unset = |c: &ControllerConfig| matches!(c, ControllerConfig::Backstepping(b) if b.beta1.is_none());
        let bound = match &self.plant {
            PlantConfig::Urdf(_) if self.controllers.values().any(unset) => {
                self.validate_but_controllers()?;
                let PlantConfig::Urdf(p) = &self.plant else { unreachable!("matched above") };
                let sc = &self.scenario;
                Some(sample_along(p, &sc.reference, sc.dt_s, sc.duration_s)?.mass_bound)
            }
            other => other.mass_uncertainty_bound(),
        };
        for c in self.controllers.values_mut() {
            if let ControllerConfig::Backstepping(b) = c {
                b.beta1 = b.beta1.or(bound);
            }
        }
        Ok(())
    }

    /// Every check: [`RunConfig::validate_but_controllers`], then every controller's.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_but_controllers()?;
        self.controllers.keys().try_for_each(|name| self.check_controller(name))
    }

    /// Every check of plant, scenario and metrics, and that there is a controller.
    fn validate_but_controllers(&self) -> Result<(), ConfigError> {
        match &self.plant {
            PlantConfig::TwoLink(p) => p.validate("plant")?,
            PlantConfig::SpaceRobot(p) => p.validate("plant")?,
            PlantConfig::Urdf(p) => p.validate("plant")?,
        }
        self.scenario.validate(self.plant.dof()?, self.plant.nq()?)?;
        match &self.scenario.reference {
            ReferenceConfig::EePath(_) if matches!(self.plant, PlantConfig::TwoLink(_)) => {
                return Err(ConfigError::new(
                    "scenario.reference.kind",
                    "ee_path needs plant.kind = \"space-robot\" or \"urdf\"",
                ));
            }
            ReferenceConfig::JointQuintic(q) => q.validate("scenario.reference", self.plant.joints()?)?,
            ReferenceConfig::EePath(path) => {
                path.validate("scenario.reference", self.plant.joints()?)?;
                // a URDF arm's path is planned now: an unreachable A or B, or a
                // singularity on the way, is refused before any run
                if let PlantConfig::Urdf(p) = &self.plant {
                    sample_along(p, &self.scenario.reference, self.scenario.dt_s, self.scenario.duration_s)?;
                }
            }
            _ => {}
        }
        if self.controllers.is_empty() {
            return Err(ConfigError::new("controllers", "at least one controller is needed"));
        }
        for name in self.controllers.keys() {
            check::identifier(&format!("controllers.{name}"), name)?;
        }
        self.metrics.validate("metrics")
    }

    /// Whether controller `name` can be built from its values on this plant: the checks of
    /// its constructor (gains, exponents, γ above its bound, …), errors keyed
    /// `controllers.<name>.…`. A study classifies such an error at a design point as that
    /// controller's `infeasible` runs (see [`crate::study::spec`]).
    pub fn check_controller(&self, name: &str) -> Result<(), ConfigError> {
        let prefix = format!("controllers.{name}");
        match self.controllers.get(name) {
            None => Err(ConfigError::new("controllers", format!("no controller named {name:?}"))),
            Some(ControllerConfig::Backstepping(b)) => b.validate(&prefix),
            Some(ControllerConfig::Hinf(h)) => h.validate(&prefix, self.plant.controlled_dof()?),
            Some(ControllerConfig::User(u)) => u.validate(&prefix, self.plant.controlled_dof()?),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn backstepping_beta1(text: &str) -> Result<Option<f64>, ConfigError> {
        let cfg = RunConfig::from_toml_str(text)?;
        match &cfg.controllers["backstepping"] {
            ControllerConfig::Backstepping(b) => Ok(b.beta1),
            _ => panic!("not a backstepping controller"),
        }
    }

    #[test]
    fn beta1_defaults_to_the_plants_bound_and_is_required_where_none_is_known() {
        let s1 = include_str!("../../studies/paper_2link_s1.toml");
        let at = |eps: f64| backstepping_beta1(&s1.replacen("eps = 0.5", &format!("eps = {eps:?}"), 1)).unwrap();
        // sup_q ‖ΔM‖₂ at ε = 0.5, by the closed form of two_link.rs, 0.024376 kg·m²
        assert_eq!(at(0.5), Some(TwoLinkParams::default().delta_m_norm_bound()));
        assert!((at(0.5).unwrap() - 0.024376).abs() < 1e-6);
        // it follows ε (an ε sweep keeps the design's assumption true): at ε = 1,
        // ΔM = [[0.028, 0.018 c], [0.018 c, 0.030]], ‖ΔM‖₂ ≤ 0.029 + √(0.001² + 0.018²)
        assert!((at(1.0).unwrap() - (0.029 + 0.000325f64.sqrt())).abs() < 1e-12);
        // a study's own value wins
        let set = s1.replacen("preset = \"paper\"", "preset = \"paper\"\nbeta1 = 0.05", 1);
        assert_eq!(backstepping_beta1(&set).unwrap(), Some(0.05));
        // the space robot has no closed-form bound: the study must give one
        let robot = include_str!("../../studies/backstepping_space_robot.toml");
        let without = robot.replacen("beta1 = 210.0", "", 1);
        assert_ne!(without, robot);
        assert_eq!(backstepping_beta1(&without).unwrap_err().key, "controllers.backstepping.beta1");
    }
}
