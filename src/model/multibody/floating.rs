//! Floating-base quantities and configuration-space operations.
//!
//! * Generalized inertia of a free-floating arm (Umetani & Yoshida 1989;
//!   Xu & Kanade, *Space Robotics*): with zero total momentum the base motion is
//!   `v_b = −H_bb⁻¹ H_bm q̇_m`, so the arm obeys `H* q̈_m + … = τ_m` with
//!   `H* = H_mm − H_bmᵀ H_bb⁻¹ H_bm` and a frame moves with `J* q̇_m`,
//!   `J* = J_m − J_b H_bb⁻¹ H_bm`.
//! * Configuration `q = [p | quaternion (i, j, k, w) | joints]`, velocity
//!   `v = [ṗ (world) | ω (world) | joint rates]`: `config_rate` gives
//!   `q̇` (`ṗ = v_lin`, `dQ/dt = ½ [ω; 0] ⊗ Q`), `integrate_config` the
//!   exponential map (`p + v dt`, `Q ← exp(ω dt/2) ⊗ Q`), `config_difference`
//!   the tangent difference (`p − p_ref`, `log(R_refᵀ R)`, joint differences).
//!   For a fixed root, q = joints and these are plain vector operations.

use nalgebra::{DMatrix, DVector, Matrix6, Quaternion, UnitQuaternion, Vector3};

use super::algorithms::{MultibodyData, crba, frame_jacobian};
use super::tree::{FrameId, MultibodyModel};

/// `data.hbb_inv_hbm = H_bb⁻¹ H_bm` from `data.mass_matrix` (floating only).
fn solve_base_block(model: &MultibodyModel, data: &mut MultibodyData) {
    let n = model.n_joints();
    let hbb: Matrix6<f64> = data.mass_matrix.fixed_view::<6, 6>(0, 0).into_owned();
    let ch = hbb.cholesky().expect("base inertia block H_bb is positive definite for a positive base mass");
    for j in 0..n {
        let col = data.mass_matrix.fixed_view::<6, 1>(0, 6 + j).into_owned();
        let x = ch.solve(&col);
        data.hbb_inv_hbm.fixed_view_mut::<6, 1>(0, j).copy_from(&x);
    }
}

/// Generalized inertia `H*` (n_joints × n_joints) into `data.generalized_inertia`.
/// For a fixed root it is `M`.
pub fn generalized_inertia<'a>(model: &MultibodyModel, data: &'a mut MultibodyData, q: &[f64]) -> &'a DMatrix<f64> {
    crba(model, data, q);
    let n = model.n_joints();
    let off = model.joint_offset();
    data.generalized_inertia.copy_from(&data.mass_matrix.view((off, off), (n, n)));
    if model.is_floating() {
        solve_base_block(model, data);
        let hbm = data.mass_matrix.view((0, 6), (6, n));
        data.generalized_inertia.gemm_tr(-1.0, &hbm, &data.hbb_inv_hbm, 1.0);
    }
    &data.generalized_inertia
}

/// Generalized Jacobian `J*` (6 × n_joints, world-aligned `[linear; angular]`)
/// of `frame` into `data.generalized_jacobian`. For a fixed root it is the
/// frame Jacobian.
pub fn generalized_jacobian<'a>(
    model: &MultibodyModel,
    data: &'a mut MultibodyData,
    q: &[f64],
    frame: FrameId,
) -> &'a DMatrix<f64> {
    let mut jac = std::mem::take(&mut data.jac);
    frame_jacobian(model, data, q, frame, &mut jac);
    let n = model.n_joints();
    let off = model.joint_offset();
    data.generalized_jacobian.copy_from(&jac.view((0, off), (6, n)));
    if model.is_floating() {
        crba(model, data, q);
        solve_base_block(model, data);
        let jb = jac.view((0, 0), (6, 6));
        data.generalized_jacobian.gemm(-1.0, &jb, &data.hbb_inv_hbm, 1.0);
    }
    data.jac = jac;
    &data.generalized_jacobian
}

