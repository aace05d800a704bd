//! Recursive rigid-body algorithms on a [`MultibodyModel`], allocation-free,
//! writing into a preallocated [`MultibodyData`].
//!
//! Internally body velocities are spatial vectors in body coordinates
//! (Featherstone 2008, ch. 5–7; Carpentier et al. 2019, Pinocchio). The
//! floating root's own coordinates are converted at the boundary: with
//! `T = blockdiag(Rᵀ, Rᵀ, I)` the body-frame base twist is `v_b = T v`, so
//! `M = Tᵀ M_b T`, `τ = Tᵀ τ_b`, and the base's body-frame spatial
//! acceleration is `T v̇ + Ṫ v = (Rᵀ p̈ − ω_b × Rᵀ ṗ, Rᵀ ω̇)`.
//!
//! * `crba`: composite-rigid-body algorithm, `M(q)`.
//! * `rnea`: recursive Newton–Euler, `τ = M(q) v̇ + h(q, v)`; `bias_forces` = `h = C v`.
//! * `mass_coriolis_product`: `M(q) a + C(q, v) w` for any `w`, `C` the matrix below,
//!   in one RNEA-like pass (no matrix is formed; RNEA's τ when `w = v`).
//! * `aba`: articulated-body algorithm, `v̇ = M⁻¹ (τ − h)`.
//! * `coriolis_matrix`: `C(q, v) = Σ_k J_kᵀ (I_k J̇_k + B_k J_k)` with world-frame
//!   body Jacobians `J_k` and `B_k = ½ (v_k ×* I_k − I_k v_k × + (I_k v_k) ×̄*)`,
//!   where `(f ×̄*) m = m ×* f` (Echeandia & Wensing 2021, eq. 18–22; the
//!   construction of Pinocchio's `computeCoriolisMatrix`). Then `C v = h`
//!   and `Ṁ − 2C` is skew-symmetric because `B_k + B_kᵀ = İ_k`.
//! * frame Jacobian (world-aligned, `[linear; angular]`, linear = velocity of the
//!   frame origin), centre of mass, momentum, kinetic energy.

use crate::math::sin_cos;
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};

use super::spatial::{Force, Inertia, InertiaOrigin, Motion, Se3, SymInertia6, skew};
use super::tree::{FrameId, JointKind, MultibodyModel};

/// Preallocated workspace for the algorithms of one model.
#[derive(Clone, Debug)]
pub struct MultibodyData {
    /// Body pose in its parent body frame.
    pub li_m: Vec<Se3>,
    /// Body pose in the world.
    pub o_m: Vec<Se3>,
    /// Body twist, body coordinates.
    pub v: Vec<Motion>,
    /// Body spatial acceleration, body coordinates.
    pub a: Vec<Motion>,
    /// Body force (RNEA), body coordinates.
    pub f: Vec<Force>,
    /// Body twist for the second velocity `w` of `mass_coriolis_product`, body coordinates.
    vw: Vec<Motion>,
    /// Composite inertias (CRBA), world frame at the world origin.
    pub ycrb: Vec<InertiaOrigin>,
    /// Joint motion subspace (1-DOF joints), world frame at the world origin.
    s_w: Vec<Motion>,
    /// Joint-space inertia matrix M (nv × nv).
    pub mass_matrix: DMatrix<f64>,
    /// Output of `rnea` / `bias_forces` (nv).
    pub tau: DVector<f64>,
    /// Output of `aba` (nv).
    pub ddq: DVector<f64>,
    /// Output of `coriolis_matrix` (nv × nv).
    pub coriolis: DMatrix<f64>,
    // ABA
    ia: Vec<SymInertia6>,
    pa: Vec<Force>,
    c: Vec<Motion>,
    u_force: Vec<Force>,
    d_inv: Vec<f64>,
    u: Vec<f64>,
    // Coriolis
    ov: Vec<Motion>,
    oi: Vec<Matrix6<f64>>,
    ob: Vec<Matrix6<f64>>,
    /// World-frame motion subspace columns (6 × nv), spatial at the world origin.
    pub(crate) s_world: DMatrix<f64>,
    pub(crate) ds_world: DMatrix<f64>,
    /// Frame Jacobian workspace (6 × nv).
    pub(crate) jac: DMatrix<f64>,
    /// H_bb⁻¹ H_bm workspace (6 × n_joints).
    pub(crate) hbb_inv_hbm: DMatrix<f64>,
    /// Generalized inertia H* (n_joints × n_joints).
    pub generalized_inertia: DMatrix<f64>,
    /// Generalized Jacobian J* (6 × n_joints).
    pub generalized_jacobian: DMatrix<f64>,
}

