//! Spatial algebra (Featherstone 2008, ch. 2) on nalgebra static types.
//!
//! Ordering is `[linear; angular]` for both motion and force vectors (as in
//! Pinocchio), so that Jacobians come out as `[linear; angular]` rows.
//! A rigid transform `Se3 { rot, trans }` is the pose of frame B in frame A
//! (`aMb`): a point `x_b` maps to `x_a = rot · x_b + trans`. It is stored as
//! a rotation matrix and a translation, never as a 6×6 matrix.
//!
//! * motion  `m = (v, ω)`:  `aMb · m = (R v + p × R ω, R ω)`
//! * force   `f = (f, n)`:  `aMb · f = (R f, R n + p × R f)`
//! * cross products: `m₁ × m₂ = (ω₁ × v₂ + v₁ × ω₂, ω₁ × ω₂)`,
//!   `m ×* f = (ω × f, ω × n + v × f)`.
//! * a rigid-body inertia is (mass m, centre of mass c, rotational inertia
//!   `I_c` about the centre of mass): `I·(v, ω) = (m (v − c × ω), I_c ω + c × f)`.

use crate::math::sin_cos;
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// Skew-symmetric matrix `[x]×` with `[x]× y = x × y`.
#[inline(always)]
pub fn skew(x: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -x.z, x.y, x.z, 0.0, -x.x, -x.y, x.x, 0.0)
}

/// Rotation by `angle` (rad) about the unit vector `axis` (Rodrigues).
#[inline(always)]
pub fn axis_angle(axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    let (s, c) = sin_cos(angle);
    let t = 1.0 - c;
    let (x, y, z) = (axis.x, axis.y, axis.z);
    Matrix3::new(
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
    )
}

/// Rotation from URDF roll–pitch–yaw angles: `R = Rz(yaw) Ry(pitch) Rx(roll)`.
pub fn rpy_to_matrix(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    axis_angle(&Vector3::z(), yaw) * axis_angle(&Vector3::y(), pitch) * axis_angle(&Vector3::x(), roll)
}

/// Spatial motion vector (twist or spatial acceleration): `[linear; angular]`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Motion {
    /// Linear part (velocity of the point at the frame origin), m/s.
    pub lin: Vector3<f64>,
    /// Angular part, rad/s.
    pub ang: Vector3<f64>,
}

/// Spatial force vector (wrench or momentum): `[force; torque about origin]`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Force {
    /// Force, N.
    pub lin: Vector3<f64>,
    /// Torque about the frame origin, N·m.
    pub ang: Vector3<f64>,
}

impl Motion {
    pub const ZERO: Motion = Motion { lin: Vector3::new(0.0, 0.0, 0.0), ang: Vector3::new(0.0, 0.0, 0.0) };
    #[inline(always)]
    pub fn new(lin: Vector3<f64>, ang: Vector3<f64>) -> Self {
        Motion { lin, ang }
    }
    #[inline(always)]
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(self.lin.x, self.lin.y, self.lin.z, self.ang.x, self.ang.y, self.ang.z)
    }
    #[inline(always)]
    pub fn from_vector(v: &Vector6<f64>) -> Self {
        Motion { lin: Vector3::new(v[0], v[1], v[2]), ang: Vector3::new(v[3], v[4], v[5]) }
    }
    /// Motion cross product `self × m`.
    #[inline(always)]
    pub fn cross(&self, m: &Motion) -> Motion {
        Motion { lin: self.ang.cross(&m.lin) + self.lin.cross(&m.ang), ang: self.ang.cross(&m.ang) }
    }
    /// Dual cross product `self ×* f`.
    #[inline(always)]
    pub fn cross_force(&self, f: &Force) -> Force {
        Force { lin: self.ang.cross(&f.lin), ang: self.ang.cross(&f.ang) + self.lin.cross(&f.lin) }
    }
    /// Power `m · f`.
    #[inline(always)]
    pub fn dot(&self, f: &Force) -> f64 {
        self.lin.dot(&f.lin) + self.ang.dot(&f.ang)
    }
}

