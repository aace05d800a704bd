//! Reference trajectories: a constant configuration ([`Rest`]) and the paper's
//! end-effector path (§3.1, Figs 3–7) turned into joint references.
//!
//! Path: the end-effector position goes from r_A to r_B on a straight line with the
//! quintic time law σ(τ) = 10τ³ − 15τ⁴ + 6τ⁵, τ = t/T (zero velocity and acceleration at
//! both ends), then holds; the orientation is the identity throughout and the base is
//! held at its desired pose.
//!
//! Joint references by closed-loop inverse kinematics (CLIK):
//! q̇_d = J⁺ (ẋ_d + K_e e) + (I − J⁺J) k0 (q0 − q_d), e = [x_d − x; log(R_d Rᵀ)]
//! (world frame, matching the world-aligned Jacobian), J⁺ = Jᵀ(JJᵀ)⁻¹. The initial q0 is
//! refined by Newton's method on the 6-D pose error. The CLIK ODE is integrated by RK4
//! and tabulated at half the step it is given ([`plan_joint_path`]; the closed loop's
//! RK4 evaluates the reference at t + h/2, so with the scenario step every evaluation
//! hits a node; `SpaceRobot::plan` coarsens the nodes to at most 1 ms and relies on the
//! quintic Hermite interpolation of [`TabulatedReference`]); q̈_d is the time derivative
//! of the CLIK law along the solution, d/dt f(t, q_d) = ∂f/∂t + ∂f/∂q q̇_d, by a central
//! difference of f in the direction (1, q̇_d).

// `!(x < bound)` on purpose throughout: a NaN must fail the check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::sync::Arc;

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::config_error::{ConfigError, check};
use crate::control::RefPoint;
use crate::model::Plant;
use crate::model::fixed_arm::FixedArm;
use crate::model::multibody::spatial::rpy_to_matrix;
use crate::model::space_robot::{NQ, NV, PAPER_Q0_RAD, SpaceRobot, base_map, full_map};

/// The reference the controllers track.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ReferenceConfig {
    /// Hold a configuration (regulation); default the plant's neutral configuration.
    #[default]
    Rest,
    /// Hold the listed configuration (length nq).
    Hold {
        /// The configuration to hold.
        q: Vec<f64>,
    },
    /// The end-effector path A → B of §3.1 with closed-loop inverse kinematics.
    EePath(PathParams),
    /// A joint-space quintic between two joint configurations.
    JointQuintic(JointQuinticParams),
}

/// The reference of `r` on the (nominal) `plant` for a closed loop of step `dt_s` over
/// `duration_s`; `planner` plans an end-effector path (refused on a plant without one).
pub fn build_reference<const N: usize, P: Plant<N>>(
    r: &ReferenceConfig,
    dt_s: f64,
    duration_s: f64,
    plant: &P,
    planner: Option<&dyn PathPlanner<N>>,
) -> Result<Arc<dyn Reference<N>>, ConfigError> {
    let neutral = || {
        let mut q = vec![0.0; plant.nq()];
        plant.neutral_config(&mut q);
        q
    };
    Ok(match r {
        ReferenceConfig::Rest => Arc::new(Rest { q: neutral() }),
        ReferenceConfig::Hold { q } => Arc::new(Rest { q: q.clone() }),
        ReferenceConfig::EePath(path) => {
            let planner = planner
                .ok_or_else(|| ConfigError::new("scenario.reference.kind", "ee_path is not available on this plant"))?;
            let plan = planner.plan_path(path, dt_s, duration_s);
            Arc::new(plan.map_err(|e| ConfigError::new(format!("scenario.reference.{}", e.key()), e.to_string()))?)
        }
        ReferenceConfig::JointQuintic(p) => {
            let q = neutral();
            Arc::new(JointQuintic::new(p, &q[..plant.nq() - p.start_rad.len()]))
        }
    })
}

/// A reference signal: q_d, q̇_d, q̈_d at time t (written into a caller-owned point).
pub trait Reference<const N: usize>: Send + Sync {
    /// The reference at `t` (s). `out.q` is resized to the configuration length.
    fn at(&self, t: f64, out: &mut RefPoint<N>);
    /// Whether the reference is the same at every time (then asked for only once).
    fn is_constant(&self) -> bool {
        false
    }
}

/// A constant configuration (regulation), zero velocity and acceleration.
#[derive(Debug, Clone, PartialEq)]
pub struct Rest {
    /// The configuration held (length nq).
    pub q: Vec<f64>,
}

impl<const N: usize> Reference<N> for Rest {
    fn at(&self, _t: f64, out: &mut RefPoint<N>) {
        out.q.clear();
        out.q.extend_from_slice(&self.q);
        out.v = SVector::zeros();
        out.a = SVector::zeros();
    }
    fn is_constant(&self) -> bool {
        true
    }
}

/// A reference sampled on a uniform grid t_k = k·dt, held before the first and after
/// the last node. Between nodes, the configuration entries from `aligned_from` on (those
/// whose velocity is entry i − (nq − N): joints) follow the quintic Hermite polynomial of
/// (q, q̇, q̈) at both nodes, and q̇, q̈ are its derivatives (so the three stay consistent);
/// the other entries (a floating base's pose) are linear in q and cubic-Hermite in q̇.
/// On a node (to 1e−7 of the spacing) the node values are returned exactly.
#[derive(Debug, Clone)]
pub struct TabulatedReference<const N: usize> {
    dt: f64,
    nq: usize,
    aligned_from: usize,
    q: Vec<f64>,
    v: Vec<SVector<f64, N>>,
    a: Vec<SVector<f64, N>>,
}