impl MultibodyData {
    /// Workspace sized for `model`.
    pub fn new(model: &MultibodyModel) -> Self {
        let nb = model.bodies.len();
        let nv = model.nv;
        let nj = model.n_joints();
        MultibodyData {
            li_m: vec![Se3::IDENTITY; nb],
            o_m: vec![Se3::IDENTITY; nb],
            v: vec![Motion::ZERO; nb],
            a: vec![Motion::ZERO; nb],
            f: vec![Force::ZERO; nb],
            vw: vec![Motion::ZERO; nb],
            ycrb: vec![InertiaOrigin::from_inertia(&Inertia::ZERO); nb],
            s_w: vec![Motion::ZERO; nb],
            mass_matrix: DMatrix::zeros(nv, nv),
            tau: DVector::zeros(nv),
            ddq: DVector::zeros(nv),
            coriolis: DMatrix::zeros(nv, nv),
            ia: vec![SymInertia6::default(); nb],
            pa: vec![Force::ZERO; nb],
            c: vec![Motion::ZERO; nb],
            u_force: vec![Force::ZERO; nb],
            d_inv: vec![0.0; nb],
            u: vec![0.0; nb],
            ov: vec![Motion::ZERO; nb],
            oi: vec![Matrix6::zeros(); nb],
            ob: vec![Matrix6::zeros(); nb],
            s_world: DMatrix::zeros(6, nv),
            ds_world: DMatrix::zeros(6, nv),
            jac: DMatrix::zeros(6, nv),
            hbb_inv_hbm: DMatrix::zeros(6, nj),
            generalized_inertia: DMatrix::zeros(nj, nj),
            generalized_jacobian: DMatrix::zeros(6, nj),
        }
    }
}

/// Pose of body `i` in its parent for configuration `q`.
#[inline(always)]
fn joint_transform(model: &MultibodyModel, i: usize, q: &[f64]) -> Se3 {
    let b = &model.bodies[i];
    match b.joint {
        JointKind::Revolute { axis } => {
            if axis.x == 0.0 && axis.y == 0.0 && axis.z == 1.0 {
                // R · Rz(θ): only the first two columns mix
                let (s, c) = sin_cos(q[b.iq]);
                let r = &b.placement.rot;
                let c0 = r.column(0);
                let c1 = r.column(1);
                let n0 = c0 * c + c1 * s;
                let n1 = c1 * c - c0 * s;
                let rot = Matrix3::from_columns(&[n0, n1, r.column(2).into_owned()]);
                Se3 { rot, trans: b.placement.trans }
            } else {
                let r = super::spatial::axis_angle(&axis, q[b.iq]);
                Se3 { rot: b.placement.rot * r, trans: b.placement.trans }
            }
        }
        JointKind::Prismatic { axis } => {
            Se3 { rot: b.placement.rot, trans: b.placement.trans + b.placement.rot * (axis * q[b.iq]) }
        }
        JointKind::Free => Se3 {
            rot: MultibodyModel::base_rotation(&q[b.iq..b.iq + 7]),
            trans: Vector3::new(q[b.iq], q[b.iq + 1], q[b.iq + 2]),
        },
    }
}

#[inline(always)]
fn check_sizes(model: &MultibodyModel, q: &[f64], vs: &[&[f64]]) {
    assert_eq!(q.len(), model.nq, "q has length {} but the model has nq = {}", q.len(), model.nq);
    for v in vs {
        assert_eq!(v.len(), model.nv, "velocity-sized input has length {} but nv = {}", v.len(), model.nv);
    }
}

/// Fixed point about which world-frame spatial quantities are taken: the
/// current base position when floating (so that precision does not degrade
/// when the base is far from the world origin), else the world origin.
#[inline(always)]
fn reference_point(model: &MultibodyModel, q: &[f64]) -> Vector3<f64> {
    if model.is_floating() { Vector3::new(q[0], q[1], q[2]) } else { Vector3::zeros() }
}

/// Body poses `data.li_m` (in parent) and `data.o_m` (in world) for `q`.
pub fn forward_kinematics(model: &MultibodyModel, data: &mut MultibodyData, q: &[f64]) {
    check_sizes(model, q, &[]);
    for i in 0..model.bodies.len() {
        let x = joint_transform(model, i, q);
        data.li_m[i] = x;
        data.o_m[i] = match model.bodies[i].parent {
            Some(p) => data.o_m[p].compose(&x),
            None => x,
        };
    }
}

