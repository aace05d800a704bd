//! The 13-DOF space robot (paper Table 1, §3.1) as a [`Plant<13>`] over the multibody
//! engine ([`crate::model::multibody`]).
//!
//! Configuration q = [p (3, m, world) | base quaternion (i, j, k, w) | 7 joints (rad)],
//! velocity v = [base linear velocity (world) | base angular velocity (world) | joint
//! rates]; generalized forces are their power duals. Tangent error
//! q ⊖ q_ref = [p − p_ref; log(R R_refᵀ); joint differences], [`Plant::retract`] its
//! inverse. Modes: `free-flying` (the paper: all 13 coordinates actuated, base wrench
//! from thrusters and wheels) and `free-floating` (base unactuated, the controller acts
//! on the joints only; total momentum conserved, reported by [`Plant::momentum`]).
//! The true plant is the nominal one with masses and inertias scaled by the
//! uncertainty factors.

// `!(x < bound)` on purpose throughout: a NaN must fail the check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::PathBuf;

use nalgebra::{DMatrix, Matrix3, Quaternion, SMatrix, SVector, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::config_error::{ConfigError, check};
use crate::lane::LaneMask;
use crate::model::multibody::{self as mb, FrameId, MultibodyData, MultibodyModel, RootJoint};
use crate::model::{Plant, acceleration_or_fault};

/// Number of generalized coordinates (6 base + 7 joints).
pub const NV: usize = 13;
/// Length of the configuration vector.
pub const NQ: usize = 14;

/// The paper's joint configuration q0 with the end effector at r_A and identity
/// orientation (rad): the neutral joints, and the planner's default start.
pub const PAPER_Q0_RAD: [f64; 7] = [1.9739, -1.3833, 2.0170, -1.1265, 2.2512, 1.3833, 1.1677];

/// Which base coordinates are actuated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SpaceRobotMode {
    /// All 13 coordinates actuated (the paper).
    #[default]
    FreeFlying,
    /// Base unactuated, zero initial momentum; control through H* and J*.
    FreeFloating,
}

fn one() -> f64 {
    1.0
}

/// Parameters of the space-robot plant (the outer enum tag consumes `kind`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpaceRobotParams {
    /// `"free-flying"` | `"free-floating"`. Default `"free-flying"`.
    #[serde(default)]
    pub mode: SpaceRobotMode,
    /// Factor on every arm-link mass (true = nominal × factor). Default 1.
    #[serde(default = "one")]
    pub mass_factor: f64,
    /// Factor on every arm-link rotational inertia about its centre of mass. Default 1.
    #[serde(default = "one")]
    pub inertia_factor: f64,
    /// Factor on the base mass. Default 1.
    #[serde(default = "one")]
    pub base_mass_factor: f64,
    /// Factor on the base rotational inertia. Default 1.
    #[serde(default = "one")]
    pub base_inertia_factor: f64,
    /// URDF file of the robot (floating root, end-effector frame `ee`); default: the
    /// Table 1 robot built from its DH table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub urdf: Option<PathBuf>,
}

impl Default for SpaceRobotParams {
    fn default() -> Self {
        SpaceRobotParams {
            mode: SpaceRobotMode::FreeFlying,
            mass_factor: 1.0,
            inertia_factor: 1.0,
            base_mass_factor: 1.0,
            base_inertia_factor: 1.0,
            urdf: None,
        }
    }
}

