//! Plants: Euler–Lagrange models H(q) v̇ + C(q, v) v = τ (paper eq. 4–6, 62–66).
//!
//! A plant is used twice in a closed loop: once with its true parameters (what the
//! simulator integrates) and once with nominal parameters, owned by the controller
//! (what the design believes). Model mismatch is therefore explicit: the controller
//! never sees the true plant.
//!
//! Configuration `q` is a slice of length [`Plant::nq`] (joint angles, or, for a
//! floating base, position, unit quaternion and joints); generalised velocity `v`
//! and forces are `SVector<f64, N>`.

pub mod multibody;
pub mod space_robot;
pub mod two_link;

use nalgebra::{SMatrix, SVector, Vector3};

/// Why a plant cannot produce an acceleration (a run outcome, not a user error).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantFault {
    /// The mass matrix lost positive definiteness (e.g. the printed 2-link coupling).
    #[error("mass matrix not positive definite")]
    MassMatrixIndefinite,
}

/// An N-DOF Euler–Lagrange plant with preallocated workspaces (`&mut self`).
pub trait Plant<const N: usize>: Send {
    /// Length of the configuration vector.
    fn nq(&self) -> usize;
    /// Column-friendly names of the N generalised coordinates (e.g. `q_1`, `base_x`).
    fn coordinate_names(&self) -> Vec<String>;
    /// The configuration at rest used as the default initial state.
    fn neutral_config(&self, q: &mut [f64]);
    /// Mass matrix H(q).
    fn mass_matrix(&mut self, q: &[f64]) -> SMatrix<f64, N, N>;
    /// Coriolis matrix C(q, v) with C v = h and Ḣ − 2C skew-symmetric.
    fn coriolis_matrix(&mut self, q: &[f64], v: &SVector<f64, N>) -> SMatrix<f64, N, N>;
    /// H(q) and C(q, v) together; plants that share work between them override this.
    fn mass_and_coriolis(&mut self, q: &[f64], v: &SVector<f64, N>) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
        (self.mass_matrix(q), self.coriolis_matrix(q, v))
    }
    /// Forward dynamics v̇ = H⁻¹(τ − C v).
    fn acceleration(
        &mut self,
        q: &[f64],
        v: &SVector<f64, N>,
        tau: &SVector<f64, N>,
    ) -> Result<SVector<f64, N>, PlantFault>;
    /// dq/dt for generalised velocity `v` (identity for joint coordinates).
    fn config_rate(&self, q: &[f64], v: &SVector<f64, N>, dq: &mut [f64]);
    /// Project `q` back onto the configuration manifold after a step.
    fn normalize(&self, _q: &mut [f64]) {}
    /// Tangent-space error q ⊖ q_ref (joint differences; base position and rotation vector).
    fn config_error(&self, q: &[f64], q_ref: &[f64]) -> SVector<f64, N>;
    /// q ⊕ δ, the inverse of [`Plant::config_error`].
    fn retract(&self, q: &[f64], delta: &SVector<f64, N>, out: &mut [f64]);
    /// Generalised force J_eeᵀ [F; 0] of a world-frame force F (N) on the end effector,
    /// or `None` when the plant has no end effector.
    fn end_effector_force(&mut self, _q: &[f64], _force_n: &Vector3<f64>) -> Option<SVector<f64, N>> {
        None
    }
    /// Names of extra time-history outputs (end-effector position, base pose …).
    fn output_names(&self) -> Vec<String> {
        Vec::new()
    }
    /// Values of the extra outputs, in [`Plant::output_names`] order.
    fn outputs(&mut self, _q: &[f64], _v: &SVector<f64, N>, _out: &mut [f64]) {}
    /// Total momentum [linear (N·s); angular about the system COM (N·m·s)] where it is
    /// conserved (free-floating), else `None`.
    fn momentum(&mut self, _q: &[f64], _v: &SVector<f64, N>) -> Option<[f64; 6]> {
        None
    }
    /// Kinetic energy ½ vᵀ H v (J).
    fn kinetic_energy(&mut self, q: &[f64], v: &SVector<f64, N>) -> f64 {
        0.5 * v.dot(&(self.mass_matrix(q) * v))
    }
}