/// World pose of a frame, from `data.o_m` as left by [`forward_kinematics`]
/// or by `crba`, `frame_jacobian`, `coriolis_matrix`, `center_of_mass`,
/// `momentum`, `generalized_jacobian` (not by `rnea`, `bias_forces`, `aba`,
/// `kinetic_energy`, which only update parent-relative poses).
pub fn frame_pose(model: &MultibodyModel, data: &MultibodyData, frame: FrameId) -> Isometry3<f64> {
    let x = frame_se3(model, data, frame);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(x.rot));
    Isometry3::from_parts(Translation3::from(x.trans), rot)
}

/// World pose of a frame as an [`Se3`].
pub fn frame_se3(model: &MultibodyModel, data: &MultibodyData, frame: FrameId) -> Se3 {
    let f = &model.frames[frame.0];
    match f.body {
        Some(b) => data.o_m[b].compose(&f.placement),
        None => f.placement,
    }
}

/// Frame Jacobian (6 × nv) into `out`: world-aligned axes, rows
/// `[linear; angular]`, linear = velocity of the frame origin.
pub fn frame_jacobian(
    model: &MultibodyModel,
    data: &mut MultibodyData,
    q: &[f64],
    frame: FrameId,
    out: &mut DMatrix<f64>,
) {
    forward_kinematics(model, data, q);
    fill_frame_jacobian(model, &data.o_m, frame, out);
}

/// Frame Jacobian from body poses `o_m` (see [`frame_jacobian`]).
pub(crate) fn fill_frame_jacobian(model: &MultibodyModel, o_m: &[Se3], frame: FrameId, out: &mut DMatrix<f64>) {
    assert_eq!(out.shape(), (6, model.nv), "Jacobian output must be 6 × nv");
    out.fill(0.0);
    let f = &model.frames[frame.0];
    let pf = match f.body {
        Some(b) => o_m[b].compose(&f.placement),
        None => f.placement,
    }
    .trans;
    let mut body = model.frames[frame.0].body;
    while let Some(i) = body {
        let b = &model.bodies[i];
        let om = &o_m[i];
        match b.joint {
            JointKind::Revolute { axis } => {
                let aw = om.rot * axis;
                let lin = aw.cross(&(pf - om.trans));
                for k in 0..3 {
                    out[(k, b.iv)] = lin[k];
                    out[(k + 3, b.iv)] = aw[k];
                }
            }
            JointKind::Prismatic { axis } => {
                let aw = om.rot * axis;
                for k in 0..3 {
                    out[(k, b.iv)] = aw[k];
                }
            }
            JointKind::Free => {
                let r = pf - om.trans;
                // v_f = ṗ + ω × r = ṗ − [r]× ω
                let sr = skew(&r);
                for k in 0..3 {
                    out[(k, b.iv + k)] = 1.0;
                    out[(k + 3, b.iv + 3 + k)] = 1.0;
                    for l in 0..3 {
                        out[(k, b.iv + 3 + l)] = -sr[(k, l)];
                    }
                }
            }
        }
        body = b.parent;
    }
}

/// Body twist of the free root in body coordinates from our `v`: `T v`.
#[inline(always)]
fn free_root_velocity(rot: &Matrix3<f64>, v: &[f64]) -> Motion {
    let lin = rot.tr_mul(&Vector3::new(v[0], v[1], v[2]));
    let ang = rot.tr_mul(&Vector3::new(v[3], v[4], v[5]));
    Motion { lin, ang }
}

/// Inverse dynamics (RNEA): `τ = M(q) a + h(q, v)` into `data.tau` (no gravity).
pub fn rnea<'a>(
    model: &MultibodyModel,
    data: &'a mut MultibodyData,
    q: &[f64],
    v: &[f64],
    a: &[f64],
) -> &'a DVector<f64> {
    check_sizes(model, q, &[v, a]);
    rnea_impl(model, data, q, v, None, Some(a));
    &data.tau
}

/// Bias forces `h(q, v) = C(q, v) v` (RNEA with zero acceleration) into `data.tau`.
pub fn bias_forces<'a>(model: &MultibodyModel, data: &'a mut MultibodyData, q: &[f64], v: &[f64]) -> &'a DVector<f64> {
    check_sizes(model, q, &[v]);
    rnea_impl(model, data, q, v, None, None);
    &data.tau
}