impl std::ops::Add for Motion {
    type Output = Motion;
    #[inline(always)]
    fn add(self, o: Motion) -> Motion {
        Motion { lin: self.lin + o.lin, ang: self.ang + o.ang }
    }
}
impl std::ops::AddAssign for Motion {
    #[inline(always)]
    fn add_assign(&mut self, o: Motion) {
        self.lin += o.lin;
        self.ang += o.ang;
    }
}
impl std::ops::Sub for Motion {
    type Output = Motion;
    #[inline(always)]
    fn sub(self, o: Motion) -> Motion {
        Motion { lin: self.lin - o.lin, ang: self.ang - o.ang }
    }
}
impl std::ops::Mul<f64> for Motion {
    type Output = Motion;
    #[inline(always)]
    fn mul(self, s: f64) -> Motion {
        Motion { lin: self.lin * s, ang: self.ang * s }
    }
}

impl Force {
    pub const ZERO: Force = Force { lin: Vector3::new(0.0, 0.0, 0.0), ang: Vector3::new(0.0, 0.0, 0.0) };
    #[inline(always)]
    pub fn new(lin: Vector3<f64>, ang: Vector3<f64>) -> Self {
        Force { lin, ang }
    }
    #[inline(always)]
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(self.lin.x, self.lin.y, self.lin.z, self.ang.x, self.ang.y, self.ang.z)
    }
    #[inline(always)]
    pub fn from_vector(v: &Vector6<f64>) -> Self {
        Force { lin: Vector3::new(v[0], v[1], v[2]), ang: Vector3::new(v[3], v[4], v[5]) }
    }
}
impl std::ops::Add for Force {
    type Output = Force;
    #[inline(always)]
    fn add(self, o: Force) -> Force {
        Force { lin: self.lin + o.lin, ang: self.ang + o.ang }
    }
}
impl std::ops::AddAssign for Force {
    #[inline(always)]
    fn add_assign(&mut self, o: Force) {
        self.lin += o.lin;
        self.ang += o.ang;
    }
}
impl std::ops::Sub for Force {
    type Output = Force;
    #[inline(always)]
    fn sub(self, o: Force) -> Force {
        Force { lin: self.lin - o.lin, ang: self.ang - o.ang }
    }
}
impl std::ops::Mul<f64> for Force {
    type Output = Force;
    #[inline(always)]
    fn mul(self, s: f64) -> Force {
        Force { lin: self.lin * s, ang: self.ang * s }
    }
}

/// Rigid transform: pose of frame B in frame A (`aMb`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Se3 {
    /// Rotation from B axes to A axes.
    pub rot: Matrix3<f64>,
    /// Origin of B in A, m.
    pub trans: Vector3<f64>,
}

impl Default for Se3 {
    fn default() -> Self {
        Se3::IDENTITY
    }
}

impl Se3 {
    pub const IDENTITY: Se3 =
        Se3 { rot: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), trans: Vector3::new(0.0, 0.0, 0.0) };
    #[inline(always)]
    pub fn new(rot: Matrix3<f64>, trans: Vector3<f64>) -> Self {
        Se3 { rot, trans }
    }
    /// Composition `aMc = aMb · bMc`.
    #[inline(always)]
    pub fn compose(&self, b: &Se3) -> Se3 {
        Se3 { rot: self.rot * b.rot, trans: self.rot * b.trans + self.trans }
    }
    /// Inverse `bMa`.
    #[inline(always)]
    pub fn inverse(&self) -> Se3 {
        let rt = self.rot.transpose();
        Se3 { rot: rt, trans: -(rt * self.trans) }
    }
    /// Point in B → point in A.
    #[inline(always)]
    pub fn transform_point(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.rot * x + self.trans
    }
    /// Motion in B coordinates → A coordinates.
    #[inline(always)]
    pub fn act_motion(&self, m: &Motion) -> Motion {
        let ang = self.rot * m.ang;
        Motion { lin: self.rot * m.lin + self.trans.cross(&ang), ang }
    }
    /// Motion in A coordinates → B coordinates.
    #[inline(always)]
    pub fn act_inv_motion(&self, m: &Motion) -> Motion {
        let rt = self.rot.transpose();
        Motion { lin: rt * (m.lin - self.trans.cross(&m.ang)), ang: rt * m.ang }
    }
    /// Force in B coordinates → A coordinates.
    #[inline(always)]
    pub fn act_force(&self, f: &Force) -> Force {
        let lin = self.rot * f.lin;
        Force { lin, ang: self.rot * f.ang + self.trans.cross(&lin) }
    }
    /// Force in A coordinates → B coordinates.
    #[inline(always)]
    pub fn act_inv_force(&self, f: &Force) -> Force {
        let rt = self.rot.transpose();
        Force { lin: rt * f.lin, ang: rt * (f.ang - self.trans.cross(&f.lin)) }
    }
}