impl SpaceRobotParams {
    /// Check the factors and the URDF; `prefix` is the dotted key of this table.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let key = |f: &str| format!("{prefix}.{f}");
        check::positive(&key("mass_factor"), self.mass_factor)?;
        check::positive(&key("inertia_factor"), self.inertia_factor)?;
        check::positive(&key("base_mass_factor"), self.base_mass_factor)?;
        check::positive(&key("base_inertia_factor"), self.base_inertia_factor)?;
        self.nominal_model(prefix).map(|_| ())
    }

    /// The nominal multibody model (floating root).
    pub fn nominal_model(&self, prefix: &str) -> Result<MultibodyModel, ConfigError> {
        let model = match &self.urdf {
            None => MultibodyModel::space_robot(RootJoint::Floating),
            Some(path) => MultibodyModel::from_urdf_file(path, RootJoint::Floating)
                .map_err(|e| ConfigError::new(format!("{prefix}.urdf"), e.to_string()))?,
        };
        if model.nv() != NV || model.nq() != NQ {
            return Err(ConfigError::new(
                format!("{prefix}.urdf"),
                format!("needs a floating base and 7 joints (nv = 13), got nv = {}", model.nv()),
            ));
        }
        if model.frame_id("ee").is_none() {
            return Err(ConfigError::new(format!("{prefix}.urdf"), "has no end-effector frame `ee`"));
        }
        Ok(model)
    }

    /// The nominal plant (what a controller believes).
    pub fn build_nominal(&self, prefix: &str) -> Result<SpaceRobot, ConfigError> {
        Ok(SpaceRobot::new(self.nominal_model(prefix)?, self.mode))
    }

    /// The true plant: nominal with the uncertainty factors applied.
    pub fn build_true(&self, prefix: &str) -> Result<SpaceRobot, ConfigError> {
        self.validate(prefix)?;
        let m = self.nominal_model(prefix)?.scaled(
            self.mass_factor,
            self.inertia_factor,
            self.base_mass_factor,
            self.base_inertia_factor,
        );
        Ok(SpaceRobot::new(m, self.mode))
    }
}

/// Quaternion (i, j, k, w) slice → unit quaternion.
fn quat(q: &[f64]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[6], q[3], q[4], q[5]))
}

/// Rotation vector of a unit quaternion, accurate at small angles (atan2, not acos).
fn quat_log(u: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = u.quaternion();
    let (w, v) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let s = v.norm();
    if s < 1e-12 {
        return v * 2.0;
    }
    v * (2.0 * s.atan2(w) / s)
}

/// The 13-DOF space robot with its preallocated multibody workspace.
#[derive(Debug, Clone)]
pub struct SpaceRobot {
    model: MultibodyModel,
    data: MultibodyData,
    ee: FrameId,
    mode: SpaceRobotMode,
    jac: DMatrix<f64>,
    /// Desired base configuration [p | quaternion], where the planner holds the base.
    base_ref: [f64; 7],
    /// Joints of the neutral configuration (rad).
    neutral_joints: [f64; 7],
}

impl SpaceRobot {
    /// A plant over `model` (floating root, 7 joints, frame `ee`), neutral joints at the
    /// paper's q0.
    pub fn new(model: MultibodyModel, mode: SpaceRobotMode) -> Self {
        let ee = model.frame_id("ee").expect("frame `ee`");
        Self::with_end_effector(model, mode, ee, PAPER_Q0_RAD)
    }

    /// A plant over `model` (floating root, 7 joints) with end effector `ee` and neutral
    /// joints `neutral_joints` (rad).
    pub fn with_end_effector(
        model: MultibodyModel,
        mode: SpaceRobotMode,
        ee: FrameId,
        neutral_joints: [f64; 7],
    ) -> Self {
        assert!(model.nv() == NV && model.nq() == NQ, "space robot needs nv = 13");
        let data = MultibodyData::new(&model);
        let base_ref = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        SpaceRobot { model, data, ee, mode, jac: DMatrix::zeros(6, NV), base_ref, neutral_joints }
    }

    /// The nominal plant of validated parameters.
    ///
    /// # Panics
    /// If `p` does not pass [`SpaceRobotParams::validate`] (a URDF that cannot be read).
    pub fn nominal(p: &SpaceRobotParams) -> Self {
        p.build_nominal("plant").expect("validated SpaceRobotParams")
    }

    /// The true plant (uncertainty factors applied) of validated parameters.
    ///
    /// # Panics
    /// If `p` does not pass [`SpaceRobotParams::validate`].
    pub fn true_plant(p: &SpaceRobotParams) -> Self {
        p.build_true("plant").expect("validated SpaceRobotParams")
    }

    /// The Table 1 robot, nominal parameters.
    pub fn paper(mode: SpaceRobotMode) -> Self {
        Self::new(MultibodyModel::space_robot(RootJoint::Floating), mode)
    }

    /// Actuation mode.
    pub fn mode(&self) -> SpaceRobotMode {
        self.mode
    }

    /// The multibody model.
    pub fn model(&self) -> &MultibodyModel {
        &self.model
    }

    /// The desired base configuration [p | quaternion (i, j, k, w)] (identity at the origin).
    pub fn base_ref(&self) -> [f64; 7] {
        self.base_ref
    }