/// `M(q) a + C(q, v) w` into `data.tau`, with `C` the Coriolis matrix of
/// [`coriolis_matrix`] (`Ṁ − 2C` skew-symmetric), in one pass and without forming
/// either matrix.
///
/// `C(q, v) w = Σ_k J_kᵀ (I_k J̇_k w + B_k J_k w)` (Echeandia & Wensing 2021, eq. 18–22)
/// is evaluated as the RNEA evaluates `C v`: in body coordinates, body `k`'s twist
/// `u_k = J_k w` and `J̇_k w` recurse outwards (`J̇_k w = X_k J̇_{λ(k)} w + v_k × S_k w_k`,
/// `v_k × ·` the derivative of the world-frame motion subspace), the body force
/// `f_k = I_k (a_k − ½ v_k × u_k) + ½ (v_k ×* I_k u_k + u_k ×* I_k v_k)` (that is,
/// `I_k a_k + B_k u_k`, `a_k` including `J_k a`) accumulates inwards and is projected
/// on the joint axes. For `w = v` it is [`rnea`]'s τ, to rounding.
pub fn mass_coriolis_product<'a>(
    model: &MultibodyModel,
    data: &'a mut MultibodyData,
    q: &[f64],
    v: &[f64],
    a: &[f64],
    w: &[f64],
) -> &'a DVector<f64> {
    check_sizes(model, q, &[v, a, w]);
    rnea_impl(model, data, q, v, Some(w), Some(a));
    &data.tau
}

/// Velocity-product part of the free root's body acceleration for a second velocity
/// with body twist `u`: `J̇_root w = (v_lin × u_ang, 0)` in body coordinates (the
/// world-aligned root columns `(p × e_k, e_k)` change at `(ṗ × e_k, 0)`); `Ṫ v` for `u = v`.
#[inline(always)]
fn free_root_bias(v: &Motion, u: &Motion) -> Motion {
    Motion { lin: v.lin.cross(&u.ang), ang: Vector3::zeros() }
}

/// The RNEA's passes: `M(q) a + C(q, v) w` with `w = v` when `w` is `None` (the plain
/// RNEA) and `a = 0` when `a` is `None`.
#[inline(always)]
fn rnea_impl(
    model: &MultibodyModel,
    data: &mut MultibodyData,
    q: &[f64],
    v: &[f64],
    w: Option<&[f64]>,
    a: Option<&[f64]>,
) {
    let nb = model.bodies.len();
    for i in 0..nb {
        let b = &model.bodies[i];
        let x = joint_transform(model, i, q);
        data.li_m[i] = x;
        let (vi, ui, ai) = match b.joint {
            JointKind::Free => {
                let vb = free_root_velocity(&x.rot, &v[b.iv..b.iv + 6]);
                let ub = w.map_or(vb, |w| free_root_velocity(&x.rot, &w[b.iv..b.iv + 6]));
                let mut ab = free_root_bias(&vb, &ub);
                if let Some(a) = a {
                    ab.lin += x.rot.tr_mul(&Vector3::new(a[b.iv], a[b.iv + 1], a[b.iv + 2]));
                    ab.ang += x.rot.tr_mul(&Vector3::new(a[b.iv + 3], a[b.iv + 4], a[b.iv + 5]));
                }
                (vb, ub, ab)
            }
            JointKind::Revolute { axis } | JointKind::Prismatic { axis } => {
                let revolute = matches!(b.joint, JointKind::Revolute { .. });
                let (vp, up, ap) = match b.parent {
                    Some(p) => (
                        x.act_inv_motion(&data.v[p]),
                        w.map_or(Motion::ZERO, |_| x.act_inv_motion(&data.vw[p])),
                        x.act_inv_motion(&data.a[p]),
                    ),
                    None => (Motion::ZERO, Motion::ZERO, Motion::ZERO),
                };
                let sv = axis * v[b.iv];
                let sw = w.map_or(sv, |w| axis * w[b.iv]);
                let acc = a.map_or(0.0, |a| a[b.iv]);
                let mut vi = vp;
                let mut ui = up;
                let mut ai = ap;
                if revolute {
                    vi.ang += sv;
                    ui.ang += sw;
                    ai.ang += axis * acc;
                    // v × (0, S w)
                    ai.lin += vi.lin.cross(&sw);
                    ai.ang += vi.ang.cross(&sw);
                } else {
                    vi.lin += sv;
                    ui.lin += sw;
                    ai.lin += axis * acc;
                    // v × (S w, 0)
                    ai.lin += vi.ang.cross(&sw);
                }
                (vi, if w.is_some() { ui } else { vi }, ai)
            }
        };
        data.v[i] = vi;
        data.a[i] = ai;
        let iner = &b.inertia;
        let iv = iner.act(&vi);
        data.f[i] = match w {
            None => iner.act(&ai) + vi.cross_force(&iv),
            Some(_) => {
                data.vw[i] = ui;
                // I a + B u, B u = ½ (v ×* I u − I (v × u) + u ×* I v)
                iner.act(&(ai - vi.cross(&ui) * 0.5)) + (vi.cross_force(&iner.act(&ui)) + ui.cross_force(&iv)) * 0.5
            }
        };
    }
    for i in (0..nb).rev() {
        let b = &model.bodies[i];
        let f = data.f[i];
        match b.joint {
            JointKind::Revolute { axis } => data.tau[b.iv] = axis.dot(&f.ang),
            JointKind::Prismatic { axis } => data.tau[b.iv] = axis.dot(&f.lin),
            JointKind::Free => {
                let r = &data.li_m[i].rot;
                let fl = r * f.lin;
                let fa = r * f.ang;
                for k in 0..3 {
                    data.tau[b.iv + k] = fl[k];
                    data.tau[b.iv + 3 + k] = fa[k];
                }
            }
        }
        if let Some(p) = b.parent {
            let fp = data.li_m[i].act_force(&f);
            data.f[p] += fp;
        }
    }
}