/// Rigid-body spatial inertia: mass, centre of mass and rotational inertia
/// about the centre of mass, all in the body frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inertia {
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass in the body frame, m.
    pub com: Vector3<f64>,
    /// Rotational inertia about the centre of mass, body axes, kg·m².
    pub inertia_com: Matrix3<f64>,
}

impl Default for Inertia {
    fn default() -> Self {
        Inertia::ZERO
    }
}

impl Inertia {
    pub const ZERO: Inertia = Inertia {
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
        inertia_com: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };
    pub fn new(mass: f64, com: Vector3<f64>, inertia_com: Matrix3<f64>) -> Self {
        Inertia { mass, com, inertia_com }
    }
    /// `I · m` (momentum of a body moving with twist `m`).
    #[inline(always)]
    pub fn act(&self, m: &Motion) -> Force {
        let lin = (m.lin - self.com.cross(&m.ang)) * self.mass;
        Force { lin, ang: self.inertia_com * m.ang + self.com.cross(&lin) }
    }
    /// The same inertia expressed in frame A, given `aMb` (self in B).
    #[inline(always)]
    pub fn transformed(&self, amb: &Se3) -> Inertia {
        Inertia {
            mass: self.mass,
            com: amb.rot * self.com + amb.trans,
            inertia_com: amb.rot * self.inertia_com * amb.rot.transpose(),
        }
    }
    /// Sum of two inertias expressed in the same frame.
    #[inline(always)]
    pub fn add(&self, o: &Inertia) -> Inertia {
        let m = self.mass + o.mass;
        if m <= 0.0 {
            return Inertia { mass: 0.0, com: Vector3::zeros(), inertia_com: self.inertia_com + o.inertia_com };
        }
        let com = (self.com * self.mass + o.com * o.mass) / m;
        let d = self.com - o.com;
        let sd = skew(&d);
        // parallel axis: m1 m2 / m · (|d|² I − d dᵀ) = −(m1 m2/m) [d]×²
        let inertia_com = self.inertia_com + o.inertia_com - sd * sd * (self.mass * o.mass / m);
        Inertia { mass: m, com, inertia_com }
    }
    /// Kinetic energy ½ mᵀ I m.
    #[inline(always)]
    pub fn kinetic_energy(&self, m: &Motion) -> f64 {
        0.5 * m.dot(&self.act(m))
    }
    /// 6×6 matrix in `[linear; angular]` ordering about the frame origin.
    pub fn to_matrix(&self) -> Matrix6<f64> {
        let mut out = Matrix6::zeros();
        let sc = skew(&self.com);
        let m = self.mass;
        out.fixed_view_mut::<3, 3>(0, 0).copy_from(&(Matrix3::identity() * m));
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-sc * m));
        out.fixed_view_mut::<3, 3>(3, 0).copy_from(&(sc * m));
        out.fixed_view_mut::<3, 3>(3, 3).copy_from(&(self.inertia_com - sc * sc * m));
        out
    }
}