/// Quintic Hermite basis and its first two derivatives at s ∈ [0, 1], in the order
/// (q0, h v0, h² a0, q1, h v1, h² a1).
fn quintic_basis(s: f64) -> ([f64; 6], [f64; 6], [f64; 6]) {
    let (s2, s3, s4, s5) = (s * s, s * s * s, s * s * s * s, s * s * s * s * s);
    let p = [
        1.0 - 10.0 * s3 + 15.0 * s4 - 6.0 * s5,
        s - 6.0 * s3 + 8.0 * s4 - 3.0 * s5,
        0.5 * s2 - 1.5 * s3 + 1.5 * s4 - 0.5 * s5,
        10.0 * s3 - 15.0 * s4 + 6.0 * s5,
        -4.0 * s3 + 7.0 * s4 - 3.0 * s5,
        0.5 * s3 - s4 + 0.5 * s5,
    ];
    let d = [
        -30.0 * s2 + 60.0 * s3 - 30.0 * s4,
        1.0 - 18.0 * s2 + 32.0 * s3 - 15.0 * s4,
        s - 4.5 * s2 + 6.0 * s3 - 2.5 * s4,
        30.0 * s2 - 60.0 * s3 + 30.0 * s4,
        -12.0 * s2 + 28.0 * s3 - 15.0 * s4,
        1.5 * s2 - 4.0 * s3 + 2.5 * s4,
    ];
    let dd = [
        -60.0 * s + 180.0 * s2 - 120.0 * s3,
        -36.0 * s + 96.0 * s2 - 60.0 * s3,
        1.0 - 9.0 * s + 18.0 * s2 - 10.0 * s3,
        60.0 * s - 180.0 * s2 + 120.0 * s3,
        -24.0 * s + 84.0 * s2 - 60.0 * s3,
        3.0 * s - 12.0 * s2 + 10.0 * s3,
    ];
    (p, d, dd)
}

impl<const N: usize> TabulatedReference<N> {
    /// From node values: `q` is `nq` values per node, flattened; configuration entries
    /// `aligned_from..nq` have velocity entries `i − (nq − N)` (see the type's doc).
    pub fn new(
        dt: f64,
        nq: usize,
        aligned_from: usize,
        q: Vec<f64>,
        v: Vec<SVector<f64, N>>,
        a: Vec<SVector<f64, N>>,
    ) -> Self {
        assert!(dt > 0.0 && !v.is_empty() && v.len() == a.len() && q.len() == nq * v.len(), "inconsistent table");
        assert!(nq >= N && aligned_from >= nq - N && aligned_from <= nq, "inconsistent alignment");
        TabulatedReference { dt, nq, aligned_from, q, v, a }
    }

    /// Embed an M-joint plan into N coordinates: configuration `prefix_q` ++ q_joints,
    /// velocity and acceleration zero on the first N − M coordinates (e.g. a held base).
    pub fn from_joint_plan<const M: usize>(plan: &JointPlan<M>, prefix_q: &[f64]) -> Self {
        assert!(M <= N, "plan has more joints than coordinates");
        let nq = prefix_q.len() + M;
        let mut q = Vec::with_capacity(nq * plan.len());
        let mut v = Vec::with_capacity(plan.len());
        let mut a = Vec::with_capacity(plan.len());
        for k in 0..plan.len() {
            q.extend_from_slice(prefix_q);
            q.extend_from_slice(plan.q[k].as_slice());
            let mut vk = SVector::<f64, N>::zeros();
            let mut ak = SVector::<f64, N>::zeros();
            vk.fixed_rows_mut::<M>(N - M).copy_from(&plan.v[k]);
            ak.fixed_rows_mut::<M>(N - M).copy_from(&plan.a[k]);
            v.push(vk);
            a.push(ak);
        }
        Self::new(plan.dt, nq, prefix_q.len(), q, v, a)
    }

    /// Node spacing (s).
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.v.len()
    }

    /// True when the table has no nodes (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.v.is_empty()
    }

    /// Time of the last node (s).
    pub fn end_time(&self) -> f64 {
        (self.len() - 1) as f64 * self.dt
    }
}

impl<const N: usize> Reference<N> for TabulatedReference<N> {
    fn at(&self, t: f64, out: &mut RefPoint<N>) {
        let nq = self.nq;
        out.q.resize(nq, 0.0);
        let x = (t / self.dt).max(0.0);
        let last = self.len() - 1;
        let k = x.round();
        // On a node (to round-off) or beyond the ends: the node value exactly.
        if (x - k).abs() < 1e-7 || x >= last as f64 {
            let k = (k as usize).min(last);
            out.q.copy_from_slice(&self.q[k * nq..(k + 1) * nq]);
            out.v = self.v[k];
            out.a = self.a[k];
            return;
        }
        let k = x.floor() as usize;
        let s = x - k as f64;
        let h = self.dt;
        let (q0, q1) = (&self.q[k * nq..(k + 1) * nq], &self.q[(k + 1) * nq..(k + 2) * nq]);
        let (v0, v1, a0, a1) = (&self.v[k], &self.v[k + 1], &self.a[k], &self.a[k + 1]);
        // Unaligned head: q linear, q̇ cubic Hermite from (q̇, q̈), q̈ linear.
        let c = [
            2.0 * s.powi(3) - 3.0 * s * s + 1.0,
            s.powi(3) - 2.0 * s * s + s,
            -2.0 * s.powi(3) + 3.0 * s * s,
            s.powi(3) - s * s,
        ];
        for i in 0..self.aligned_from {
            out.q[i] = q0[i] + s * (q1[i] - q0[i]);
        }
        let off = nq - N;
        for j in 0..self.aligned_from.saturating_sub(off) {
            out.v[j] = c[0] * v0[j] + c[1] * h * a0[j] + c[2] * v1[j] + c[3] * h * a1[j];
            out.a[j] = a0[j] + s * (a1[j] - a0[j]);
        }
        // Aligned entries: quintic Hermite and its derivatives.
        let (p, d, dd) = quintic_basis(s);
        for i in self.aligned_from..nq {
            let j = i - off;
            let w = [q0[i], h * v0[j], h * h * a0[j], q1[i], h * v1[j], h * h * a1[j]];
            let dot = |b: &[f64; 6]| b.iter().zip(&w).map(|(x, y)| x * y).sum::<f64>();
            out.q[i] = dot(&p);
            out.v[j] = dot(&d) / h;
            out.a[j] = dot(&dd) / (h * h);
        }
    }
}

/// End-effector position (m, world), orientation (world ← end effector) and world-aligned
/// 6×M Jacobian [linear; angular].
pub type EeKinematics<const M: usize> = (Vector3<f64>, Matrix3<f64>, SMatrix<f64, 6, M>);

/// Forward kinematics of an M-joint arm whose base is held at its desired pose.
pub trait ArmKinematics<const M: usize> {
    /// End-effector pose and Jacobian at `q`, from one pass of forward kinematics.
    fn ee_kinematics(&mut self, q: &SVector<f64, M>) -> EeKinematics<M>;
}