/// Joint-space inertia matrix `M(q)` (CRBA) into `data.mass_matrix`.
///
/// Composite inertias and motion subspaces in the world frame (as Pinocchio):
/// `M[j, i] = s_jᵀ I^c_i s_i` for `j` an ancestor of `i`.
pub fn crba<'a>(model: &MultibodyModel, data: &'a mut MultibodyData, q: &[f64]) -> &'a DMatrix<f64> {
    check_sizes(model, q, &[]);
    let nb = model.bodies.len();
    let p0 = reference_point(model, q);
    for i in 0..nb {
        let b = &model.bodies[i];
        let x = joint_transform(model, i, q);
        let om = match b.parent {
            Some(p) => data.o_m[p].compose(&x),
            None => x,
        };
        data.o_m[i] = om;
        // spatial quantities about the reference point p0 (world axes)
        let om_ref = Se3 { rot: om.rot, trans: om.trans - p0 };
        data.ycrb[i] = b.inertia_o.transformed(&om_ref);
        data.s_w[i] = match b.joint {
            JointKind::Revolute { axis } => {
                let aw = if axis.x == 0.0 && axis.y == 0.0 && axis.z == 1.0 {
                    om.rot.column(2).into_owned()
                } else {
                    om.rot * axis
                };
                Motion { lin: om_ref.trans.cross(&aw), ang: aw }
            }
            JointKind::Prismatic { axis } => Motion { lin: om.rot * axis, ang: Vector3::zeros() },
            JointKind::Free => Motion::ZERO,
        };
    }
    let m = &mut data.mass_matrix;
    if !model.chain {
        // branches: entries of unrelated joints are zero
        m.fill(0.0);
    }
    for i in (0..nb).rev() {
        let b = &model.bodies[i];
        let y = data.ycrb[i];
        match b.joint {
            JointKind::Revolute { .. } | JointKind::Prismatic { .. } => {
                let s = data.s_w[i];
                let f = y.act(&s);
                m[(b.iv, b.iv)] = s.dot(&f);
                let mut j = b.parent;
                while let Some(p) = j {
                    let bp = &model.bodies[p];
                    match bp.joint {
                        JointKind::Revolute { .. } | JointKind::Prismatic { .. } => {
                            let val = data.s_w[p].dot(&f);
                            m[(bp.iv, b.iv)] = val;
                            m[(b.iv, bp.iv)] = val;
                        }
                        JointKind::Free => {
                            // base columns S_b = [[I, [p]×], [0, I]]: (f, n − p × f)
                            let pb = data.o_m[p].trans - p0;
                            let n = f.ang - pb.cross(&f.lin);
                            for k in 0..3 {
                                m[(bp.iv + k, b.iv)] = f.lin[k];
                                m[(bp.iv + 3 + k, b.iv)] = n[k];
                                m[(b.iv, bp.iv + k)] = f.lin[k];
                                m[(b.iv, bp.iv + 3 + k)] = n[k];
                            }
                        }
                    }
                    j = bp.parent;
                }
            }
            JointKind::Free => {
                // composite inertia of the whole system, world axes, at the base origin
                let pb = data.o_m[i].trans - p0;
                let yb = y.transformed(&Se3 { rot: Matrix3::identity(), trans: -pb });
                let mat = yb.to_matrix();
                for c in 0..6 {
                    for rr in 0..6 {
                        m[(b.iv + rr, b.iv + c)] = mat[(rr, c)];
                    }
                }
            }
        }
        if let Some(p) = b.parent {
            data.ycrb[p].add_assign(&y);
        }
    }
    &data.mass_matrix
}

