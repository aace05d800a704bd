//! Designs a user brings: the [`UserDesign`] trait a user's crate implements, the
//! [`Registry`] of design names it registers them under, and the adapter that runs one in
//! the closed loop like a built-in design ([`UserLoop`], a [`Controller`] of any size).
//!
//! The built-in [`Controller<N>`] trait is generic over the plant's size N (2, 6, 7, 13)
//! and the lane type, so a user's trait over them could not be held as one object. A
//! user's controller instead works on slices of length `dof` and sees its nominal model
//! through a small object-safe view ([`NominalModel`]): one implementation serves every
//! plant. It runs alone (never in SIMD lanes).
//!
//! The registry is installed once per process ([`Registry::install`], which
//! [`crate::cli::main_with`] calls); parsing a study's `controllers.<name>` table looks the
//! `design` name up in it, so a user's design is swept, tuned and searched by dotted path
//! like every key of a study.

use std::collections::BTreeMap;
use std::fmt::Debug;
use std::sync::{Arc, OnceLock};

use nalgebra::SVector;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::config_error::ConfigError;
use crate::control::{Actuate, Controller, Forces, Measurement, RefPoint};
use crate::model::Plant;

/// The `design` names of the built-in designs ([`crate::control::design::ControllerConfig`]),
/// which a user's design cannot take.
pub const BUILT_IN_DESIGNS: [&str; 2] = ["backstepping", "hinf"];

/// The nominal model M0, C0 a user's controller is designed on (the plant the study
/// gives its controllers: ε, mass factors and the like make the true plant differ). Slices
/// of length `dof` unless said otherwise; the 2-link arm and the space robot have no
/// gravity, so the bias is C0(q, q̇) q̇ alone.
pub trait NominalModel {
    /// Number of controlled coordinates (the length of v, τ and the errors).
    fn dof(&self) -> usize;
    /// Length of the configuration q (larger than `dof` for a quaternion base).
    fn nq(&self) -> usize;
    /// M0(q) (kg·m² or kg), row-major `dof × dof` into `out`.
    fn mass_matrix(&mut self, q: &[f64], out: &mut [f64]);
    /// The inverse dynamics M0(q) a + C0(q, v) v (N·m or N) into `out`.
    fn inverse_dynamics(&mut self, q: &[f64], v: &[f64], a: &[f64], out: &mut [f64]);
    /// The tangent-space error q ⊖ q_ref (rad or m; joint differences, base position and
    /// rotation vector) into `out`.
    fn config_error(&self, q: &[f64], q_ref: &[f64], out: &mut [f64]);
}

/// What a user's controller sees at one evaluation.
#[derive(Debug, Clone, Copy)]
pub struct ControlInput<'a> {
    /// Time (s).
    pub t: f64,
    /// Measured configuration q_m (length `nq`).
    pub q: &'a [f64],
    /// Measured velocity q̇_m (length `dof`).
    pub v: &'a [f64],
    /// Desired configuration q_d (length `nq`).
    pub q_d: &'a [f64],
    /// Desired velocity q̇_d.
    pub v_d: &'a [f64],
    /// Desired acceleration q̈_d.
    pub a_d: &'a [f64],
}

/// The controller of one run, built by [`UserDesign::build`]. Its continuous state, if
/// any, lives in the closed loop's ODE state (`x`, of length [`UserController::state_len`]).
pub trait UserController: Send {
    /// The commanded force τ_cmd (N·m or N, length `dof`) into `tau`, before filter and
    /// saturation.
    fn command(&mut self, model: &mut dyn NominalModel, input: &ControlInput, x: &[f64], tau: &mut [f64]);
    /// Length of the controller's continuous state (none by default).
    fn state_len(&self) -> usize {
        0
    }
    /// Its initial value for the first measurement.
    fn init_state(&mut self, _model: &mut dyn NominalModel, _input: &ControlInput, _x: &mut [f64]) {}
    /// Its derivative `dx` given the applied (filtered, saturated) force.
    fn state_rate(
        &mut self,
        _model: &mut dyn NominalModel,
        _input: &ControlInput,
        _x: &[f64],
        _applied: &[f64],
        _dx: &mut [f64],
    ) {
    }
}