/// The paper's end-effector path and its CLIK gains (§3.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PathParams {
    /// Start point r_A of the end effector (m, world). Default (5.83, 0, 0).
    pub start_m: [f64; 3],
    /// End point r_B (m, world). Default (5, −2, 1).
    pub end_m: [f64; 3],
    /// Duration of the quintic move (s). Default 10.
    pub move_s: f64,
    /// Hold at r_B after the move (s). Default 5.
    pub hold_s: f64,
    /// CLIK pose-error gain K_e (1/s). Default 50.
    pub k_e: f64,
    /// Null-space gain k0 towards q0 (1/s). Default 1.
    pub k0: f64,
    /// Initial joint configuration q0 at r_A with the held orientation (rad); refined by
    /// Newton to 1e−12. Default [1.9739, −1.3833, 2.0170, −1.1265, 2.2512, 1.3833, 1.1677].
    pub q0_rad: Vec<f64>,
    /// Orientation R_d of the end effector held along the path, roll-pitch-yaw as in URDF
    /// (rad). Default (0, 0, 0): the identity.
    pub rpy_rad: [f64; 3],
    /// A as a joint configuration (rad): r_A and R_d are its forward kinematics and q0 is
    /// it (`start_m`, `rpy_rad`, `q0_rad` are then not used). Default: none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_q_rad: Option<Vec<f64>>,
    /// B as a joint configuration (rad): r_B is its end-effector position (`end_m` is then
    /// not used; the path holds R_d, not B's orientation). Default: none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub end_q_rad: Option<Vec<f64>>,
}

impl Default for PathParams {
    fn default() -> Self {
        PathParams {
            start_m: [5.83, 0.0, 0.0],
            end_m: [5.0, -2.0, 1.0],
            move_s: 10.0,
            hold_s: 5.0,
            k_e: 50.0,
            k0: 1.0,
            q0_rad: PAPER_Q0_RAD.to_vec(),
            rpy_rad: [0.0; 3],
            start_q_rad: None,
            end_q_rad: None,
        }
    }
}

impl PathParams {
    /// Check values; `prefix` the dotted key of this table, `n_joints` the arm's joints.
    pub fn validate(&self, prefix: &str, n_joints: usize) -> Result<(), ConfigError> {
        let key = |f: &str| format!("{prefix}.{f}");
        for (name, p) in [("start_m", &self.start_m), ("end_m", &self.end_m)] {
            if p.iter().any(|x| !x.is_finite()) {
                return Err(ConfigError::new(key(name), "must be finite"));
            }
        }
        check::positive(&key("move_s"), self.move_s)?;
        check::non_negative(&key("hold_s"), self.hold_s)?;
        check::positive(&key("k_e"), self.k_e)?;
        check::non_negative(&key("k0"), self.k0)?;
        check::length(&key("q0_rad"), self.q0_rad.len(), n_joints)?;
        if self.rpy_rad.iter().any(|x| !x.is_finite()) {
            return Err(ConfigError::new(key("rpy_rad"), "must be finite"));
        }
        for (name, q) in [("start_q_rad", &self.start_q_rad), ("end_q_rad", &self.end_q_rad)] {
            if let Some(q) = q {
                check::length(&key(name), q.len(), n_joints)?;
                if q.iter().any(|x| !x.is_finite()) {
                    return Err(ConfigError::new(key(name), "must be finite"));
                }
            }
        }
        Ok(())
    }

    /// The path with A and B as points (their joint configurations, if given, through the
    /// forward kinematics of `kin`), and the held orientation R_d.
    pub fn resolve<const M: usize, K: ArmKinematics<M>>(&self, kin: &mut K) -> (PathParams, Matrix3<f64>) {
        let mut p = PathParams { start_q_rad: None, end_q_rad: None, ..self.clone() };
        let [roll, pitch, yaw] = self.rpy_rad;
        let mut r_d = rpy_to_matrix(roll, pitch, yaw);
        if let Some(q) = &self.start_q_rad {
            let (x, r, _) = kin.ee_kinematics(&SVector::from_column_slice(q));
            (p.start_m, r_d, p.q0_rad) = (x.into(), r, q.clone());
        }
        if let Some(q) = &self.end_q_rad {
            p.end_m = kin.ee_kinematics(&SVector::from_column_slice(q)).0.into();
        }
        (p, r_d)
    }

    /// Total duration move + hold (s).
    pub fn duration_s(&self) -> f64 {
        self.move_s + self.hold_s
    }

    /// Desired end-effector position, velocity and acceleration at t (quintic law).
    pub fn ee_point(&self, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let ra = Vector3::from(self.start_m);
        let d = Vector3::from(self.end_m) - ra;
        let (s, ds, dds) = quintic_law(t, self.move_s);
        (ra + d * s, d * ds, d * dds)
    }
}

/// The quintic time law σ(τ) = 10τ³ − 15τ⁴ + 6τ⁵, τ = t/T clamped to [0, 1], and its
/// first two time derivatives (1/s, 1/s²; zero outside (0, T)).
pub fn quintic_law(t: f64, move_s: f64) -> (f64, f64, f64) {
    let tau = (t / move_s).clamp(0.0, 1.0);
    let inside = t > 0.0 && t < move_s;
    let s = tau.powi(3) * (10.0 - 15.0 * tau + 6.0 * tau * tau);
    let ds = if inside { 30.0 * tau * tau * (1.0 - tau).powi(2) / move_s } else { 0.0 };
    let dds = if inside { 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (move_s * move_s) } else { 0.0 };
    (s, ds, dds)
}

/// A joint-space move between two joint configurations with the quintic time law
/// ([`quintic_law`]), then a hold (`scenario.reference.kind = "joint_quintic"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointQuinticParams {
    /// Joint configuration at t = 0 (rad or m, one per joint).
    pub start_rad: Vec<f64>,
    /// Joint configuration at the end of the move (rad or m).
    pub end_rad: Vec<f64>,
    /// Duration of the move (s); the reference holds `end_rad` after it.
    pub move_s: f64,
}

