//! An N-joint arm on a fixed base (any URDF tree with its root link welded to the
//! world) as a [`Plant<N>`] over the multibody engine ([`crate::model::multibody`]):
//! H(q) q̈ + C(q, q̇) q̇ = τ (paper eq. 4 without the base rows; no gravity: space).
//!
//! Configuration q = the N joint positions (rad or m), velocity their rates; the tangent
//! error is the plain difference. The end effector is a named frame of the model; its
//! world position and velocity are the extra outputs `ee_*`.

use nalgebra::{DMatrix, Matrix3, SMatrix, SVector, Vector3};

use crate::lane::LaneMask;
use crate::model::multibody::{self as mb, FrameId, MultibodyData, MultibodyModel};
use crate::model::{Plant, acceleration_or_fault};

/// A fixed-base arm of N joints with its preallocated multibody workspace.
#[derive(Debug, Clone)]
pub struct FixedArm<const N: usize> {
    model: MultibodyModel,
    data: MultibodyData,
    ee: FrameId,
    jac: DMatrix<f64>,
    neutral: [f64; N],
}

impl<const N: usize> FixedArm<N> {
    /// A plant over `model` (fixed root, N joints) with end effector `ee` and neutral
    /// configuration `neutral` (rad or m).
    pub fn new(model: MultibodyModel, ee: FrameId, neutral: [f64; N]) -> Self {
        assert!(!model.is_floating() && model.nv() == N, "fixed arm needs a fixed root and nv = N");
        let data = MultibodyData::new(&model);
        FixedArm { model, data, ee, jac: DMatrix::zeros(6, N), neutral }
    }

    /// The multibody model.
    pub fn model(&self) -> &MultibodyModel {
        &self.model
    }

    /// End-effector position (m) and rotation, world.
    pub fn ee_pose(&mut self, q: &[f64]) -> (Vector3<f64>, Matrix3<f64>) {
        mb::forward_kinematics(&self.model, &mut self.data, q);
        let x = mb::frame_se3(&self.model, &self.data, self.ee);
        (x.trans, x.rot)
    }

    /// End-effector Jacobian (6 × N, world-aligned [linear; angular]).
    pub fn ee_jacobian(&mut self, q: &[f64]) -> SMatrix<f64, 6, N> {
        mb::frame_jacobian(&self.model, &mut self.data, q, self.ee, &mut self.jac);
        SMatrix::<f64, 6, N>::from_fn(|i, j| self.jac[(i, j)])
    }
}

impl<const N: usize> Plant<N> for FixedArm<N> {
    fn nq(&self) -> usize {
        N
    }

    fn coordinate_names(&self) -> Vec<String> {
        (1..=N).map(|i| format!("q_{i}")).collect()
    }

    fn neutral_config(&self, q: &mut [f64]) {
        q.copy_from_slice(&self.neutral);
    }

    fn mass_matrix(&mut self, q: &[f64]) -> SMatrix<f64, N, N> {
        let m = mb::crba(&self.model, &mut self.data, q);
        SMatrix::<f64, N, N>::from_fn(|i, j| m[(i, j)])
    }

    fn coriolis_matrix(&mut self, q: &[f64], v: &SVector<f64, N>) -> SMatrix<f64, N, N> {
        let c = mb::coriolis_matrix(&self.model, &mut self.data, q, v.as_slice());
        SMatrix::<f64, N, N>::from_fn(|i, j| c[(i, j)])
    }

    fn acceleration(&mut self, q: &[f64], v: &SVector<f64, N>, tau: &SVector<f64, N>) -> (SVector<f64, N>, LaneMask) {
        let a = mb::aba(&self.model, &mut self.data, q, v.as_slice(), tau.as_slice());
        let out = SVector::<f64, N>::from_fn(|i, _| a[i]);
        acceleration_or_fault(out.iter().all(|x| x.is_finite()).then_some(out))
    }