/// A user's design: the typed `controllers.<name>` table of a study (serde, without its
/// `design` key; `#[serde(deny_unknown_fields)]` rejects typos), checked once per design
/// point, and the controller of each run. Its numeric keys are swept, tuned and searched
/// by dotted path (`controllers.<name>.<key>`) like every key of a study.
pub trait UserDesign: DeserializeOwned + Serialize + Debug + Send + Sync + 'static {
    /// Check the values for a plant of `dof` controlled coordinates; errors name their key
    /// under `key` (`controllers.<name>`). A failure at a design point makes that
    /// controller's runs there `infeasible`, as for a built-in design.
    fn validate(&self, _key: &str, _dof: usize) -> Result<(), ConfigError> {
        Ok(())
    }
    /// The controller of one run, designed on the nominal model.
    fn build(&self, nominal: &mut dyn NominalModel) -> Box<dyn UserController>;
}

/// A user's design as the run configuration holds it: its name and its typed values.
#[derive(Debug, Clone)]
pub struct UserConfig {
    design: String,
    values: Arc<dyn ErasedDesign>,
}

impl UserConfig {
    /// The registered design name.
    pub fn design(&self) -> &str {
        &self.design
    }
    /// [`UserDesign::validate`].
    pub fn validate(&self, key: &str, dof: usize) -> Result<(), ConfigError> {
        self.values.validate(key, dof)
    }
    /// The values as a TOML table (without `design`).
    pub fn to_value(&self) -> Result<toml::Value, String> {
        self.values.to_value()
    }
}

/// [`UserDesign`] without its type, to be held by [`UserConfig`].
trait ErasedDesign: Debug + Send + Sync {
    fn validate(&self, key: &str, dof: usize) -> Result<(), ConfigError>;
    fn build(&self, nominal: &mut dyn NominalModel) -> Box<dyn UserController>;
    fn to_value(&self) -> Result<toml::Value, String>;
}

impl<D: UserDesign> ErasedDesign for D {
    fn validate(&self, key: &str, dof: usize) -> Result<(), ConfigError> {
        UserDesign::validate(self, key, dof)
    }
    fn build(&self, nominal: &mut dyn NominalModel) -> Box<dyn UserController> {
        UserDesign::build(self, nominal)
    }
    fn to_value(&self) -> Result<toml::Value, String> {
        toml::Value::try_from(self).map_err(|e| e.to_string())
    }
}

/// Parses a design's table (without `design`) into its typed values.
type Factory = fn(toml::Value) -> Result<Arc<dyn ErasedDesign>, String>;

fn factory<D: UserDesign>(table: toml::Value) -> Result<Arc<dyn ErasedDesign>, String> {
    serde_path_to_error::deserialize::<_, D>(table).map(|d| Arc::new(d) as Arc<dyn ErasedDesign>).map_err(|e| {
        match e.path().to_string() {
            p if p == "." => e.into_inner().message().to_string(),
            p => format!("{p}: {}", e.into_inner().message()),
        }
    })
}

/// Design names a study's `controllers.<name>.design` may take beyond the built-in ones,
/// each with its [`UserDesign`] type:
/// `Registry::default().with_controller::<MyPd>("my_pd")`.
#[derive(Debug, Clone, Default)]
pub struct Registry {
    designs: BTreeMap<String, Factory>,
}

static INSTALLED: OnceLock<Registry> = OnceLock::new();

/// The registry of a process that installed none.
static EMPTY: Registry = Registry { designs: BTreeMap::new() };

impl Registry {
    /// Register `D` under the design name `design`.
    ///
    /// # Panics
    /// If `design` is a built-in design's name or already registered.
    pub fn with_controller<D: UserDesign>(mut self, design: &str) -> Self {
        assert!(
            !BUILT_IN_DESIGNS.contains(&design) && !self.designs.contains_key(design),
            "design {design:?} is already taken"
        );
        self.designs.insert(design.to_string(), factory::<D>);
        self
    }