    /// End-effector position (m) and rotation, world.
    pub fn ee_pose(&mut self, q: &[f64]) -> (Vector3<f64>, Matrix3<f64>) {
        mb::forward_kinematics(&self.model, &mut self.data, q);
        let x = mb::frame_se3(&self.model, &self.data, self.ee);
        (x.trans, x.rot)
    }

    /// End-effector Jacobian (6 × 13, world-aligned [linear; angular]).
    pub fn ee_jacobian(&mut self, q: &[f64]) -> SMatrix<f64, 6, NV> {
        mb::frame_jacobian(&self.model, &mut self.data, q, self.ee, &mut self.jac);
        SMatrix::<f64, 6, NV>::from_fn(|i, j| self.jac[(i, j)])
    }

    /// End-effector position (m), rotation and Jacobian, from one forward kinematics.
    pub fn ee_kinematics(&mut self, q: &[f64]) -> (Vector3<f64>, Matrix3<f64>, SMatrix<f64, 6, NV>) {
        let j = self.ee_jacobian(q);
        let x = mb::frame_se3(&self.model, &self.data, self.ee);
        (x.trans, x.rot, j)
    }

    /// Generalized inertia H* (7 × 7) of the free-floating arm.
    pub fn generalized_inertia(&mut self, q: &[f64]) -> SMatrix<f64, 7, 7> {
        let h = mb::generalized_inertia(&self.model, &mut self.data, q);
        SMatrix::<f64, 7, 7>::from_fn(|i, j| h[(i, j)])
    }

    /// Generalized Jacobian J* (6 × 7) of the end effector.
    pub fn generalized_jacobian(&mut self, q: &[f64]) -> SMatrix<f64, 6, 7> {
        let j = mb::generalized_jacobian(&self.model, &mut self.data, q, self.ee);
        SMatrix::<f64, 6, 7>::from_fn(|r, c| j[(r, c)])
    }

    /// The full configuration [base_ref | joints].
    pub fn config_with_joints(&self, joints: &[f64]) -> [f64; NQ] {
        let mut q = [0.0; NQ];
        q[..7].copy_from_slice(&self.base_ref);
        q[7..].copy_from_slice(joints);
        q
    }
}

impl Plant<NV> for SpaceRobot {
    fn nq(&self) -> usize {
        NQ
    }

    fn coordinate_names(&self) -> Vec<String> {
        let mut n: Vec<String> =
            ["base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz"].iter().map(|s| s.to_string()).collect();
        n.extend((1..=7).map(|i| format!("q_{i}")));
        n
    }

    /// Base at the origin with identity attitude, joints at the neutral joints (the
    /// paper's q0, at r_A, unless built otherwise).
    fn neutral_config(&self, q: &mut [f64]) {
        q[..7].copy_from_slice(&self.base_ref);
        q[7..].copy_from_slice(&self.neutral_joints);
    }

    fn mass_matrix(&mut self, q: &[f64]) -> SMatrix<f64, NV, NV> {
        let m = mb::crba(&self.model, &mut self.data, q);
        SMatrix::<f64, NV, NV>::from_fn(|i, j| m[(i, j)])
    }

    fn coriolis_matrix(&mut self, q: &[f64], v: &SVector<f64, NV>) -> SMatrix<f64, NV, NV> {
        let c = mb::coriolis_matrix(&self.model, &mut self.data, q, v.as_slice());
        SMatrix::<f64, NV, NV>::from_fn(|i, j| c[(i, j)])
    }

    /// One RNEA-like pass ([`mb::mass_coriolis_product`]), no matrix formed.
    fn inertial_force(
        &mut self,
        q: &[f64],
        v: &SVector<f64, NV>,
        a: &SVector<f64, NV>,
        w: &SVector<f64, NV>,
    ) -> SVector<f64, NV> {
        let tau = mb::mass_coriolis_product(&self.model, &mut self.data, q, v.as_slice(), a.as_slice(), w.as_slice());
        SVector::<f64, NV>::from_column_slice(tau.as_slice())
    }

    fn acceleration(
        &mut self,
        q: &[f64],
        v: &SVector<f64, NV>,
        tau: &SVector<f64, NV>,
    ) -> (SVector<f64, NV>, LaneMask) {
        let a = mb::aba(&self.model, &mut self.data, q, v.as_slice(), tau.as_slice());
        let out = SVector::<f64, NV>::from_fn(|i, _| a[i]);
        acceleration_or_fault(out.iter().all(|x| x.is_finite()).then_some(out))
    }

