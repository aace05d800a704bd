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

pub mod fixed_arm;
pub mod multibody;
pub mod space_robot;
pub mod two_link;
pub mod urdf_plant;

use nalgebra::{SMatrix, SVector, Vector3};

use crate::lane::{LaneMask, Real};

/// An N-DOF Euler–Lagrange plant with preallocated workspaces (`&mut self`), in the
/// closed loop's number type `T` (f64, or one plant per lane: [`crate::lane`]).
pub trait Plant<const N: usize, T: Real = f64>: Send {
    /// Length of the configuration vector.
    fn nq(&self) -> usize;
    /// Column-friendly names of the N generalised coordinates (e.g. `q_1`, `base_x`).
    fn coordinate_names(&self) -> Vec<String>;
    /// The configuration at rest used as the default initial state.
    fn neutral_config(&self, q: &mut [T]);
    /// Mass matrix H(q).
    fn mass_matrix(&mut self, q: &[T]) -> SMatrix<T, N, N>;
    /// Coriolis matrix C(q, v) with C v = h and Ḣ − 2C skew-symmetric.
    fn coriolis_matrix(&mut self, q: &[T], v: &SVector<T, N>) -> SMatrix<T, N, N>;
    /// H(q) and C(q, v) together; plants that share work between them override this.
    fn mass_and_coriolis(&mut self, q: &[T], v: &SVector<T, N>) -> (SMatrix<T, N, N>, SMatrix<T, N, N>) {
        (self.mass_matrix(q), self.coriolis_matrix(q, v))
    }
    /// H(q) a + C(q, v) w (N·m / N), C of [`Plant::coriolis_matrix`]: the inverse dynamics
    /// for w = v, C(q, v) w alone for a = 0; plants with a recursive pass override it.
    fn inertial_force(&mut self, q: &[T], v: &SVector<T, N>, a: &SVector<T, N>, w: &SVector<T, N>) -> SVector<T, N> {
        let (h, c) = self.mass_and_coriolis(q, v);
        h * a + c * w
    }
    /// Forward dynamics v̇ = H⁻¹(τ − C v), and the lanes whose mass matrix is not
    /// positive definite (e.g. the printed 2-link coupling); their v̇ is NaN.
    fn acceleration(&mut self, q: &[T], v: &SVector<T, N>, tau: &SVector<T, N>) -> (SVector<T, N>, LaneMask);
    /// dq/dt for generalised velocity `v` (identity for joint coordinates).
    fn config_rate(&self, q: &[T], v: &SVector<T, N>, dq: &mut [T]);
    /// Project `q` back onto the configuration manifold after a step.
    fn normalize(&self, _q: &mut [T]) {}
    /// Tangent-space error q ⊖ q_ref (joint differences; base position and rotation vector).
    fn config_error(&self, q: &[T], q_ref: &[T]) -> SVector<T, N>;
    /// q ⊕ δ, the inverse of [`Plant::config_error`].
    fn retract(&self, q: &[T], delta: &SVector<T, N>, out: &mut [T]);
    /// Generalised force J_eeᵀ [F; 0] of a world-frame force F (N) on the end effector,
    /// or `None` when the plant has no end effector.
    fn end_effector_force(&mut self, _q: &[T], _force_n: &Vector3<T>) -> Option<SVector<T, N>> {
        None
    }
    /// Names of extra time-history outputs (end-effector position, base pose …).
    fn output_names(&self) -> Vec<String> {
        Vec::new()
    }
    /// Values of the extra outputs, in [`Plant::output_names`] order.
    fn outputs(&mut self, _q: &[T], _v: &SVector<T, N>, _out: &mut [T]) {}
    /// Total momentum [linear (N·s); angular about the system COM (N·m·s)] where it is
    /// conserved (free-floating), else `None`.
    fn momentum(&mut self, _q: &[T], _v: &SVector<T, N>) -> Option<[T; 6]> {
        None
    }
    /// Kinetic energy ½ vᵀ H v (J).
    fn kinetic_energy(&mut self, q: &[T], v: &SVector<T, N>) -> T {
        T::splat(0.5) * v.dot(&(self.mass_matrix(q) * v))
    }
}

/// A scalar plant's acceleration from a solve that may fail (`None`: the mass matrix is
/// not positive definite), as [`Plant::acceleration`] returns it.
pub fn acceleration_or_fault<const N: usize>(a: Option<SVector<f64, N>>) -> (SVector<f64, N>, LaneMask) {
    match a {
        Some(a) => (a, LaneMask::NONE),
        None => (SVector::repeat(f64::NAN), LaneMask::ALL),
    }
}
