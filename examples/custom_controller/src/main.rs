//! The `detumble` command line with one more design, `pd_compensated`: a PD with the
//! nominal model's inertia and Coriolis compensation, a controller detumble does not ship
//! (docs/custom-controller.md).
//!
//! τ = M0(q) q̈_d + C0(q, q̇) q̇ − kp e − kd ė, e = q ⊖ q_d (rad), ė = q̇ − q̇_d (rad/s): the
//! feed-forward of the reference through the nominal model and a PD on the error (the
//! 2-link arm and the space robot have no gravity, so g0 = 0).

use std::process::ExitCode;

use detumble::Registry;
use detumble::config_error::ConfigError;
use detumble::control::registry::{ControlInput, NominalModel, UserController, UserDesign};
use serde::{Deserialize, Serialize};

/// The `controllers.<name>` table of a `design = "pd_compensated"` controller.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PdCompensated {
    /// Proportional gain (N·m/rad), > 0.
    kp: f64,
    /// Derivative gain (N·m·s/rad), > 0.
    kd: f64,
}

impl UserDesign for PdCompensated {
    fn validate(&self, key: &str, _dof: usize) -> Result<(), ConfigError> {
        for (name, value) in [("kp", self.kp), ("kd", self.kd)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ConfigError::new(format!("{key}.{name}"), format!("must be finite and > 0, not {value}")));
            }
        }
        Ok(())
    }

    fn build(&self, nominal: &mut dyn NominalModel) -> Box<dyn UserController> {
        let n = nominal.dof();
        Box::new(Pd { kp: self.kp, kd: self.kd, e: vec![0.0; n], feed_forward: vec![0.0; n] })
    }
}

/// The controller of one run, with its work space.
struct Pd {
    kp: f64,
    kd: f64,
    e: Vec<f64>,
    feed_forward: Vec<f64>,
}

impl UserController for Pd {
    fn command(&mut self, model: &mut dyn NominalModel, input: &ControlInput, _x: &[f64], tau: &mut [f64]) {
        model.config_error(input.q, input.q_d, &mut self.e);
        model.inverse_dynamics(input.q, input.v, input.a_d, &mut self.feed_forward);
        for (i, t) in tau.iter_mut().enumerate() {
            let e_dot = input.v[i] - input.v_d[i];
            *t = self.feed_forward[i] - self.kp * self.e[i] - self.kd * e_dot;
        }
    }
}

fn main() -> ExitCode {
    detumble::cli::main_with(Registry::default().with_controller::<PdCompensated>("pd_compensated"))
}