    fn config_rate(&self, _q: &[f64], v: &SVector<f64, N>, dq: &mut [f64]) {
        dq.copy_from_slice(v.as_slice());
    }

    fn config_error(&self, q: &[f64], q_ref: &[f64]) -> SVector<f64, N> {
        SVector::<f64, N>::from_fn(|i, _| q[i] - q_ref[i])
    }

    fn retract(&self, q: &[f64], delta: &SVector<f64, N>, out: &mut [f64]) {
        for i in 0..N {
            out[i] = q[i] + delta[i];
        }
    }

    fn end_effector_force(&mut self, q: &[f64], force_n: &Vector3<f64>) -> Option<SVector<f64, N>> {
        let j = self.ee_jacobian(q);
        Some(j.fixed_rows::<3>(0).transpose() * force_n)
    }

    fn output_names(&self) -> Vec<String> {
        ["ee_x_m", "ee_y_m", "ee_z_m", "ee_vx_m_s", "ee_vy_m_s", "ee_vz_m_s"].iter().map(|s| s.to_string()).collect()
    }

    fn outputs(&mut self, q: &[f64], v: &SVector<f64, N>, out: &mut [f64]) {
        let j = self.ee_jacobian(q);
        let x = mb::frame_se3(&self.model, &self.data, self.ee).trans;
        let xd = j.fixed_rows::<3>(0) * v;
        out[..3].copy_from_slice(x.as_slice());
        out[3..6].copy_from_slice(xd.as_slice());
    }

    fn kinetic_energy(&mut self, q: &[f64], v: &SVector<f64, N>) -> f64 {
        mb::kinetic_energy(&self.model, &mut self.data, q, v.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::multibody::RootJoint;

    fn panda() -> FixedArm<7> {
        let xml = include_str!("../../models/panda_arm.urdf");
        let model = MultibodyModel::from_urdf_str(xml, RootJoint::Fixed).unwrap();
        let ee = model.frame_id("panda_hand_tcp").unwrap();
        FixedArm::new(model, ee, [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    }

    /// C v = h (ABA of τ = C v is zero), Ḣ − 2C skew-symmetric (Ḣ by central differences),
    /// the end-effector force equals the virtual work of F along the Jacobian (finite differences of
    /// the end-effector position).
    #[test]
    fn coriolis_and_end_effector_force_are_consistent() {
        let mut arm = panda();
        let q: Vec<f64> = (0..7).map(|i| 0.3 * (i as f64 * 0.7).sin() - 0.5).collect();
        let v = SVector::<f64, 7>::from_fn(|i, _| 0.2 * ((i as f64) * 1.3).cos());
        let h = arm.mass_matrix(&q);
        assert!(h.cholesky().is_some() && (h - h.transpose()).norm() < 1e-12 * h.norm());
        let c = arm.coriolis_matrix(&q, &v);
        assert!(arm.acceleration(&q, &v, &(c * v)).0.norm() < 1e-9);
        let dt = 1e-6;
        let qp: Vec<f64> = q.iter().zip(v.iter()).map(|(a, b)| a + dt * b).collect();
        let qm: Vec<f64> = q.iter().zip(v.iter()).map(|(a, b)| a - dt * b).collect();
        let hdot = (arm.mass_matrix(&qp) - arm.mass_matrix(&qm)) / (2.0 * dt);
        let n = hdot - c * 2.0;
        assert!((n + n.transpose()).norm() < 1e-6 * hdot.norm().max(1.0));
        let f = Vector3::new(3.0, -1.0, 2.0);
        let g = arm.end_effector_force(&q, &f).unwrap();
        let (xp, xm) = (arm.ee_pose(&qp).0, arm.ee_pose(&qm).0);
        let work_rate = f.dot(&((xp - xm) / (2.0 * dt)));
        assert!((g.dot(&v) - work_rate).abs() < 1e-7, "{} vs {work_rate}", g.dot(&v));
    }
}