/// Rigid-body inertia about the frame origin: mass, first moment `h = m c`
/// and rotational inertia `Ī = I_c − m [c]×²` about the origin. Sums are plain
/// additions, so composite inertias accumulate cheaply in one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InertiaOrigin {
    pub mass: f64,
    pub h: Vector3<f64>,
    pub ibar: Matrix3<f64>,
}

impl InertiaOrigin {
    #[inline(always)]
    pub fn from_inertia(i: &Inertia) -> Self {
        let sc = skew(&i.com);
        InertiaOrigin { mass: i.mass, h: i.com * i.mass, ibar: i.inertia_com - sc * sc * i.mass }
    }
    /// `I · m`: `(m v − h × ω, Ī ω + h × v)`.
    #[inline(always)]
    pub fn act(&self, m: &Motion) -> Force {
        Force { lin: m.lin * self.mass - self.h.cross(&m.ang), ang: self.ibar * m.ang + self.h.cross(&m.lin) }
    }
    /// Expressed in A given `aMb` (self in B).
    #[inline(always)]
    pub fn transformed(&self, amb: &Se3) -> InertiaOrigin {
        let r = &amb.rot;
        let p = &amb.trans;
        let rh = r * self.h;
        // Ī' = R Ī Rᵀ − ([Rh]×[p]× + [p]×[Rh]×) − m [p]×²,  [a]×[b]× = b aᵀ − (a·b) I
        // symmetric: the upper triangle only, all terms fused
        let ri = r * self.ibar;
        let m = self.mass;
        let d = 2.0 * rh.dot(p) + m * p.norm_squared();
        let mut ibar = Matrix3::zeros();
        for c in 0..3 {
            for rr in 0..=c {
                let mut v = ri[(rr, 0)] * r[(c, 0)] + ri[(rr, 1)] * r[(c, 1)] + ri[(rr, 2)] * r[(c, 2)]
                    - p[rr] * rh[c]
                    - rh[rr] * p[c]
                    - m * p[rr] * p[c];
                if rr == c {
                    v += d;
                }
                ibar[(rr, c)] = v;
                ibar[(c, rr)] = v;
            }
        }
        InertiaOrigin { mass: self.mass, h: rh + p * self.mass, ibar }
    }
    #[inline(always)]
    pub fn add_assign(&mut self, o: &InertiaOrigin) {
        self.mass += o.mass;
        self.h += o.h;
        self.ibar += o.ibar;
    }
    /// 6×6 matrix in `[linear; angular]` ordering.
    pub fn to_matrix(&self) -> Matrix6<f64> {
        let mut out = Matrix6::zeros();
        let sh = skew(&self.h);
        out.fixed_view_mut::<3, 3>(0, 0).copy_from(&(Matrix3::identity() * self.mass));
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-sh));
        out.fixed_view_mut::<3, 3>(3, 0).copy_from(&sh);
        out.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.ibar);
        out
    }
}

/// Symmetric 6×6 (articulated-body) inertia in blocks `[[a, b], [bᵀ, c]]`
/// with `a` (linear–linear) and `c` (angular–angular) symmetric.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SymInertia6 {
    pub a: Matrix3<f64>,
    pub b: Matrix3<f64>,
    pub c: Matrix3<f64>,
}