impl JointQuinticParams {
    /// Check values; `prefix` the dotted key of this table, `n_joints` the plant's joints.
    pub fn validate(&self, prefix: &str, n_joints: usize) -> Result<(), ConfigError> {
        let key = |f: &str| format!("{prefix}.{f}");
        for (name, q) in [("start_rad", &self.start_rad), ("end_rad", &self.end_rad)] {
            check::length(&key(name), q.len(), n_joints)?;
            if q.iter().any(|x| !x.is_finite()) {
                return Err(ConfigError::new(key(name), "must be finite"));
            }
        }
        check::positive(&key("move_s"), self.move_s)
    }
}

/// The reference of [`JointQuinticParams`] on a plant whose configuration ends with its
/// M joints: the leading entries (a floating base's pose) held at `head`, their
/// velocity and acceleration zero.
#[derive(Debug, Clone, PartialEq)]
pub struct JointQuintic {
    head: Vec<f64>,
    start: Vec<f64>,
    delta: Vec<f64>,
    move_s: f64,
}

impl JointQuintic {
    /// The move of `p` after the held configuration entries `head`.
    pub fn new(p: &JointQuinticParams, head: &[f64]) -> Self {
        let delta = p.end_rad.iter().zip(&p.start_rad).map(|(b, a)| b - a).collect();
        JointQuintic { head: head.to_vec(), start: p.start_rad.clone(), delta, move_s: p.move_s }
    }
}

impl<const N: usize> Reference<N> for JointQuintic {
    fn at(&self, t: f64, out: &mut RefPoint<N>) {
        let (s, ds, dds) = quintic_law(t, self.move_s);
        let m = self.start.len();
        out.q.clear();
        out.q.extend_from_slice(&self.head);
        out.q.extend(self.start.iter().zip(&self.delta).map(|(a, d)| a + d * s));
        out.v = SVector::from_fn(|i, _| if i < N - m { 0.0 } else { self.delta[i + m - N] * ds });
        out.a = SVector::from_fn(|i, _| if i < N - m { 0.0 } else { self.delta[i + m - N] * dds });
    }
}

/// Why a plan failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// Newton on the initial pose did not reach 1e−12.
    #[error(
        "initial configuration does not reach the start pose (pose error {error:e} after {iterations} Newton steps)"
    )]
    InitialPose {
        /// Remaining 6-D pose error norm.
        error: f64,
        /// Newton steps taken.
        iterations: usize,
    },
    /// The pose error grew beyond 1e−4 (m or rad): the CLIK met a (near-)singularity.
    #[error(
        "the plan lost the path at t = {t_s} s (pose error {error:e}): B out of reach, or a kinematic singularity on the way"
    )]
    LostTrack {
        /// Time (s).
        t_s: f64,
        /// 6-D pose error norm.
        error: f64,
    },
    /// J Jᵀ became singular on the way.
    #[error("kinematic singularity at t = {t_s} s")]
    Singular {
        /// Time (s).
        t_s: f64,
    },
}

impl PlanError {
    /// The key of the path it is about: A (`start_m`), or B and the way there (`end_m`).
    pub fn key(&self) -> &'static str {
        match self {
            PlanError::InitialPose { .. } | PlanError::Singular { t_s: 0.0 } => "start_m",
            PlanError::LostTrack { .. } | PlanError::Singular { .. } => "end_m",
        }
    }
}

/// A joint-space plan on a uniform grid.
#[derive(Debug, Clone)]
pub struct JointPlan<const M: usize> {
    /// Node spacing (s).
    pub dt: f64,
    /// Joint angles at t_k = k·dt (rad).
    pub q: Vec<SVector<f64, M>>,
    /// Joint rates (rad/s).
    pub v: Vec<SVector<f64, M>>,
    /// Joint accelerations (rad/s²).
    pub a: Vec<SVector<f64, M>>,
    /// Largest position error ‖x_d − x(q_k)‖ over the nodes (m).
    pub max_position_error_m: f64,
    /// Largest orientation error ‖log(R_d R(q_k)ᵀ)‖ (rad).
    pub max_orientation_error_rad: f64,
    /// Smallest manipulability √det(J Jᵀ) over the nodes.
    pub min_manipulability: f64,
}

impl<const M: usize> JointPlan<M> {
    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.q.len()
    }
    /// True when empty (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }
}

/// Rotation vector log(R) ∈ ℝ³ (rad), accurate for small angles (atan2, not acos) and
/// near π.
pub fn rotation_log(r: &Matrix3<f64>) -> Vector3<f64> {
    let w = 0.5 * Vector3::new(r[(2, 1)] - r[(1, 2)], r[(0, 2)] - r[(2, 0)], r[(1, 0)] - r[(0, 1)]);
    let sin = w.norm();
    let cos = 0.5 * (r.trace() - 1.0);
    let theta = sin.atan2(cos);
    if theta < 1e-4 {
        // θ/sin θ = 1 + θ²/6 + …
        return w * (1.0 + theta * theta / 6.0);
    }
    if cos > -0.99 {
        return w * (theta / sin);
    }
    // Near π: the axis from the symmetric part, n nᵀ = (R + Rᵀ − 2 cos I) / (2 (1 − cos)).
    let m = (r + r.transpose() - Matrix3::identity() * (2.0 * cos)) / (2.0 * (1.0 - cos));
    let i = (0..3).max_by(|&a, &b| m[(a, a)].total_cmp(&m[(b, b)])).unwrap_or(0);
    let mut n = m.column(i).into_owned() / m[(i, i)].max(f64::MIN_POSITIVE).sqrt();
    if n.dot(&w) < 0.0 {
        n = -n;
    }
    n.normalize() * theta
}

/// Rotation matrix exp(ω×) of a rotation vector (rad).
pub fn rotation_exp(w: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*w).into_inner()
}

/// 6-D pose error [x_d − x; log(R_d Rᵀ)].
pub fn pose_error(x_d: &Vector3<f64>, x: &Vector3<f64>, r: &Matrix3<f64>, r_d: &Matrix3<f64>) -> Vector6<f64> {
    let w = rotation_log(&(r_d * r.transpose()));
    Vector6::new(x_d.x - x.x, x_d.y - x.y, x_d.z - x.z, w.x, w.y, w.z)
}