    /// Make this the registry of the process (once; an error gives it back if one is
    /// installed already).
    pub fn install(self) -> Result<(), Registry> {
        INSTALLED.set(self)
    }

    /// The registry of the process: the installed one, else an empty one.
    pub fn installed() -> &'static Registry {
        INSTALLED.get().unwrap_or(&EMPTY)
    }

    /// Every design name a study may use: the built-in ones, then the registered ones.
    pub fn design_names(&self) -> Vec<&str> {
        BUILT_IN_DESIGNS.iter().copied().chain(self.designs.keys().map(String::as_str)).collect()
    }

    /// The typed values of a registered design's table (without `design`), or why not
    /// (`None`: no such design).
    pub fn parse(&self, design: &str, table: toml::Value) -> Option<Result<UserConfig, String>> {
        let f = self.designs.get(design)?;
        Some(f(table).map(|values| UserConfig { design: design.to_string(), values }))
    }
}

/// A [`Plant`] seen as a [`NominalModel`].
struct PlantView<'a, const N: usize, P: Plant<N>>(&'a mut P);

impl<const N: usize, P: Plant<N>> NominalModel for PlantView<'_, N, P> {
    fn dof(&self) -> usize {
        N
    }
    fn nq(&self) -> usize {
        self.0.nq()
    }
    fn mass_matrix(&mut self, q: &[f64], out: &mut [f64]) {
        let m = self.0.mass_matrix(q);
        for (i, row) in out.chunks_exact_mut(N).enumerate() {
            for (j, o) in row.iter_mut().enumerate() {
                *o = m[(i, j)];
            }
        }
    }
    fn inverse_dynamics(&mut self, q: &[f64], v: &[f64], a: &[f64], out: &mut [f64]) {
        let v = SVector::<f64, N>::from_column_slice(v);
        let a = SVector::<f64, N>::from_column_slice(a);
        out.copy_from_slice(self.0.inertial_force(q, &v, &a, &v).as_slice());
    }
    fn config_error(&self, q: &[f64], q_ref: &[f64], out: &mut [f64]) {
        out.copy_from_slice(self.0.config_error(q, q_ref).as_slice());
    }
}

/// A user's controller in the closed loop, with the nominal plant it was built on.
pub struct UserLoop<const N: usize, P: Plant<N>> {
    nominal: P,
    controller: Box<dyn UserController>,
}

impl<const N: usize, P: Plant<N>> UserLoop<N, P> {
    /// Build the controller of `cfg` on `nominal`.
    pub fn new(cfg: &UserConfig, mut nominal: P) -> Self {
        let controller = cfg.values.build(&mut PlantView::<N, P>(&mut nominal));
        UserLoop { nominal, controller }
    }
}

fn input<'a, const N: usize>(meas: &'a Measurement<N>, r: &'a RefPoint<N>) -> ControlInput<'a> {
    ControlInput { t: meas.t, q: meas.q, v: meas.v.as_slice(), q_d: &r.q, v_d: r.v.as_slice(), a_d: r.a.as_slice() }
}

impl<const N: usize, P: Plant<N>> Controller<N> for UserLoop<N, P> {
    fn state_len(&self) -> usize {
        self.controller.state_len()
    }
    fn init_state(&mut self, meas: &Measurement<N>, r: &RefPoint<N>, x: &mut [f64]) {
        self.controller.init_state(&mut PlantView::<N, P>(&mut self.nominal), &input(meas, r), x)
    }
    fn command(&mut self, meas: &Measurement<N>, r: &RefPoint<N>, x: &[f64]) -> SVector<f64, N> {
        let mut tau = SVector::<f64, N>::zeros();
        self.controller.command(&mut PlantView::<N, P>(&mut self.nominal), &input(meas, r), x, tau.as_mut_slice());
        tau
    }
    fn evaluate(
        &mut self,
        meas: &Measurement<N>,
        r: &RefPoint<N>,
        x: &[f64],
        held: Option<SVector<f64, N>>,
        actuate: impl Actuate<N>,
        dx: &mut [f64],
    ) -> Forces<N> {
        let commanded = held.unwrap_or_else(|| self.command(meas, r, x));
        let applied = actuate.applied(&commanded);
        let view = &mut PlantView::<N, P>(&mut self.nominal);
        self.controller.state_rate(view, &input(meas, r), x, applied.as_slice(), dx);
        Forces { commanded, applied }
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;
    use crate::control::design::ControllerConfig;
    use crate::sim::config::RunConfig;

    /// τ = −kp e − kd q̇ on every coordinate.
    #[derive(Debug, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct TestPd {
        kp: f64,
        kd: f64,
    }