    fn config_rate(&self, q: &[f64], v: &SVector<f64, NV>, dq: &mut [f64]) {
        mb::config_rate(&self.model, q, v.as_slice(), dq);
    }

    fn normalize(&self, q: &mut [f64]) {
        mb::normalize_config(&self.model, q);
    }

    fn config_error(&self, q: &[f64], q_ref: &[f64]) -> SVector<f64, NV> {
        let mut e = SVector::<f64, NV>::zeros();
        for k in 0..3 {
            e[k] = q[k] - q_ref[k];
        }
        // World-frame attitude error log(R R_refᵀ): its rate is ω − ω_ref to first order
        // for any R_ref, matching the world-frame angular velocity in v. (The body-frame
        // log(R_refᵀ R) has rate R_refᵀ(ω − ω_ref): the same only while R_ref = I.)
        let w = quat_log(&(quat(q) * quat(q_ref).inverse()));
        e.fixed_rows_mut::<3>(3).copy_from(&w);
        for k in 6..NV {
            e[k] = q[k + 1] - q_ref[k + 1];
        }
        e
    }

    fn retract(&self, q: &[f64], delta: &SVector<f64, NV>, out: &mut [f64]) {
        for k in 0..3 {
            out[k] = q[k] + delta[k];
        }
        let r = UnitQuaternion::from_scaled_axis(Vector3::new(delta[3], delta[4], delta[5])) * quat(q);
        let r = r.into_inner();
        out[3] = r.i;
        out[4] = r.j;
        out[5] = r.k;
        out[6] = r.w;
        for k in 6..NV {
            out[k + 1] = q[k + 1] + delta[k];
        }
    }

    fn end_effector_force(&mut self, q: &[f64], force_n: &Vector3<f64>) -> Option<SVector<f64, NV>> {
        let j = self.ee_jacobian(q);
        Some(j.fixed_rows::<3>(0).transpose() * force_n)
    }

    fn output_names(&self) -> Vec<String> {
        [
            "ee_x_m",
            "ee_y_m",
            "ee_z_m",
            "ee_vx_m_s",
            "ee_vy_m_s",
            "ee_vz_m_s",
            "base_x_m",
            "base_y_m",
            "base_z_m",
            "base_rx_rad",
            "base_ry_rad",
            "base_rz_rad",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    }

    fn outputs(&mut self, q: &[f64], v: &SVector<f64, NV>, out: &mut [f64]) {
        let (x, _, j) = self.ee_kinematics(q);
        let xd = j.fixed_rows::<3>(0) * v;
        out[..3].copy_from_slice(x.as_slice());
        out[3..6].copy_from_slice(xd.as_slice());
        out[6..9].copy_from_slice(&q[..3]);
        let w = quat_log(&quat(q));
        out[9..12].copy_from_slice(w.as_slice());
    }

    fn momentum(&mut self, q: &[f64], v: &SVector<f64, NV>) -> Option<[f64; 6]> {
        if self.mode != SpaceRobotMode::FreeFloating {
            return None;
        }
        let (l, h) = mb::momentum(&self.model, &mut self.data, q, v.as_slice());
        Some([l.x, l.y, l.z, h.x, h.y, h.z])
    }

    fn kinetic_energy(&mut self, q: &[f64], v: &SVector<f64, NV>) -> f64 {
        mb::kinetic_energy(&self.model, &mut self.data, q, v.as_slice())
    }
}

/// W_b = −H_bb⁻¹ H_bm (6 × 7): base velocity per joint rate at zero momentum, and H.
pub(crate) fn base_map(h: &SMatrix<f64, NV, NV>) -> SMatrix<f64, 6, 7> {
    let hbb: SMatrix<f64, 6, 6> = h.fixed_view::<6, 6>(0, 0).into_owned();
    let hbm: SMatrix<f64, 6, 7> = h.fixed_view::<6, 7>(0, 6).into_owned();
    match hbb.cholesky() {
        Some(c) => -c.solve(&hbm),
        None => SMatrix::repeat(f64::NAN),
    }
}

/// W = [W_b; I] (13 × 7).
pub(crate) fn full_map(wb: &SMatrix<f64, 6, 7>) -> SMatrix<f64, NV, 7> {
    let mut w = SMatrix::<f64, NV, 7>::zeros();
    w.fixed_view_mut::<6, 7>(0, 0).copy_from(wb);
    w.fixed_view_mut::<7, 7>(6, 0).copy_from(&SMatrix::<f64, 7, 7>::identity());
    w
}

/// The free-floating arm reduced to its 7 joints under zero total momentum (Umetani &
/// Yoshida 1989): with v = W q̇_m, W = [−H_bb⁻¹ H_bm; I], the joints obey
/// H* q̈_m + C* q̇_m = τ_m with H* = Wᵀ H W (the generalized inertia) and C* = Wᵀ C W
/// (Wᵀ H Ẇ = 0, so Ḣ* − 2C* = Wᵀ (Ḣ − 2C) W stays skew-symmetric). Configuration is the
/// full 14-vector (H* depends on the base attitude); velocity the 7 joint rates. Meant
/// as the nominal model of a joint-space controller
/// ([`JointSpace`](crate::control::joint_space::JointSpace)); `config_rate`
/// allocates a workspace (it takes `&self`).
#[derive(Debug, Clone)]
pub struct GeneralizedArm {
    robot: SpaceRobot,
}

impl GeneralizedArm {
    /// The reduced model of `robot` (its mode is irrelevant here).
    pub fn new(robot: SpaceRobot) -> Self {
        GeneralizedArm { robot }
    }