/// J⁺ = Jᵀ (J Jᵀ)⁻¹ and √det(J Jᵀ), or `None` at a singularity.
pub fn pseudo_inverse<const M: usize>(j: &SMatrix<f64, 6, M>) -> Option<(SMatrix<f64, M, 6>, f64)> {
    let jjt = j * j.transpose();
    let chol = jjt.cholesky()?;
    let det = chol.l().diagonal().product();
    Some((j.transpose() * chol.inverse(), det))
}

/// Newton on the 6-D pose error at r_A with orientation `r_d`, to 1e−12 (`params` resolved:
/// [`PathParams::resolve`]).
pub fn refine_initial<const M: usize, K: ArmKinematics<M>>(
    params: &PathParams,
    r_d: &Matrix3<f64>,
    kin: &mut K,
) -> Result<SVector<f64, M>, PlanError> {
    let mut q = SVector::<f64, M>::from_fn(|i, _| params.q0_rad[i]);
    let x_d = Vector3::from(params.start_m);
    let mut err = f64::INFINITY;
    for it in 0..50 {
        let (x, r, j) = kin.ee_kinematics(&q);
        let e = pose_error(&x_d, &x, &r, r_d);
        err = e.norm();
        if err < 1e-12 {
            return Ok(q);
        }
        let (jp, _) = pseudo_inverse(&j).ok_or(PlanError::Singular { t_s: 0.0 })?;
        q += jp * e;
        if it > 40 {
            break;
        }
    }
    Err(PlanError::InitialPose { error: err, iterations: 50 })
}

/// The CLIK right-hand side f(t, q) and the pose error at (t, q).
fn clik_rate<const M: usize, K: ArmKinematics<M>>(
    params: &PathParams,
    r_d: &Matrix3<f64>,
    kin: &mut K,
    q0: &SVector<f64, M>,
    t: f64,
    q: &SVector<f64, M>,
) -> Result<(SVector<f64, M>, Vector6<f64>, f64), PlanError> {
    let (x_d, xd_dot, _) = params.ee_point(t);
    let (x, r, j) = kin.ee_kinematics(q);
    let e = pose_error(&x_d, &x, &r, r_d);
    if !(e.norm() < 1e-4) {
        return Err(PlanError::LostTrack { t_s: t, error: e.norm() });
    }
    let (jp, manip) = pseudo_inverse(&j).ok_or(PlanError::Singular { t_s: t })?;
    let ff = Vector6::new(xd_dot.x, xd_dot.y, xd_dot.z, 0.0, 0.0, 0.0);
    let null = SMatrix::<f64, M, M>::identity() - jp * j;
    Ok((jp * (ff + e * params.k_e) + null * ((q0 - q) * params.k0), e, manip))
}

/// Plan the joint path by CLIK, tabulated at `step_s / 2` over `duration_s` (at least
/// move + hold; the end effector holds r_B after the move).
pub fn plan_joint_path<const M: usize, K: ArmKinematics<M>>(
    params: &PathParams,
    kin: &mut K,
    step_s: f64,
    duration_s: f64,
) -> Result<JointPlan<M>, PlanError> {
    let (params, r_d) = params.resolve(kin);
    let (params, r_d) = (&params, &r_d);
    let q0 = refine_initial(params, r_d, kin)?;
    let dt = 0.5 * step_s;
    let n = (duration_s.max(params.duration_s()) / dt).round() as usize;
    let mut plan = JointPlan {
        dt,
        q: Vec::with_capacity(n + 1),
        v: Vec::with_capacity(n + 1),
        a: Vec::with_capacity(n + 1),
        max_position_error_m: 0.0,
        max_orientation_error_rad: 0.0,
        min_manipulability: f64::INFINITY,
    };
    let mut q = q0;
    // Central-difference step of the directional derivative of f.
    let delta = 1e-5;
    for k in 0..=n {
        let t = k as f64 * dt;
        let (v, e, manip) = clik_rate(params, r_d, kin, &q0, t, &q)?;
        let (fp, _, _) = clik_rate(params, r_d, kin, &q0, t + delta, &(q + v * delta))?;
        let (fm, _, _) = clik_rate(params, r_d, kin, &q0, t - delta, &(q - v * delta))?;
        plan.max_position_error_m = plan.max_position_error_m.max(e.fixed_rows::<3>(0).norm());
        plan.max_orientation_error_rad = plan.max_orientation_error_rad.max(e.fixed_rows::<3>(3).norm());
        plan.min_manipulability = plan.min_manipulability.min(manip);
        plan.q.push(q);
        plan.v.push(v);
        plan.a.push((fp - fm) / (2.0 * delta));
        if k == n {
            break;
        }
        // RK4 step of the CLIK ODE.
        let k1 = v;
        let k2 = clik_rate(params, r_d, kin, &q0, t + 0.5 * dt, &(q + k1 * (0.5 * dt)))?.0;
        let k3 = clik_rate(params, r_d, kin, &q0, t + 0.5 * dt, &(q + k2 * (0.5 * dt)))?.0;
        let k4 = clik_rate(params, r_d, kin, &q0, t + dt, &(q + k3 * dt))?.0;
        q += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
    }
    Ok(plan)
}

/// Standard (distal) DH forward kinematics of a revolute chain mounted at a fixed pose
/// in the world: T = T_mount Π Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i), end effector = frame M.
/// An independent check of the multibody model's kinematics and a planner on its own.
#[derive(Debug, Clone)]
pub struct DhChain<const M: usize> {
    /// Link lengths a_i (m).
    pub a: [f64; M],
    /// Twists α_i (rad).
    pub alpha: [f64; M],
    /// Offsets d_i (m).
    pub d: [f64; M],
    /// Mount position of joint 1 in the world (m); axes parallel to the world's.
    pub mount_m: Vector3<f64>,
}

impl DhChain<7> {
    /// The paper's 7-DOF arm (Table 1) on the boom at (4.0, −0.5, 0.25) m, base at the origin.
    pub fn paper_arm() -> Self {
        let deg = std::f64::consts::PI / 180.0;
        DhChain {
            a: [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0],
            alpha: [90.0 * deg, 90.0 * deg, 0.0, 0.0, 90.0 * deg, 90.0 * deg, 0.0],
            d: [0.0, 0.1, 0.0, 0.0, 0.3, 0.1, 0.0],
            mount_m: Vector3::new(4.0, -0.5, 0.25),
        }
    }
}