    impl UserDesign for TestPd {
        fn validate(&self, key: &str, _dof: usize) -> Result<(), ConfigError> {
            if self.kp > 0.0 { Ok(()) } else { Err(ConfigError::new(format!("{key}.kp"), "must be > 0")) }
        }
        fn build(&self, nominal: &mut dyn NominalModel) -> Box<dyn UserController> {
            Box::new(TestPdLoop { kp: self.kp, kd: self.kd, e: vec![0.0; nominal.dof()] })
        }
    }

    struct TestPdLoop {
        kp: f64,
        kd: f64,
        e: Vec<f64>,
    }

    impl UserController for TestPdLoop {
        fn command(&mut self, model: &mut dyn NominalModel, input: &ControlInput, _x: &[f64], tau: &mut [f64]) {
            model.config_error(input.q, input.q_d, &mut self.e);
            for ((t, e), v) in tau.iter_mut().zip(&self.e).zip(input.v) {
                *t = -self.kp * e - self.kd * v;
            }
        }
    }

    /// `study` (a shipped study's text) with `[controllers]` replaced by one `test_pd` and
    /// a run of `duration_s`.
    fn with_test_pd(study: &str, kp: f64, duration_s: f64) -> Result<RunConfig, ConfigError> {
        let _ = Registry::default().with_controller::<TestPd>("test_pd").install();
        let mut doc: toml::Table = study.parse().unwrap();
        doc.remove("study");
        let pd: toml::Table = format!("design = \"test_pd\"\nkp = {kp:?}\nkd = 1.0").parse().unwrap();
        doc.insert("controllers".into(), toml::Table::from_iter([("pd".to_string(), pd.into())]).into());
        doc["scenario"].as_table_mut().unwrap().insert("duration_s".into(), duration_s.into());
        RunConfig::from_table(&doc)
    }

    #[test]
    fn a_registered_design_parses_checks_serialises_and_runs_on_each_plant_size() {
        let s1 = include_str!("../../studies/paper_2link_s1.toml");
        let cfg = with_test_pd(s1, 4.0, 0.2).unwrap();
        let ControllerConfig::User(u) = &cfg.controllers["pd"] else { panic!("a user's design") };
        assert_eq!(u.design(), "test_pd");
        // serialised back with its design name, as the built-in designs are
        let value = toml::Value::try_from(&cfg.controllers["pd"]).unwrap();
        assert_eq!(value["design"].as_str(), Some("test_pd"));
        assert_eq!(value["kp"].as_float(), Some(4.0));
        // its own check names its key
        assert_eq!(with_test_pd(s1, -1.0, 0.2).unwrap_err().key, "controllers.pd.kp");
        // N = 2, the free-flying robot (13) and the free-floating one (7 joints)
        for (study, duration_s) in [
            (s1, 0.2),
            (include_str!("../../studies/backstepping_space_robot.toml"), 0.5),
            (include_str!("../../studies/space_robot_free_floating.toml"), 0.5),
        ] {
            let cfg = with_test_pd(study, 4.0, duration_s).unwrap();
            let out = crate::sim::run::run(&cfg, "pd", 7, false).unwrap();
            assert!(matches!(out.ending, crate::sim::engine::Ending::Completed), "{:?}", out.ending);
            let rms = out.metrics.iter().find(|(n, _)| n.starts_with("rms_error_")).unwrap();
            assert!(rms.1.is_finite(), "{rms:?}");
        }
    }
}