    /// Base velocity [ṗ; ω] (world) implied by joint rates `v` at zero momentum.
    pub fn base_velocity(&mut self, q: &[f64], v: &SVector<f64, 7>) -> SVector<f64, 6> {
        let h = self.robot.mass_matrix(q);
        base_map(&h) * v
    }
}

impl Plant<7> for GeneralizedArm {
    fn nq(&self) -> usize {
        NQ
    }
    fn coordinate_names(&self) -> Vec<String> {
        (1..=7).map(|i| format!("q_{i}")).collect()
    }
    fn neutral_config(&self, q: &mut [f64]) {
        self.robot.neutral_config(q)
    }
    fn mass_matrix(&mut self, q: &[f64]) -> SMatrix<f64, 7, 7> {
        let h = self.robot.mass_matrix(q);
        let w = full_map(&base_map(&h));
        w.transpose() * h * w
    }
    fn coriolis_matrix(&mut self, q: &[f64], v: &SVector<f64, 7>) -> SMatrix<f64, 7, 7> {
        let h = self.robot.mass_matrix(q);
        let w = full_map(&base_map(&h));
        let c = self.robot.coriolis_matrix(q, &(w * v));
        w.transpose() * c * w
    }
    fn acceleration(&mut self, q: &[f64], v: &SVector<f64, 7>, tau: &SVector<f64, 7>) -> (SVector<f64, 7>, LaneMask) {
        let hs = self.mass_matrix(q);
        let cs = self.coriolis_matrix(q, v);
        acceleration_or_fault(hs.cholesky().map(|c| c.solve(&(tau - cs * v))))
    }
    fn config_rate(&self, q: &[f64], v: &SVector<f64, 7>, dq: &mut [f64]) {
        let mut data = MultibodyData::new(&self.robot.model);
        let m = mb::crba(&self.robot.model, &mut data, q);
        let h = SMatrix::<f64, NV, NV>::from_fn(|i, j| m[(i, j)]);
        let full = full_map(&base_map(&h)) * v;
        mb::config_rate(&self.robot.model, q, full.as_slice(), dq);
    }
    fn normalize(&self, q: &mut [f64]) {
        self.robot.normalize(q)
    }
    fn config_error(&self, q: &[f64], q_ref: &[f64]) -> SVector<f64, 7> {
        SVector::<f64, 7>::from_fn(|i, _| q[7 + i] - q_ref[7 + i])
    }
    fn retract(&self, q: &[f64], delta: &SVector<f64, 7>, out: &mut [f64]) {
        out[..7].copy_from_slice(&q[..7]);
        for i in 0..7 {
            out[7 + i] = q[7 + i] + delta[i];
        }
    }
    fn end_effector_force(&mut self, q: &[f64], force_n: &Vector3<f64>) -> Option<SVector<f64, 7>> {
        let j = self.robot.generalized_jacobian(q);
        Some(j.fixed_rows::<3>(0).transpose() * force_n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_state() -> ([f64; NQ], SVector<f64, NV>) {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        let r = UnitQuaternion::from_scaled_axis(axis * 0.4).into_inner();
        let mut q = [0.1, -0.2, 0.05, r.i, r.j, r.k, r.w, 1.9, -1.3, 2.0, -1.1, 2.2, 1.4, 1.1];
        q[0] += 0.0;
        let v = SVector::<f64, NV>::from_fn(|i, _| 0.05 * ((i as f64) * 1.3).sin() + 0.02);
        (q, v)
    }

    #[test]
    fn params_parse_and_validate() {
        let p: SpaceRobotParams = toml::from_str("mode = \"free-floating\"\nmass_factor = 1.2").unwrap();
        assert_eq!(p.mode, SpaceRobotMode::FreeFloating);
        assert_eq!(p.base_mass_factor, 1.0);
        p.validate("plant").unwrap();
        assert!(toml::from_str::<SpaceRobotParams>("kind = \"space-robot\"").is_err());
        let bad = SpaceRobotParams { inertia_factor: 0.0, ..Default::default() };
        assert_eq!(bad.validate("plant").unwrap_err().key, "plant.inertia_factor");
        let missing = SpaceRobotParams { urdf: Some("/nonexistent.urdf".into()), ..Default::default() };
        assert_eq!(missing.validate("plant").unwrap_err().key, "plant.urdf");
    }

    #[test]
    fn config_error_and_retract_are_inverse() {
        let robot = SpaceRobot::paper(SpaceRobotMode::FreeFlying);
        let (q, _) = sample_state();
        let delta = SVector::<f64, NV>::from_fn(|i, _| 1e-3 * (i as f64 + 1.0) * if i % 2 == 0 { 1.0 } else { -1.0 });
        let mut out = [0.0; NQ];
        robot.retract(&q, &delta, &mut out);
        let back = robot.config_error(&out, &q);
        assert!((back - delta).norm() < 1e-14, "{:e}", (back - delta).norm());
        // Tiny attitude errors are resolved (no acos floor).
        let tiny = SVector::<f64, NV>::from_fn(|i, _| if i == 4 { 1e-10 } else { 0.0 });
        robot.retract(&q, &tiny, &mut out);
        assert!((robot.config_error(&out, &q) - tiny).norm() < 1e-16);
    }

    /// d/dt (q ⊖ q_ref) = v − v_ref at q = q_ref, for a base far from identity.
    #[test]
    fn config_error_rate_is_the_velocity_difference() {
        let robot = SpaceRobot::paper(SpaceRobotMode::FreeFlying);
        let (q, v) = sample_state();
        let dt = 1e-6;
        let mut dq = [0.0; NQ];
        robot.config_rate(&q, &v, &mut dq);
        let mut qp = q;
        for k in 0..NQ {
            qp[k] += dt * dq[k];
        }
        robot.normalize(&mut qp);
        let rate = robot.config_error(&qp, &q) / dt;
        assert!((rate - v).norm() < 1e-6, "{:e}", (rate - v).norm());
    }

    #[test]
    fn mass_matrix_spd_and_coriolis_properties() {
        let mut robot = SpaceRobot::paper(SpaceRobotMode::FreeFlying);
        let (q, v) = sample_state();
        let h = robot.mass_matrix(&q);
        assert!((h - h.transpose()).norm() < 1e-9 * h.norm());
        assert!(h.cholesky().is_some());
        let c = robot.coriolis_matrix(&q, &v);
        // C v = h: forward dynamics with τ = C v gives zero acceleration.
        let a = robot.acceleration(&q, &v, &(c * v)).0;
        assert!(a.norm() < 1e-10, "{:e}", a.norm());
        // Ḣ − 2C skew: Ḣ by central differences along q̇ = config_rate(v).
        let dt = 1e-6;
        let mut dq = [0.0; NQ];
        robot.config_rate(&q, &v, &mut dq);
        let mut qp = q;
        let mut qm = q;
        for k in 0..NQ {
            qp[k] += dt * dq[k];
            qm[k] -= dt * dq[k];
        }
        robot.normalize(&mut qp);
        robot.normalize(&mut qm);
        let hdot = (robot.mass_matrix(&qp) - robot.mass_matrix(&qm)) / (2.0 * dt);
        let n = hdot - c * 2.0;
        assert!((n + n.transpose()).norm() < 1e-6 * hdot.norm().max(1.0), "{:e}", (n + n.transpose()).norm());
    }

    /// The recursive H a + C w is the trait's matrix default, for w ≠ v.
    #[test]
    fn inertial_force_is_mass_times_a_plus_coriolis_times_w() {
        let mut robot = SpaceRobot::paper(SpaceRobotMode::FreeFlying);
        let (q, v) = sample_state();
        let a = SVector::<f64, NV>::from_fn(|i, _| (i as f64 * 0.7).cos());
        let w = SVector::<f64, NV>::from_fn(|i, _| 0.3 - 0.04 * i as f64);
        let expect = robot.mass_matrix(&q) * a + robot.coriolis_matrix(&q, &v) * w;
        let got = robot.inertial_force(&q, &v, &a, &w);
        assert!((got - expect).norm() < 1e-12 * expect.norm(), "{:e}", (got - expect).norm());
    }

    #[test]
    fn end_effector_force_and_outputs() {
        let mut robot = SpaceRobot::paper(SpaceRobotMode::FreeFloating);
        let (q, v) = sample_state();
        let f = Vector3::new(0.0, 200.0, 400.0) / 5f64.sqrt();
        let g = robot.end_effector_force(&q, &f).unwrap();
        // Base rows: the force itself and its moment about the base origin.
        let (p, _) = robot.ee_pose(&q);
        assert!((g.fixed_rows::<3>(0) - f).norm() < 1e-10);
        let moment = (p - Vector3::new(q[0], q[1], q[2])).cross(&f);
        assert!((g.fixed_rows::<3>(3) - moment).norm() < 1e-9);
        let mut out = [0.0; 12];
        robot.outputs(&q, &v, &mut out);
        assert_eq!(robot.output_names().len(), 12);
        assert!((out[0] - p.x).abs() < 1e-12 && out[6] == q[0]);
        assert!(robot.momentum(&q, &v).is_some());
        assert!(SpaceRobot::paper(SpaceRobotMode::FreeFlying).momentum(&q, &v).is_none());
    }

    #[test]
    fn generalized_arm_matches_the_engine_and_keeps_skew_symmetry() {
        let robot = SpaceRobot::paper(SpaceRobotMode::FreeFloating);
        let mut arm = GeneralizedArm::new(robot.clone());
        let mut robot = robot;
        let (q, _) = sample_state();
        let hs = arm.mass_matrix(&q);
        let h_engine = robot.generalized_inertia(&q);
        assert!((hs - h_engine).norm() < 1e-10 * hs.norm(), "{:e}", (hs - h_engine).norm());
        // Reduced dynamics agree with the full ABA at zero momentum and zero base force.
        let vm = SVector::<f64, 7>::from_fn(|i, _| 0.1 * (i as f64 - 3.0));
        let v = full_map(&base_map(&robot.mass_matrix(&q))) * vm;
        let tau_m = SVector::<f64, 7>::from_fn(|i, _| (i as f64).cos());
        let mut tau = SVector::<f64, NV>::zeros();
        tau.fixed_rows_mut::<7>(6).copy_from(&tau_m);
        let a_full = robot.acceleration(&q, &v, &tau).0;
        let a_red = arm.acceleration(&q, &vm, &tau_m).0;
        assert!((a_full.fixed_rows::<7>(6) - a_red).norm() < 1e-9, "{:e}", (a_full.fixed_rows::<7>(6) - a_red).norm());
        let l = robot.momentum(&q, &v).unwrap();
        assert!(l.iter().map(|x| x.abs()).fold(0.0, f64::max) < 1e-10);
        // Ḣ* − 2C* skew along the zero-momentum motion.
        let cs = arm.coriolis_matrix(&q, &vm);
        let dt = 1e-6;
        let mut dq = [0.0; NQ];
        arm.config_rate(&q, &vm, &mut dq);
        let (mut qp, mut qm) = (q, q);
        for k in 0..NQ {
            qp[k] += dt * dq[k];
            qm[k] -= dt * dq[k];
        }
        let hdot = (arm.mass_matrix(&qp) - arm.mass_matrix(&qm)) / (2.0 * dt);
        let n = hdot - cs * 2.0;
        assert!((n + n.transpose()).norm() < 1e-6 * hdot.norm().max(1.0), "{:e}", (n + n.transpose()).norm());
    }
}