/// Forward dynamics (ABA): `v̇ = M⁻¹ (τ − h)` into `data.ddq`.
pub fn aba<'a>(
    model: &MultibodyModel,
    data: &'a mut MultibodyData,
    q: &[f64],
    v: &[f64],
    tau: &[f64],
) -> &'a DVector<f64> {
    check_sizes(model, q, &[v, tau]);
    let nb = model.bodies.len();
    let mut root_bias = Motion::ZERO;
    for i in 0..nb {
        let b = &model.bodies[i];
        let x = joint_transform(model, i, q);
        data.li_m[i] = x;
        let (vi, ci) = match b.joint {
            JointKind::Free => {
                let vb = free_root_velocity(&x.rot, &v[b.iv..b.iv + 6]);
                root_bias = free_root_bias(&vb, &vb);
                (vb, Motion::ZERO)
            }
            JointKind::Revolute { axis } | JointKind::Prismatic { axis } => {
                let vp = match b.parent {
                    Some(p) => x.act_inv_motion(&data.v[p]),
                    None => Motion::ZERO,
                };
                let w = axis * v[b.iv];
                let mut vi = vp;
                let ci = if matches!(b.joint, JointKind::Revolute { .. }) {
                    vi.ang += w;
                    Motion { lin: vi.lin.cross(&w), ang: vi.ang.cross(&w) }
                } else {
                    vi.lin += w;
                    Motion { lin: vi.ang.cross(&w), ang: Vector3::zeros() }
                };
                (vi, ci)
            }
        };
        data.v[i] = vi;
        data.c[i] = ci;
        data.ia[i] = SymInertia6::from_inertia(&b.inertia);
        data.pa[i] = vi.cross_force(&b.inertia.act(&vi));
    }
    for i in (0..nb).rev() {
        let b = &model.bodies[i];
        match b.joint {
            JointKind::Revolute { axis } | JointKind::Prismatic { axis } => {
                let revolute = matches!(b.joint, JointKind::Revolute { .. });
                let s = if revolute {
                    Motion { lin: Vector3::zeros(), ang: axis }
                } else {
                    Motion { lin: axis, ang: Vector3::zeros() }
                };
                let ia = data.ia[i];
                let uf = ia.act(&s);
                let d_inv = 1.0 / s.dot(&uf);
                let u = tau[b.iv] - s.dot(&data.pa[i]);
                data.u_force[i] = uf;
                data.d_inv[i] = d_inv;
                data.u[i] = u;
                if let Some(p) = b.parent {
                    let mut iaa = ia;
                    iaa.a -= uf.lin * uf.lin.transpose() * d_inv;
                    iaa.b -= uf.lin * uf.ang.transpose() * d_inv;
                    iaa.c -= uf.ang * uf.ang.transpose() * d_inv;
                    let pa = data.pa[i] + iaa.act(&data.c[i]) + uf * (u * d_inv);
                    let x = &data.li_m[i];
                    let t = iaa.transformed(x);
                    data.ia[p].add_assign(&t);
                    let fp = x.act_force(&pa);
                    data.pa[p] += fp;
                }
            }
            JointKind::Free => {}
        }
    }
    for i in 0..nb {
        let b = &model.bodies[i];
        match b.joint {
            JointKind::Free => {
                let r = data.li_m[i].rot;
                let tl = r.tr_mul(&Vector3::new(tau[b.iv], tau[b.iv + 1], tau[b.iv + 2]));
                let ta = r.tr_mul(&Vector3::new(tau[b.iv + 3], tau[b.iv + 4], tau[b.iv + 5]));
                let rhs = Vector6::new(tl.x, tl.y, tl.z, ta.x, ta.y, ta.z) - data.pa[i].to_vector();
                let ia = data.ia[i].to_matrix();
                let ab = match ia.cholesky() {
                    Some(ch) => ch.solve(&rhs),
                    None => Vector6::repeat(f64::NAN),
                };
                let ab = Motion::from_vector(&ab);
                data.a[i] = ab;
                // back to our coordinates: v̇ = Tᵀ (a_b − Ṫ v)
                let pdd = r * (ab.lin - root_bias.lin);
                let wd = r * ab.ang;
                for k in 0..3 {
                    data.ddq[b.iv + k] = pdd[k];
                    data.ddq[b.iv + 3 + k] = wd[k];
                }
            }
            JointKind::Revolute { axis } | JointKind::Prismatic { axis } => {
                let revolute = matches!(b.joint, JointKind::Revolute { .. });
                let mut ai = match b.parent {
                    Some(p) => data.li_m[i].act_inv_motion(&data.a[p]),
                    None => Motion::ZERO,
                };
                ai += data.c[i];
                let qdd = (data.u[i] - ai.dot(&data.u_force[i])) * data.d_inv[i];
                data.ddq[b.iv] = qdd;
                if revolute {
                    ai.ang += axis * qdd;
                } else {
                    ai.lin += axis * qdd;
                }
                data.a[i] = ai;
            }
        }
    }
    &data.ddq
}

