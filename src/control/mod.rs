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
pub mod joint_space;
pub mod lmi;
pub mod observer;
pub mod registry;

use nalgebra::SVector;

use crate::lane::Real;

/// What the controller sees at one evaluation: measured configuration and velocity.
#[derive(Debug, Clone, Copy)]
pub struct Measurement<'a, const N: usize, T: Real = f64> {
    /// Time (s).
    pub t: f64,
    /// Measured configuration q_m (length `nq`).
    pub q: &'a [T],
    /// Measured generalised velocity q̇_m.
    pub v: SVector<T, N>,
}

/// The forces of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Forces<const N: usize, T: Real = f64> {
    /// Commanded force τ_cmd (N·m or N) before filter and saturation.
    pub commanded: SVector<T, N>,
    /// Applied force, what the actuator made of the command.
    pub applied: SVector<T, N>,
}

/// The reference at one time: configuration q_d, velocity q̇_d, acceleration q̈_d.
#[derive(Debug, Clone)]
pub struct RefPoint<const N: usize, T: Real = f64> {
    /// Desired configuration (length `nq`).
    pub q: Vec<T>,
    /// Desired generalised velocity.
    pub v: SVector<T, N>,
    /// Desired generalised acceleration.
    pub a: SVector<T, N>,
}

impl<const N: usize, T: Real> RefPoint<N, T> {
    /// A resting reference at configuration `q`.
    pub fn at_rest(q: Vec<T>) -> Self {
        RefPoint { q, v: SVector::zeros(), a: SVector::zeros() }
    }
}

/// What turns a commanded force into the applied one: the closed loop's actuator, for
/// one evaluation. Closures `FnOnce(&τ) -> τ` are actuators.
pub trait Actuate<const N: usize, T: Real = f64> {
    /// The applied force for the command `tau_cmd` (N·m or N).
    fn applied(self, tau_cmd: &SVector<T, N>) -> SVector<T, N>;
}

impl<const N: usize, T: Real, F: FnOnce(&SVector<T, N>) -> SVector<T, N>> Actuate<N, T> for F {
    #[inline(always)]
    fn applied(self, tau_cmd: &SVector<T, N>) -> SVector<T, N> {
        self(tau_cmd)
    }
}

/// A closed-loop control design on an N-DOF plant, in the closed loop's number type `T`.
///
/// Per evaluation the closed loop calls [`Controller::evaluate`] once: the controller
/// computes its command (or takes the held one, under a zero-order hold), hands it to the
/// actuator (filter and saturation) and computes its state derivative with the applied
/// force (observers see the applied, not the commanded, force). One call lets it reuse
/// what the command computed (M0⁻¹, observer outputs) for the state derivative.
pub trait Controller<const N: usize, T: Real = f64>: Send {
    /// Length of the controller's continuous state.
    fn state_len(&self) -> usize;
    /// Initial controller state for the first measurement.
    fn init_state(&mut self, meas: &Measurement<N, T>, r: &RefPoint<N, T>, x: &mut [T]);
    /// Commanded generalised force τ_cmd (N·m or N) before saturation.
    fn command(&mut self, meas: &Measurement<N, T>, r: &RefPoint<N, T>, x: &[T]) -> SVector<T, N>;
    /// One evaluation: the command (`held` instead, if given), the applied force
    /// `actuate` makes of it, and the state derivative `dx` given the applied force.
    /// The default is for a controller without state.
    #[inline(always)]
    fn evaluate(
        &mut self,
        meas: &Measurement<N, T>,
        r: &RefPoint<N, T>,
        x: &[T],
        held: Option<SVector<T, N>>,
        actuate: impl Actuate<N, T>,
        _dx: &mut [T],
    ) -> Forces<N, T> {
        let commanded = held.unwrap_or_else(|| self.command(meas, r, x));
        Forces { commanded, applied: actuate.applied(&commanded) }
    }
    /// The observer's estimate φ̂ of the unmatched disturbance, if the design has one.
    fn disturbance_estimate(&self, _x: &[T]) -> Option<SVector<T, N>> {
        None
    }
}