/// Joint axes, joint origins, end-effector position and rotation of a chain.
type ChainFrames<const M: usize> = ([Vector3<f64>; M], [Vector3<f64>; M], Vector3<f64>, Matrix3<f64>);

impl<const M: usize> DhChain<M> {
    /// Joint axes z_{i−1}, joint origins o_{i−1}, end-effector position and rotation.
    fn chain(&self, q: &SVector<f64, M>) -> ChainFrames<M> {
        let mut r = Matrix3::identity();
        let mut p = self.mount_m;
        let mut z = [Vector3::zeros(); M];
        let mut o = [Vector3::zeros(); M];
        for i in 0..M {
            z[i] = r.column(2).into_owned();
            o[i] = p;
            let (s, c) = q[i].sin_cos();
            let (sa, ca) = self.alpha[i].sin_cos();
            let ri = Matrix3::new(c, -s * ca, s * sa, s, c * ca, -c * sa, 0.0, sa, ca);
            p += r * Vector3::new(self.a[i] * c, self.a[i] * s, self.d[i]);
            r *= ri;
        }
        (z, o, p, r)
    }
}

impl<const M: usize> ArmKinematics<M> for DhChain<M> {
    fn ee_kinematics(&mut self, q: &SVector<f64, M>) -> EeKinematics<M> {
        let (z, o, p, r) = self.chain(q);
        let mut j = SMatrix::<f64, 6, M>::zeros();
        for i in 0..M {
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&z[i].cross(&(p - o[i])));
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z[i]);
        }
        (p, r, j)
    }
}

/// The space robot's planner: the paper's path on the multibody model (an inherent impl kept
/// beside the planner, so that `model/` does not depend on `sim/`).
impl SpaceRobot {
    /// The joint reference of the end-effector path by CLIK on this (nominal) model with
    /// the base at its desired pose over `duration_s`. Nodes every m·dt_s/2, the largest
    /// such spacing not above [`MAX_NODE_SPACING_S`] (quintic Hermite between nodes), so
    /// that a fine scenario step does not multiply the table's size.
    pub fn plan(&self, path: &PathParams, dt_s: f64, duration_s: f64) -> Result<TabulatedReference<NV>, PlanError> {
        let mut kin = self.clone();
        let plan = plan_joint_path::<7, _>(path, &mut kin, node_spacing(dt_s), duration_s)?;
        Ok(TabulatedReference::from_joint_plan(&plan, &self.base_ref()))
    }

