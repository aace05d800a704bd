//! Controllers: one file per design, all behind the [`Controller`] trait.
//!
//! A controller's gains are immutable (serde, boundable for tuning); its continuous
//! state (observer, differentiator, integrals) lives in a slice of the closed loop's
//! augmented ODE state, so that one integrator advances plant and controller together
//! and the controller is evaluated at every stage (a continuous-time controller).

pub mod backstepping;
pub mod care;
pub mod design;
pub mod differentiator;
pub mod hinf;
pub mod observer;

use nalgebra::SVector;

/// What the controller sees at one evaluation: measured configuration and velocity.
#[derive(Debug, Clone, Copy)]
pub struct Measurement<'a, const N: usize> {
    /// Time (s).
    pub t: f64,
    /// Measured configuration q_m (length `nq`).
    pub q: &'a [f64],
    /// Measured generalised velocity q̇_m.
    pub v: SVector<f64, N>,
    /// Which evaluation of the closed loop this is: calls with the same nonzero value see
    /// the same measurement, reference and controller state, so a controller may reuse
    /// what it computed for it; 0 means "unknown", never reused.
    pub evaluation: u64,
}

/// The reference at one time: configuration q_d, velocity q̇_d, acceleration q̈_d.
#[derive(Debug, Clone)]
pub struct RefPoint<const N: usize> {
    /// Desired configuration (length `nq`).
    pub q: Vec<f64>,
    /// Desired generalised velocity.
    pub v: SVector<f64, N>,
    /// Desired generalised acceleration.
    pub a: SVector<f64, N>,
}

impl<const N: usize> RefPoint<N> {
    /// A resting reference at configuration `q`.
    pub fn at_rest(q: Vec<f64>) -> Self {
        RefPoint { q, v: SVector::zeros(), a: SVector::zeros() }
    }
}

/// A closed-loop control design on an N-DOF plant.
///
/// Per evaluation the closed loop calls [`Controller::command`], saturates and filters
/// the result into the applied force, then calls [`Controller::state_rate`] with it
/// (observers see the applied, not the commanded, force). Both calls carry the same
/// [`Measurement::evaluation`]; under a zero-order hold `command` is skipped between
/// updates.
pub trait Controller<const N: usize>: Send {
    /// Length of the controller's continuous state.
    fn state_len(&self) -> usize;
    /// Initial controller state for the first measurement.
    fn init_state(&mut self, meas: &Measurement<N>, r: &RefPoint<N>, x: &mut [f64]);
    /// Commanded generalised force τ_cmd (N·m or N) before saturation.
    fn command(&mut self, meas: &Measurement<N>, r: &RefPoint<N>, x: &[f64]) -> SVector<f64, N>;
    /// Time derivative of the controller state, given the applied force.
    fn state_rate(
        &mut self,
        meas: &Measurement<N>,
        r: &RefPoint<N>,
        x: &[f64],
        tau_applied: &SVector<f64, N>,
        dx: &mut [f64],
    );
    /// The observer's estimate φ̂ of the unmatched disturbance, if the design has one.
    fn disturbance_estimate(&self, _x: &[f64]) -> Option<SVector<f64, N>> {
        None
    }
}