/// 6×6 matrix of `m ×` (motion cross product), `[linear; angular]` ordering.
fn motion_cross_matrix(m: &Motion) -> Matrix6<f64> {
    let mut out = Matrix6::zeros();
    let w = skew(&m.ang);
    let v = skew(&m.lin);
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&w);
    out.fixed_view_mut::<3, 3>(0, 3).copy_from(&v);
    out.fixed_view_mut::<3, 3>(3, 3).copy_from(&w);
    out
}

/// 6×6 matrix of `m ↦ m ×* f` for fixed force `f`.
fn force_cross_bar_matrix(f: &Force) -> Matrix6<f64> {
    let mut out = Matrix6::zeros();
    let sf = skew(&f.lin);
    let sn = skew(&f.ang);
    out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-sf));
    out.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-sf));
    out.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-sn));
    out
}

/// Coriolis matrix `C(q, v)` with `C v = h` and `Ṁ − 2C` skew-symmetric, in
/// our coordinates, into `data.coriolis`. Also computes `o_m`.
pub fn coriolis_matrix<'a>(
    model: &MultibodyModel,
    data: &'a mut MultibodyData,
    q: &[f64],
    v: &[f64],
) -> &'a DMatrix<f64> {
    check_sizes(model, q, &[v]);
    let nb = model.bodies.len();
    let p0 = reference_point(model, q);
    data.s_world.fill(0.0);
    data.ds_world.fill(0.0);
    for i in 0..nb {
        let b = &model.bodies[i];
        let x = joint_transform(model, i, q);
        data.li_m[i] = x;
        let om = match b.parent {
            Some(p) => data.o_m[p].compose(&x),
            None => x,
        };
        data.o_m[i] = om;
        let om_ref = Se3 { rot: om.rot, trans: om.trans - p0 };
        let vp = match b.parent {
            Some(p) => data.ov[p],
            None => Motion::ZERO,
        };
        let ov = match b.joint {
            JointKind::Free => {
                let pd = Vector3::new(v[b.iv], v[b.iv + 1], v[b.iv + 2]);
                let w = Vector3::new(v[b.iv + 3], v[b.iv + 4], v[b.iv + 5]);
                let p = om_ref.trans;
                for k in 0..3 {
                    data.s_world[(k, b.iv + k)] = 1.0;
                    data.s_world[(3 + k, b.iv + 3 + k)] = 1.0;
                    let e = Vector3::ith(k, 1.0);
                    let pe = p.cross(&e);
                    let pde = pd.cross(&e);
                    for r in 0..3 {
                        data.s_world[(r, b.iv + 3 + k)] = pe[r];
                        data.ds_world[(r, b.iv + 3 + k)] = pde[r];
                    }
                }
                Motion { lin: pd + p.cross(&w), ang: w }
            }
            JointKind::Revolute { axis } | JointKind::Prismatic { axis } => {
                let aw = om.rot * axis;
                let s = if matches!(b.joint, JointKind::Revolute { .. }) {
                    Motion { lin: om_ref.trans.cross(&aw), ang: aw }
                } else {
                    Motion { lin: aw, ang: Vector3::zeros() }
                };
                let ov = vp + s * v[b.iv];
                let ds = ov.cross(&s);
                let (sv, dsv) = (s.to_vector(), ds.to_vector());
                for r in 0..6 {
                    data.s_world[(r, b.iv)] = sv[r];
                    data.ds_world[(r, b.iv)] = dsv[r];
                }
                ov
            }
        };
        data.ov[i] = ov;
        let iw = b.inertia.transformed(&om_ref);
        let imat = iw.to_matrix();
        let hv = iw.act(&ov);
        // B = ½ (v×* I − I v× + (I v)×̄*),  v×* = −(v×)ᵀ
        let vx = motion_cross_matrix(&ov);
        let vxi = -(vx.transpose() * imat);
        data.ob[i] = (vxi - imat * vx + force_cross_bar_matrix(&hv)) * 0.5;
        data.oi[i] = imat;
    }
    for i in (0..nb).rev() {
        if let Some(p) = model.bodies[i].parent {
            let (oi, ob) = (data.oi[i], data.ob[i]);
            data.oi[p] += oi;
            data.ob[p] += ob;
        }
    }
    let c = &mut data.coriolis;
    if !model.chain {
        c.fill(0.0);
    }
    for i in 0..nb {
        let b = &model.bodies[i];
        let ni = if matches!(b.joint, JointKind::Free) { 6 } else { 1 };
        for ci in 0..ni {
            let col = b.iv + ci;
            let s: Vector6<f64> = data.s_world.fixed_view::<6, 1>(0, col).into_owned();
            let ds: Vector6<f64> = data.ds_world.fixed_view::<6, 1>(0, col).into_owned();
            let fvec = data.oi[i] * ds + data.ob[i] * s;
            let gvec = data.oi[i] * s;
            let hvec = data.ob[i].tr_mul(&s);
            // ancestors-or-self j: C[j, i] = s_j · F; strict ancestors: C[i, j] = ds_j · G + s_j · H
            let mut j = Some(i);
            while let Some(jb) = j {
                let bj = &model.bodies[jb];
                let nj = if matches!(bj.joint, JointKind::Free) { 6 } else { 1 };
                for cj in 0..nj {
                    let colj = bj.iv + cj;
                    let sj = data.s_world.fixed_view::<6, 1>(0, colj);
                    c[(colj, col)] = sj.dot(&fvec);
                    if jb != i {
                        let dsj = data.ds_world.fixed_view::<6, 1>(0, colj);
                        c[(col, colj)] = dsj.dot(&gvec) + sj.dot(&hvec);
                    }
                }
                j = bj.parent;
            }
        }
    }
    &data.coriolis
}