    /// Free-floating plan: CLIK through the generalized Jacobian J* with the base drifting
    /// at zero momentum, q̇_m = J*⁺ (ẋ_d + K_e e) + (I − J*⁺J*) k0 (q0 − q_m), base rates
    /// W_b q̇_m; the whole configuration is integrated (RK4 at `dt_s / 2`) and tabulated,
    /// so the reference's base part is the base motion the arm's plan induces.
    pub fn plan_free_floating(
        &self,
        path: &PathParams,
        dt_s: f64,
        duration_s: f64,
    ) -> Result<TabulatedReference<NV>, PlanError> {
        let mut robot = self.clone();
        let (path, r_d) = path.resolve::<7, _>(&mut robot);
        let (path, r_d) = (&path, &r_d);
        let q0_m = refine_initial::<7, _>(path, r_d, &mut robot)?;
        let mut q = robot.config_with_joints(q0_m.as_slice());
        let h = 0.5 * dt_s;
        let n = (duration_s.max(path.duration_s()) / h).round() as usize;
        let rate =
            |robot: &mut SpaceRobot, t: f64, q: &[f64; NQ]| -> Result<(SVector<f64, NV>, [f64; NQ]), PlanError> {
                let (x_d, xd_dot, _) = path.ee_point(t);
                let (x, r) = robot.ee_pose(q);
                let e = pose_error(&x_d, &x, &r, r_d);
                if !(e.norm() < MAX_PLAN_ERROR) {
                    return Err(PlanError::LostTrack { t_s: t, error: e.norm() });
                }
                let js = robot.generalized_jacobian(q);
                let (jp, _) = pseudo_inverse(&js).ok_or(PlanError::Singular { t_s: t })?;
                let ff = nalgebra::Vector6::new(xd_dot.x, xd_dot.y, xd_dot.z, 0.0, 0.0, 0.0);
                let qm = SVector::<f64, 7>::from_fn(|i, _| q[7 + i]);
                let null = SMatrix::<f64, 7, 7>::identity() - jp * js;
                let vm = jp * (ff + e * path.k_e) + null * ((q0_m - qm) * path.k0);
                let hm = robot.mass_matrix(q);
                let v = full_map(&base_map(&hm)) * vm;
                let mut dq = [0.0; NQ];
                robot.config_rate(q, &v, &mut dq);
                Ok((v, dq))
            };
        let add = |q: &[f64; NQ], dq: &[f64; NQ], s: f64| -> [f64; NQ] { std::array::from_fn(|i| q[i] + s * dq[i]) };
        let (mut qs, mut vs, mut acc) =
            (Vec::with_capacity(NQ * (n + 1)), Vec::with_capacity(n + 1), Vec::with_capacity(n + 1));
        let delta = 1e-5;
        for k in 0..=n {
            let t = k as f64 * h;
            let (v, dq) = rate(&mut robot, t, &q)?;
            let mut qp = add(&q, &dq, delta);
            let mut qm = add(&q, &dq, -delta);
            robot.normalize(&mut qp);
            robot.normalize(&mut qm);
            let (vp, _) = rate(&mut robot, t + delta, &qp)?;
            let (vm, _) = rate(&mut robot, t - delta, &qm)?;
            qs.extend_from_slice(&q);
            vs.push(v);
            acc.push((vp - vm) / (2.0 * delta));
            if k == n {
                break;
            }
            let k1 = dq;
            let k2 = rate(&mut robot, t + 0.5 * h, &add(&q, &k1, 0.5 * h))?.1;
            let k3 = rate(&mut robot, t + 0.5 * h, &add(&q, &k2, 0.5 * h))?.1;
            let k4 = rate(&mut robot, t + h, &add(&q, &k3, h))?.1;
            q = std::array::from_fn(|i| q[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
            robot.normalize(&mut q);
        }
        Ok(TabulatedReference::new(h, NQ, NQ, qs, vs, acc))
    }
}

/// A plant whose end-effector path can be planned: its joint reference by CLIK.
pub trait PathPlanner<const N: usize> {
    /// The reference of `path` over `duration_s`, for a closed loop of step `dt_s`.
    fn plan_path(&self, path: &PathParams, dt_s: f64, duration_s: f64) -> Result<TabulatedReference<N>, PlanError>;
}

impl PathPlanner<NV> for SpaceRobot {
    fn plan_path(&self, path: &PathParams, dt_s: f64, duration_s: f64) -> Result<TabulatedReference<NV>, PlanError> {
        self.plan(path, dt_s, duration_s)
    }
}

impl<const N: usize> PathPlanner<N> for FixedArm<N> {
    /// CLIK on this (nominal) arm, nodes as [`SpaceRobot::plan`]'s.
    fn plan_path(&self, path: &PathParams, dt_s: f64, duration_s: f64) -> Result<TabulatedReference<N>, PlanError> {
        let mut kin = self.clone();
        let plan = plan_joint_path::<N, _>(path, &mut kin, node_spacing(dt_s), duration_s)?;
        Ok(TabulatedReference::from_joint_plan(&plan, &[]))
    }
}

/// The arm's kinematics (fixed base).
impl<const N: usize> ArmKinematics<N> for FixedArm<N> {
    fn ee_kinematics(&mut self, q: &SVector<f64, N>) -> EeKinematics<N> {
        let (p, r) = FixedArm::ee_pose(self, q.as_slice());
        (p, r, FixedArm::ee_jacobian(self, q.as_slice()))
    }
}

/// The step of a plan for a closed loop of step `dt_s`: m·dt_s, the largest such that the
/// nodes (every m·dt_s/2) are at most [`MAX_NODE_SPACING_S`] apart.
fn node_spacing(dt_s: f64) -> f64 {
    let half = 0.5 * dt_s;
    let m = ((MAX_NODE_SPACING_S / half * (1.0 + 1e-9)).floor() as usize).max(1);
    2.0 * half * m as f64
}

/// Largest node spacing of a planned reference table (s).
pub const MAX_NODE_SPACING_S: f64 = 1e-3;

/// A plan whose pose error exceeds this (m, rad) has met a singularity.
const MAX_PLAN_ERROR: f64 = 1e-4;

/// The arm's kinematics with the base held at its desired pose (for the planner).
impl ArmKinematics<7> for SpaceRobot {
    fn ee_kinematics(&mut self, q: &SVector<f64, 7>) -> EeKinematics<7> {
        let qs = self.config_with_joints(q.as_slice());
        let (p, r, j) = SpaceRobot::ee_kinematics(self, &qs);
        (p, r, j.fixed_columns::<7>(6).into_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::space_robot::SpaceRobotMode;

    #[test]
    fn rotation_log_inverts_exp() {
        for w in [
            Vector3::new(1e-9, -2e-9, 3e-10),
            Vector3::new(0.3, -0.2, 0.9),
            Vector3::new(0.0, 3.1, 0.02),
            Vector3::new(-1.0, 1.0, 1.0).normalize() * (std::f64::consts::PI - 1e-5),
        ] {
            let back = rotation_log(&rotation_exp(&w));
            assert!(
                (back - w).norm() < 1e-12 * w.norm().max(1.0) + 1e-7 * (w.norm() > 3.0) as u8 as f64,
                "{w:?} → {back:?}"
            );
        }
    }

    #[test]
    fn path_params_defaults_and_validation() {
        let p: PathParams = toml::from_str("k_e = 20.0").unwrap();
        assert_eq!(p.k_e, 20.0);
        assert_eq!(p.q0_rad.len(), 7);
        assert_eq!(p.duration_s(), 15.0);
        p.validate("scenario.reference", 7).unwrap();
        assert!(toml::from_str::<PathParams>("ke = 20.0").is_err());
        let bad = PathParams { move_s: 0.0, ..Default::default() };
        assert_eq!(bad.validate("r", 7).unwrap_err().key, "r.move_s");
        assert_eq!(PathParams::default().validate("r", 6).unwrap_err().key, "r.q0_rad");
    }

    #[test]
    fn rest_reference_is_constant() {
        let r = Rest { q: vec![0.1, 0.2] };
        let mut out = RefPoint::<2>::at_rest(vec![]);
        Reference::<2>::at(&r, 3.0, &mut out);
        assert_eq!(out.q, vec![0.1, 0.2]);
        assert_eq!(out.v, SVector::<f64, 2>::zeros());
    }

    #[test]
    fn quintic_law_derivatives() {
        let p = PathParams::default();
        let h = 1e-5;
        for &t in &[0.5, 3.0, 7.7, 9.9] {
            let (x0, v0, a0) = p.ee_point(t);
            let (xp, vp, _) = p.ee_point(t + h);
            let (xm, vm, _) = p.ee_point(t - h);
            assert!(((xp - xm) / (2.0 * h) - v0).norm() < 1e-8);
            assert!(((vp - vm) / (2.0 * h) - a0).norm() < 1e-8);
            let _ = x0;
        }
        assert_eq!(p.ee_point(12.0).0, Vector3::new(5.0, -2.0, 1.0));
        assert_eq!(p.ee_point(0.0).1, Vector3::zeros());
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut arm = DhChain::paper_arm();
        let q = SVector::<f64, 7>::from_column_slice(&PathParams::default().q0_rad);
        let (p0, r0, j) = arm.ee_kinematics(&q);
        let h = 1e-6;
        for i in 0..7 {
            let mut qp = q;
            qp[i] += h;
            let (p, r, _) = arm.ee_kinematics(&qp);
            let dp = (p - p0) / h;
            let w = rotation_log(&(r * r0.transpose())) / h;
            assert!((dp - j.fixed_view::<3, 1>(0, i)).norm() < 1e-5);
            assert!((w - j.fixed_view::<3, 1>(3, i)).norm() < 1e-5);
        }
    }

    #[test]
    fn clik_tracks_the_planned_pose() {
        let p = PathParams::default();
        let mut arm = DhChain::paper_arm();
        let plan = plan_joint_path::<7, _>(&p, &mut arm, 1e-3, 0.0).unwrap();
        eprintln!(
            "CLIK plan: {} nodes, max position error {:.2e} m, max orientation error {:.2e} rad, min manipulability {:.3}",
            plan.len(),
            plan.max_position_error_m,
            plan.max_orientation_error_rad,
            plan.min_manipulability
        );
        assert!(plan.max_position_error_m < 1e-6 && plan.max_orientation_error_rad < 1e-6);
        assert!(plan.min_manipulability > 1.0);
        // The final pose: r_B.
        let (x, _, _) = arm.ee_kinematics(plan.q.last().unwrap());
        assert!((x - Vector3::new(5.0, -2.0, 1.0)).norm() < 1e-6);
        // Velocities and accelerations against finite differences of the positions.
        let dt = plan.dt;
        let (mut ev, mut ea, mut vmax, mut amax) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for k in 1..plan.len() - 1 {
            let fd_v = (plan.q[k + 1] - plan.q[k - 1]) / (2.0 * dt);
            let fd_a = (plan.v[k + 1] - plan.v[k - 1]) / (2.0 * dt);
            ev = ev.max((fd_v - plan.v[k]).amax());
            ea = ea.max((fd_a - plan.a[k]).amax());
            vmax = vmax.max(plan.v[k].amax());
            amax = amax.max(plan.a[k].amax());
        }
        eprintln!("max |q̇| {vmax:.3} rad/s, |FD − q̇| {ev:.2e}; max |q̈| {amax:.3} rad/s², |FD − q̈| {ea:.2e}");
        assert!(ev < 1e-6 * vmax.max(1.0) && ea < 1e-4 * amax.max(1.0));
        // The hold: the end effector is at rest; the joints still drift in the null space
        // (k0 pulls towards q0 with a 1 s time constant).
        let q_end = plan.q.last().unwrap();
        let ee_rate = arm.ee_kinematics(q_end).2 * plan.v.last().unwrap();
        eprintln!(
            "at t = 15 s: |J q̇| {:.2e}, max |q̇| {:.2e} rad/s (null-space drift)",
            ee_rate.norm(),
            plan.v.last().unwrap().amax()
        );
        assert!(ee_rate.norm() < 1e-9);
    }

    /// Quintic Hermite reproduces a smooth signal between coarse nodes, with consistent
    /// derivatives.
    #[test]
    fn quintic_interpolation_of_a_sine() {
        let dt = 1e-2;
        let n = 200;
        let q: Vec<f64> = (0..n).flat_map(|k| [0.3, (k as f64 * dt).sin()]).collect();
        let v: Vec<SVector<f64, 1>> = (0..n).map(|k| SVector::<f64, 1>::new((k as f64 * dt).cos())).collect();
        let a: Vec<SVector<f64, 1>> = (0..n).map(|k| SVector::<f64, 1>::new(-(k as f64 * dt).sin())).collect();
        let table = TabulatedReference::<1>::new(dt, 2, 1, q, v, a);
        let mut out = RefPoint::<1>::at_rest(vec![]);
        let (mut eq, mut ev, mut ea) = (0.0f64, 0.0f64, 0.0f64);
        for m in 0..1000 {
            let t = 0.0013 + m as f64 * 0.00191;
            table.at(t, &mut out);
            assert_eq!(out.q[0], 0.3);
            eq = eq.max((out.q[1] - t.sin()).abs());
            ev = ev.max((out.v[0] - t.cos()).abs());
            ea = ea.max((out.a[0] + t.sin()).abs());
        }
        eprintln!("quintic Hermite at dt = 1e-2: |q| {eq:.1e}, |q̇| {ev:.1e}, |q̈| {ea:.1e}");
        assert!(eq < 1e-14 && ev < 1e-12 && ea < 1e-9, "{eq:e} {ev:e} {ea:e}");
    }

    #[test]
    fn tabulated_reference_hits_nodes_and_interpolates() {
        let p = PathParams { move_s: 2.0, hold_s: 0.5, ..Default::default() };
        let mut arm = DhChain::paper_arm();
        let plan = plan_joint_path::<7, _>(&p, &mut arm, 1e-3, 0.0).unwrap();
        let base = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let table = TabulatedReference::<13>::from_joint_plan(&plan, &base);
        let mut out = RefPoint::<13>::at_rest(vec![]);
        // Half-step node at t = 0.3005 s (k = 601).
        table.at(601.0 * 5e-4, &mut out);
        assert_eq!(out.q.len(), 14);
        assert_eq!(&out.q[7..], plan.q[601].as_slice());
        assert_eq!(out.v.fixed_rows::<7>(6).into_owned(), plan.v[601]);
        assert_eq!(out.v.fixed_rows::<6>(0).into_owned(), SVector::<f64, 6>::zeros());
        // Between nodes: close to the neighbours' average.
        table.at(601.25 * 5e-4, &mut out);
        let mid = (plan.q[601] * 0.75 + plan.q[602] * 0.25) - SVector::<f64, 7>::from_column_slice(&out.q[7..]);
        assert!(mid.amax() < 1e-6);
        // Beyond the end: held.
        table.at(100.0, &mut out);
        assert_eq!(&out.q[7..], plan.q.last().unwrap().as_slice());
    }

    #[test]
    fn kinematics_match_the_dh_chain() {
        let mut robot = SpaceRobot::paper(SpaceRobotMode::FreeFlying);
        let mut dh = DhChain::paper_arm();
        let q = SVector::<f64, 7>::from_column_slice(&PathParams::default().q0_rad);
        let (p1, r1, j1) = ArmKinematics::ee_kinematics(&mut robot, &q);
        let (p2, r2, j2) = dh.ee_kinematics(&q);
        assert!((p1 - p2).norm() < 1e-12 && (r1 - r2).norm() < 1e-12, "{p1:?} vs {p2:?}");
        assert!((j1 - j2).norm() < 1e-12);
    }

    #[test]
    fn planner_on_the_multibody_model() {
        let mut robot = SpaceRobot::paper(SpaceRobotMode::FreeFlying);
        let plan = plan_joint_path::<7, _>(&PathParams::default(), &mut robot, 1e-3, 15.0).unwrap();
        assert!(plan.max_position_error_m < 1e-6 && plan.max_orientation_error_rad < 1e-6);
        assert!(plan.min_manipulability > 2.0, "{}", plan.min_manipulability);
    }
}