impl SymInertia6 {
    pub fn from_inertia(i: &Inertia) -> Self {
        let sc = skew(&i.com);
        let m = i.mass;
        SymInertia6 { a: Matrix3::identity() * m, b: -sc * m, c: i.inertia_com - sc * sc * m }
    }
    /// `I · m`.
    #[inline(always)]
    pub fn act(&self, m: &Motion) -> Force {
        Force { lin: self.a * m.lin + self.b * m.ang, ang: self.b.tr_mul(&m.lin) + self.c * m.ang }
    }
    /// Expressed in A given `aMb` (self in B): `X* I X⁻¹`.
    #[inline(always)]
    pub fn transformed(&self, amb: &Se3) -> SymInertia6 {
        let r = &amb.rot;
        let rt = r.transpose();
        let a = r * self.a * rt;
        let b = r * self.b * rt;
        let c = r * self.c * rt;
        let p = skew(&amb.trans);
        // F = [[I, 0], [P, I]]:  F I Fᵀ = [[a, b − a P], [..., c + P b − bᵀ P − P a P]]
        let ap = a * p;
        let b2 = b - ap;
        let pb = p * b;
        let c2 = c + pb + pb.transpose() - p * ap;
        SymInertia6 { a, b: b2, c: c2 }
    }
    #[inline(always)]
    pub fn add_assign(&mut self, o: &SymInertia6) {
        self.a += o.a;
        self.b += o.b;
        self.c += o.c;
    }
    pub fn to_matrix(&self) -> Matrix6<f64> {
        let mut out = Matrix6::zeros();
        out.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.a);
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&self.b);
        out.fixed_view_mut::<3, 3>(3, 0).copy_from(&self.b.transpose());
        out.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.c);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rnd_se3(k: f64) -> Se3 {
        let axis = Vector3::new(0.3 + k, -0.7, 0.2).normalize();
        Se3::new(axis_angle(&axis, 0.9 + k), Vector3::new(0.1, -0.4 * k, 0.8))
    }

    #[test]
    fn transforms_match_6x6_matrices() {
        let x = rnd_se3(0.3);
        let m = Motion::new(Vector3::new(1.0, 2.0, -0.5), Vector3::new(0.3, -0.1, 0.7));
        let f = Force::new(Vector3::new(-0.2, 0.4, 1.5), Vector3::new(0.9, 0.1, -0.3));
        // power is invariant
        let p1 = m.dot(&f);
        let p2 = x.act_motion(&m).dot(&x.act_force(&f));
        assert!((p1 - p2).abs() < 1e-12);
        let back = x.act_inv_motion(&x.act_motion(&m));
        assert!((back.to_vector() - m.to_vector()).norm() < 1e-12);
        let backf = x.act_inv_force(&x.act_force(&f));
        assert!((backf.to_vector() - f.to_vector()).norm() < 1e-12);
        let comp = x.compose(&x.inverse());
        assert!((comp.rot - Matrix3::identity()).norm() < 1e-12 && comp.trans.norm() < 1e-12);
        // inertia transform agrees with act: (X I) (X m) = X (I m)
        let i =
            Inertia::new(2.5, Vector3::new(0.1, 0.2, -0.3), Matrix3::new(1.0, 0.1, 0.0, 0.1, 2.0, 0.2, 0.0, 0.2, 1.5));
        let lhs = i.transformed(&x).act(&x.act_motion(&m));
        let rhs = x.act_force(&i.act(&m));
        assert!((lhs.to_vector() - rhs.to_vector()).norm() < 1e-12);
        let io = InertiaOrigin::from_inertia(&i);
        assert!((io.act(&m).to_vector() - i.act(&m).to_vector()).norm() < 1e-12);
        let lhso = io.transformed(&x).act(&x.act_motion(&m));
        assert!((lhso.to_vector() - rhs.to_vector()).norm() < 1e-12);
        assert!((io.to_matrix() - i.to_matrix()).norm() < 1e-12);
        let s6 = SymInertia6::from_inertia(&i);
        let lhs6 = s6.transformed(&x).act(&x.act_motion(&m));
        assert!((lhs6.to_vector() - rhs.to_vector()).norm() < 1e-12);
        assert!((i.to_matrix() * m.to_vector() - i.act(&m).to_vector()).norm() < 1e-12);
        // sum of inertias
        let j = Inertia::new(1.0, Vector3::new(-0.5, 0.0, 0.4), Matrix3::identity() * 0.3);
        let s = i.add(&j);
        assert!((s.act(&m).to_vector() - (i.act(&m) + j.act(&m)).to_vector()).norm() < 1e-12);
        // cross product duality: (m × m2) · f = −m2 · (m ×* f)
        let m2 = Motion::new(Vector3::new(0.4, -0.2, 0.1), Vector3::new(-1.0, 0.5, 0.2));
        assert!((m.cross(&m2).dot(&f) + m2.dot(&m.cross_force(&f))).abs() < 1e-12);
    }
}