/// Centre of mass of the moving bodies in the world, m. Computes `o_m`.
pub fn center_of_mass(model: &MultibodyModel, data: &mut MultibodyData, q: &[f64]) -> Vector3<f64> {
    forward_kinematics(model, data, q);
    let mut s = Vector3::zeros();
    let mut m = 0.0;
    for (i, b) in model.bodies.iter().enumerate() {
        s += data.o_m[i].transform_point(&b.inertia.com) * b.inertia.mass;
        m += b.inertia.mass;
    }
    s / m
}

/// Total linear momentum (kg·m/s) and angular momentum about the centre of
/// mass (kg·m²/s), world axes. Computes `o_m` and body twists.
pub fn momentum(
    model: &MultibodyModel,
    data: &mut MultibodyData,
    q: &[f64],
    v: &[f64],
) -> (Vector3<f64>, Vector3<f64>) {
    check_sizes(model, q, &[v]);
    let com = center_of_mass(model, data, q); // also sets li_m, o_m
    let total = momentum_about(model, data, v, &com);
    (total.lin, total.ang)
}

/// Body twists (body coordinates) into `data.v` after `data.li_m` is set.
fn body_velocities(model: &MultibodyModel, data: &mut MultibodyData, v: &[f64]) {
    for i in 0..model.bodies.len() {
        let b = &model.bodies[i];
        data.v[i] = match b.joint {
            JointKind::Free => free_root_velocity(&data.li_m[i].rot, &v[b.iv..b.iv + 6]),
            JointKind::Revolute { axis } | JointKind::Prismatic { axis } => {
                let mut vi = match b.parent {
                    Some(p) => data.li_m[i].act_inv_motion(&data.v[p]),
                    None => Motion::ZERO,
                };
                if matches!(b.joint, JointKind::Revolute { .. }) {
                    vi.ang += axis * v[b.iv];
                } else {
                    vi.lin += axis * v[b.iv];
                }
                vi
            }
        };
    }
}

/// Total spatial momentum about the point `c`, world axes (after `o_m` is set).
fn momentum_about(model: &MultibodyModel, data: &mut MultibodyData, v: &[f64], c: &Vector3<f64>) -> Force {
    body_velocities(model, data, v);
    let mut h = Force::ZERO;
    for (i, b) in model.bodies.iter().enumerate() {
        let x = Se3 { rot: data.o_m[i].rot, trans: data.o_m[i].trans - c };
        h += x.act_force(&b.inertia.act(&data.v[i]));
    }
    h
}

/// Kinetic energy ½ vᵀ M v, J.
pub fn kinetic_energy(model: &MultibodyModel, data: &mut MultibodyData, q: &[f64], v: &[f64]) -> f64 {
    check_sizes(model, q, &[v]);
    for i in 0..model.bodies.len() {
        data.li_m[i] = joint_transform(model, i, q);
    }
    body_velocities(model, data, v);
    model.bodies.iter().enumerate().map(|(i, b)| b.inertia.kinetic_energy(&data.v[i])).sum()
}