/// Configuration rate `q̇` (nq) for velocity `v` (nv) into `qdot_out`.
pub fn config_rate(model: &MultibodyModel, q: &[f64], v: &[f64], qdot_out: &mut [f64]) {
    assert_eq!(q.len(), model.nq());
    assert_eq!(v.len(), model.nv());
    assert_eq!(qdot_out.len(), model.nq());
    if model.is_floating() {
        qdot_out[..3].copy_from_slice(&v[..3]);
        let quat = Quaternion::new(q[6], q[3], q[4], q[5]);
        let w = Quaternion::new(0.0, v[3], v[4], v[5]);
        let d = (w * quat) * 0.5;
        qdot_out[3] = d.i;
        qdot_out[4] = d.j;
        qdot_out[5] = d.k;
        qdot_out[6] = d.w;
        qdot_out[7..].copy_from_slice(&v[6..]);
    } else {
        qdot_out.copy_from_slice(v);
    }
}

/// Renormalises the base quaternion of `q` in place (no-op for a fixed root).
pub fn normalize_config(model: &MultibodyModel, q: &mut [f64]) {
    if model.is_floating() {
        let n = (q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6]).sqrt();
        for x in &mut q[3..7] {
            *x /= n;
        }
    }
}

/// `q_out = q ⊕ v dt`: position `p + ṗ dt`, attitude `exp(ω dt) R` (world-frame ω),
/// joints `q + q̇ dt`.
pub fn integrate_config(model: &MultibodyModel, q: &[f64], v: &[f64], dt: f64, q_out: &mut [f64]) {
    assert_eq!(q.len(), model.nq());
    assert_eq!(v.len(), model.nv());
    assert_eq!(q_out.len(), model.nq());
    if model.is_floating() {
        for k in 0..3 {
            q_out[k] = q[k] + v[k] * dt;
        }
        let quat = UnitQuaternion::from_quaternion(Quaternion::new(q[6], q[3], q[4], q[5]));
        let dq = UnitQuaternion::from_scaled_axis(Vector3::new(v[3], v[4], v[5]) * dt);
        let out = (dq * quat).into_inner();
        q_out[3] = out.i;
        q_out[4] = out.j;
        q_out[5] = out.k;
        q_out[6] = out.w;
        for k in 6..model.nv() {
            q_out[k + 1] = q[k + 1] + v[k] * dt;
        }
    } else {
        for k in 0..q.len() {
            q_out[k] = q[k] + v[k] * dt;
        }
    }
}

/// Tangent difference (nv) into `out`: `p − p_ref`, `log(R_refᵀ R)`, joint differences.
pub fn config_difference_into(model: &MultibodyModel, q: &[f64], q_ref: &[f64], out: &mut [f64]) {
    assert_eq!(q.len(), model.nq());
    assert_eq!(q_ref.len(), model.nq());
    assert_eq!(out.len(), model.nv());
    if model.is_floating() {
        for k in 0..3 {
            out[k] = q[k] - q_ref[k];
        }
        let r = UnitQuaternion::from_quaternion(Quaternion::new(q[6], q[3], q[4], q[5]));
        let rr = UnitQuaternion::from_quaternion(Quaternion::new(q_ref[6], q_ref[3], q_ref[4], q_ref[5]));
        let d = (rr.inverse() * r).scaled_axis();
        out[3..6].copy_from_slice(d.as_slice());
        for k in 6..model.nv() {
            out[k] = q[k + 1] - q_ref[k + 1];
        }
    } else {
        for k in 0..q.len() {
            out[k] = q[k] - q_ref[k];
        }
    }
}

/// Allocating form of [`config_difference_into`].
pub fn config_difference(model: &MultibodyModel, q: &[f64], q_ref: &[f64]) -> DVector<f64> {
    let mut out = DVector::zeros(model.nv());
    config_difference_into(model, q, q_ref, out.as_mut_slice());
    out
}
