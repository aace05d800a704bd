//! Physics and consistency tests of the rigid-body dynamics engine
//! (`detumble::model::multibody`).

use crate::common::Rng;

use std::path::PathBuf;

use detumble::model::multibody::*;
use nalgebra::{DMatrix, DVector, Matrix3, UnitQuaternion, Vector3};

impl Rng {
    fn dvec(&mut self, n: usize, scale: f64) -> DVector<f64> {
        DVector::from_fn(n, |_, _| self.next() * scale)
    }
}

fn data_path(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn models() -> Vec<(&'static str, MultibodyModel)> {
    let panda = data_path("tests/data/panda.urdf");
    vec![
        ("space_robot floating", MultibodyModel::space_robot(RootJoint::Floating)),
        ("space_robot fixed", MultibodyModel::space_robot(RootJoint::Fixed)),
        (
            "panda (tree, prismatic fingers) floating",
            MultibodyModel::from_urdf_file(&panda, RootJoint::Floating).unwrap(),
        ),
        ("panda (tree, prismatic fingers) fixed", MultibodyModel::from_urdf_file(&panda, RootJoint::Fixed).unwrap()),
    ]
}

fn random_q(model: &MultibodyModel, rng: &mut Rng) -> DVector<f64> {
    let mut q = rng.dvec(model.nq(), 1.5);
    if model.is_floating() {
        normalize_config(model, q.as_mut_slice());
    }
    q
}

fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).norm() / b.norm().max(1e-300)
}

fn relv(a: &DVector<f64>, b: &DVector<f64>) -> f64 {
    (a - b).norm() / b.norm().max(1e-300)
}

#[test]
fn mass_matrix_is_symmetric_positive_definite() {
    let mut rng = Rng(1);
    for (name, model) in models() {
        let mut data = MultibodyData::new(&model);
        for _ in 0..5 {
            let q = random_q(&model, &mut rng);
            let m = crba(&model, &mut data, q.as_slice()).clone();
            assert!((&m - m.transpose()).norm() <= 1e-14 * m.norm(), "{name}: M not symmetric");
            let eig = m.clone().symmetric_eigenvalues();
            assert!(eig.min() > 0.0, "{name}: M not positive definite, eigenvalues {eig}");
            assert!(m.cholesky().is_some(), "{name}: Cholesky of M failed");
        }
    }
}

#[test]
fn rnea_crba_aba_are_consistent() {
    let mut rng = Rng(2);
    for (name, model) in models() {
        let mut data = MultibodyData::new(&model);
        for _ in 0..5 {
            let q = random_q(&model, &mut rng);
            let v = rng.dvec(model.nv(), 1.0);
            let a = rng.dvec(model.nv(), 1.0);
            let m = crba(&model, &mut data, q.as_slice()).clone();
            let h = bias_forces(&model, &mut data, q.as_slice(), v.as_slice()).clone();
            let tau = rnea(&model, &mut data, q.as_slice(), v.as_slice(), a.as_slice()).clone();
            let lhs = &m * &a + &h;
            assert!(relv(&lhs, &tau) < 1e-12, "{name}: M a + h != RNEA: {}", relv(&lhs, &tau));
            let qdd = aba(&model, &mut data, q.as_slice(), v.as_slice(), tau.as_slice()).clone();
            assert!(relv(&qdd, &a) < 1e-10, "{name}: ABA(RNEA(a)) != a: {}", relv(&qdd, &a));
            let tau2 = rng.dvec(model.nv(), 3.0);
            let qdd2 = aba(&model, &mut data, q.as_slice(), v.as_slice(), tau2.as_slice()).clone();
            let expect = m.clone().cholesky().unwrap().solve(&(&tau2 - &h));
            assert!(relv(&qdd2, &expect) < 1e-10, "{name}: ABA != M⁻¹(τ − h): {}", relv(&qdd2, &expect));
        }
    }
}

#[test]
fn coriolis_matrix_reproduces_bias_and_mdot_minus_2c_is_skew() {
    let mut rng = Rng(3);
    for (name, model) in models() {
        let mut data = MultibodyData::new(&model);
        for _ in 0..4 {
            let q = random_q(&model, &mut rng);
            let v = rng.dvec(model.nv(), 1.0);
            let c = coriolis_matrix(&model, &mut data, q.as_slice(), v.as_slice()).clone();
            let h = bias_forces(&model, &mut data, q.as_slice(), v.as_slice()).clone();
            let cv = &c * &v;
            assert!(relv(&cv, &h) < 1e-12, "{name}: C v != h: {}", relv(&cv, &h));
            // Ṁ along the motion q(t) = q ⊕ v t, fourth-order central differences
            let eps = 1e-3;
            let mut m_at = |t: f64| {
                let mut qt = DVector::zeros(model.nq());
                integrate_config(&model, q.as_slice(), v.as_slice(), t, qt.as_mut_slice());
                crba(&model, &mut data, qt.as_slice()).clone()
            };
            let mdot = ((m_at(eps) - m_at(-eps)) * 8.0 - (m_at(2.0 * eps) - m_at(-2.0 * eps))) / (12.0 * eps);
            let n = &mdot - &c * 2.0;
            let skew_err = (&n + n.transpose()).norm() / mdot.norm().max(c.norm());
            assert!(skew_err < 1e-9, "{name}: Ṁ − 2C not skew: {skew_err:.3e}");
            // and C + Cᵀ = Ṁ
            let sym_err = (&c + c.transpose() - &mdot).norm() / mdot.norm();
            assert!(sym_err < 1e-9, "{name}: C + Cᵀ != Ṁ: {sym_err:.3e}");
        }
    }
}

/// M a + C(q, v) w in one pass against the matrices, for w unrelated to v, and RNEA's τ
/// for w = v; floating and fixed roots, chain and tree (the Panda's prismatic fingers).
#[test]
fn mass_coriolis_product_matches_the_matrices() {
    let mut rng = Rng(13);
    for (name, model) in models() {
        let mut data = MultibodyData::new(&model);
        for _ in 0..5 {
            let q = random_q(&model, &mut rng);
            let (v, a, w) = (rng.dvec(model.nv(), 1.0), rng.dvec(model.nv(), 1.0), rng.dvec(model.nv(), 1.0));
            let (qs, vs) = (q.as_slice(), v.as_slice());
            let m = crba(&model, &mut data, qs).clone();
            let c = coriolis_matrix(&model, &mut data, qs, vs).clone();
            let expect = &m * &a + &c * &w;
            let got = mass_coriolis_product(&model, &mut data, qs, vs, a.as_slice(), w.as_slice()).clone();
            assert!(relv(&got, &expect) < 1e-12, "{name}: M a + C w: {:.2e}", relv(&got, &expect));
            let cw = mass_coriolis_product(&model, &mut data, qs, vs, &vec![0.0; model.nv()], w.as_slice()).clone();
            assert!(relv(&cw, &(&c * &w)) < 1e-12, "{name}: C w: {:.2e}", relv(&cw, &(&c * &w)));
            let tau = rnea(&model, &mut data, qs, vs, a.as_slice()).clone();
            let same = mass_coriolis_product(&model, &mut data, qs, vs, a.as_slice(), vs).clone();
            assert!(relv(&same, &tau) < 1e-14, "{name}: w = v is not RNEA: {:.2e}", relv(&same, &tau));
        }
    }
}

#[test]
fn crba_is_the_hessian_of_kinetic_energy() {
    let mut rng = Rng(4);
    for (name, model) in models() {
        let mut data = MultibodyData::new(&model);
        let q = random_q(&model, &mut rng);
        let v0 = rng.dvec(model.nv(), 1.0);
        let m = crba(&model, &mut data, q.as_slice()).clone();
        let nv = model.nv();
        let hstep = 0.5;
        let mut hess = DMatrix::zeros(nv, nv);
        let mut ke = |v: &DVector<f64>| kinetic_energy(&model, &mut data, q.as_slice(), v.as_slice());
        for i in 0..nv {
            for j in 0..nv {
                let mut e = |si: f64, sj: f64| {
                    let mut v = v0.clone();
                    v[i] += si * hstep;
                    v[j] += sj * hstep;
                    ke(&v)
                };
                hess[(i, j)] = (e(1.0, 1.0) - e(1.0, -1.0) - e(-1.0, 1.0) + e(-1.0, -1.0)) / (4.0 * hstep * hstep);
            }
        }
        assert!(rel(&hess, &m) < 1e-9, "{name}: Hessian of T != M: {:.3e}", rel(&hess, &m));
        let t = kinetic_energy(&model, &mut data, q.as_slice(), v0.as_slice());
        assert!((t - 0.5 * v0.dot(&(&m * &v0))).abs() < 1e-12 * t.abs().max(1.0), "{name}: T != ½ vᵀ M v");
    }
}

fn rk4_free_motion(
    model: &MultibodyModel,
    q0: &DVector<f64>,
    v0: &DVector<f64>,
    dt: f64,
    steps: usize,
) -> (DVector<f64>, DVector<f64>) {
    let mut data = MultibodyData::new(model);
    let (nq, nv) = (model.nq(), model.nv());
    let tau = vec![0.0; nv];
    let mut q = q0.clone();
    let mut v = v0.clone();
    let mut deriv = |q: &DVector<f64>, v: &DVector<f64>, dq: &mut DVector<f64>, dv: &mut DVector<f64>| {
        config_rate(model, q.as_slice(), v.as_slice(), dq.as_mut_slice());
        dv.copy_from(aba(model, &mut data, q.as_slice(), v.as_slice(), &tau));
    };
    let (mut k1q, mut k2q, mut k3q, mut k4q) =
        (DVector::zeros(nq), DVector::zeros(nq), DVector::zeros(nq), DVector::zeros(nq));
    let (mut k1v, mut k2v, mut k3v, mut k4v) =
        (DVector::zeros(nv), DVector::zeros(nv), DVector::zeros(nv), DVector::zeros(nv));
    for _ in 0..steps {
        deriv(&q, &v, &mut k1q, &mut k1v);
        deriv(&(&q + &k1q * (dt / 2.0)), &(&v + &k1v * (dt / 2.0)), &mut k2q, &mut k2v);
        deriv(&(&q + &k2q * (dt / 2.0)), &(&v + &k2v * (dt / 2.0)), &mut k3q, &mut k3v);
        deriv(&(&q + &k3q * dt), &(&v + &k3v * dt), &mut k4q, &mut k4v);
        q += (&k1q + &k2q * 2.0 + &k3q * 2.0 + &k4q) * (dt / 6.0);
        v += (&k1v + &k2v * 2.0 + &k3v * 2.0 + &k4v) * (dt / 6.0);
        normalize_config(model, q.as_mut_slice());
    }
    (q, v)
}

#[test]
fn free_floating_robot_conserves_momentum_and_energy() {
    let model = MultibodyModel::space_robot(RootJoint::Floating);
    let mut data = MultibodyData::new(&model);
    let mut rng = Rng(5);
    let q0 = random_q(&model, &mut rng);
    // joint rates up to 0.3 rad/s, base up to 0.03 m/s and rad/s (RK4's own
    // truncation error grows as (rate · dt)⁴: at 0.5 rad/s it reaches ~1e-10)
    let mut v0 = rng.dvec(model.nv(), 0.3);
    for k in 0..6 {
        v0[k] *= 0.1;
    }
    let (p0, l0) = momentum(&model, &mut data, q0.as_slice(), v0.as_slice());
    let e0 = kinetic_energy(&model, &mut data, q0.as_slice(), v0.as_slice());
    let (q1, v1) = rk4_free_motion(&model, &q0, &v0, 1e-3, 10_000);
    let (p1, l1) = momentum(&model, &mut data, q1.as_slice(), v1.as_slice());
    let e1 = kinetic_energy(&model, &mut data, q1.as_slice(), v1.as_slice());
    let dp = (p1 - p0).norm() / p0.norm();
    let dl = (l1 - l0).norm() / l0.norm();
    let de = (e1 - e0).abs() / e0;
    eprintln!("10 s RK4 dt = 1 ms: relative drift of P {dp:.2e}, L_com {dl:.2e}, T {de:.2e}");
    assert!(dp < 1e-10, "linear momentum drift {dp:.3e}");
    assert!(dl < 1e-10, "angular momentum drift {dl:.3e}");
    assert!(de < 1e-8, "energy drift {de:.3e}");
    // the joints did move
    assert!((&q1 - &q0).rows(7, 7).norm() > 0.5);
}

#[test]
fn results_do_not_lose_precision_far_from_the_origin() {
    // M, C, h, H*, J* do not depend on the base position; a base 10 km away
    // must give the same numbers up to the precision of its position (2e4 m ·
    // 1e-16); world-frame sums are taken about the base, not the world origin.
    let model = MultibodyModel::space_robot(RootJoint::Floating);
    let ee = model.frame_id("ee").unwrap();
    let mut data = MultibodyData::new(&model);
    let mut rng = Rng(13);
    let q = random_q(&model, &mut rng);
    let v = rng.dvec(model.nv(), 1.0);
    let mut far = q.clone();
    far[0] += 1.0e4;
    far[1] -= 2.0e4;
    far[2] += 5.0e3;
    let (q, far, v) = (q.as_slice(), far.as_slice(), v.as_slice());
    let m0 = crba(&model, &mut data, q).clone();
    let m1 = crba(&model, &mut data, far).clone();
    assert!(rel(&m1, &m0) < 1e-11, "M: {:.3e}", rel(&m1, &m0));
    let c0 = coriolis_matrix(&model, &mut data, q, v).clone();
    let c1 = coriolis_matrix(&model, &mut data, far, v).clone();
    assert!(rel(&c1, &c0) < 1e-11, "C: {:.3e}", rel(&c1, &c0));
    let h0 = bias_forces(&model, &mut data, q, v).clone();
    let h1 = bias_forces(&model, &mut data, far, v).clone();
    assert!(relv(&h1, &h0) < 1e-11, "h: {:.3e}", relv(&h1, &h0));
    let j0 = generalized_jacobian(&model, &mut data, q, ee).clone();
    let j1 = generalized_jacobian(&model, &mut data, far, ee).clone();
    assert!(rel(&j1, &j0) < 1e-11, "J*: {:.3e}", rel(&j1, &j0));
    let (p0, l0) = momentum(&model, &mut data, q, v);
    let (p1, l1) = momentum(&model, &mut data, far, v);
    assert!((p1 - p0).norm() < 1e-12 * p0.norm() && (l1 - l0).norm() < 1e-9 * l0.norm(), "momentum");
}

#[test]
fn generalized_inertia_does_not_depend_on_base_pose() {
    let model = MultibodyModel::space_robot(RootJoint::Floating);
    let mut data = MultibodyData::new(&model);
    let mut rng = Rng(6);
    let q = random_q(&model, &mut rng);
    let hs = generalized_inertia(&model, &mut data, q.as_slice()).clone();
    for _ in 0..5 {
        let mut q2 = random_q(&model, &mut rng);
        for k in 7..model.nq() {
            q2[k] = q[k];
        }
        for k in 0..3 {
            q2[k] *= 10.0;
        }
        let hs2 = generalized_inertia(&model, &mut data, q2.as_slice()).clone();
        assert!(rel(&hs2, &hs) < 1e-12, "H* changed with the base pose: {:.3e}", rel(&hs2, &hs));
        // and it differs from M_mm (the base moves)
        let m = crba(&model, &mut data, q2.as_slice()).clone();
        assert!(rel(&m.view((6, 6), (7, 7)).into_owned(), &hs) > 1e-3);
        // symmetric positive definite
        assert!(hs2.clone().cholesky().is_some());
    }
}

#[test]
fn end_effector_twist_is_generalized_jacobian_times_joint_rates_under_zero_momentum() {
    let model = MultibodyModel::space_robot(RootJoint::Floating);
    let ee = model.frame_id("ee").unwrap();
    let mut data = MultibodyData::new(&model);
    let mut rng = Rng(7);
    for _ in 0..3 {
        let q = random_q(&model, &mut rng);
        let qdm = rng.dvec(7, 1.0);
        let m = crba(&model, &mut data, q.as_slice()).clone();
        let hbb = m.view((0, 0), (6, 6)).into_owned();
        let hbm = m.view((0, 6), (6, 7)).into_owned();
        let vb = -hbb.cholesky().unwrap().solve(&(&hbm * &qdm));
        let mut v = DVector::zeros(13);
        v.rows_mut(0, 6).copy_from(&vb);
        v.rows_mut(6, 7).copy_from(&qdm);
        // zero momentum, from the independent momentum routine
        let (p, l) = momentum(&model, &mut data, q.as_slice(), v.as_slice());
        assert!(p.norm() < 1e-10 && l.norm() < 1e-9, "momentum not zero: {p} {l}");
        let jstar = generalized_jacobian(&model, &mut data, q.as_slice(), ee).clone();
        let twist = &jstar * &qdm;
        // the end-effector twist by finite differences of its pose along q ⊕ v t
        let eps = 1e-4;
        let mut pose_at = |t: f64| {
            let mut qt = DVector::zeros(model.nq());
            integrate_config(&model, q.as_slice(), v.as_slice(), t, qt.as_mut_slice());
            forward_kinematics(&model, &mut data, qt.as_slice());
            frame_pose(&model, &data, ee)
        };
        let (pp, pm) = (pose_at(eps), pose_at(-eps));
        let lin = (pp.translation.vector - pm.translation.vector) / (2.0 * eps);
        let ang = (pp.rotation * pm.rotation.inverse()).scaled_axis() / (2.0 * eps);
        let fd = DVector::from_iterator(6, lin.iter().chain(ang.iter()).copied());
        assert!(relv(&twist, &fd) < 1e-7, "J* q̇ != EE twist: {:.3e}", relv(&twist, &fd));
    }
}

#[test]
fn frame_jacobian_matches_finite_differences() {
    let mut rng = Rng(8);
    for (name, model) in models() {
        let mut data = MultibodyData::new(&model);
        let frame = model.frame_id(if name.starts_with("panda") { "panda_leftfinger" } else { "ee" }).unwrap();
        let q = random_q(&model, &mut rng);
        let v = rng.dvec(model.nv(), 1.0);
        let mut j = DMatrix::zeros(6, model.nv());
        frame_jacobian(&model, &mut data, q.as_slice(), frame, &mut j);
        let twist = &j * &v;
        let eps = 1e-4;
        let mut pose_at = |t: f64| {
            let mut qt = DVector::zeros(model.nq());
            integrate_config(&model, q.as_slice(), v.as_slice(), t, qt.as_mut_slice());
            forward_kinematics(&model, &mut data, qt.as_slice());
            frame_pose(&model, &data, frame)
        };
        let (pp, pm) = (pose_at(eps), pose_at(-eps));
        let lin = (pp.translation.vector - pm.translation.vector) / (2.0 * eps);
        let ang = (pp.rotation * pm.rotation.inverse()).scaled_axis() / (2.0 * eps);
        let fd = DVector::from_iterator(6, lin.iter().chain(ang.iter()).copied());
        assert!(relv(&twist, &fd) < 1e-7, "{name}: J v != FD twist: {:.3e}", relv(&twist, &fd));
    }
}

#[test]
fn urdf_and_dh_space_robot_agree() {
    let urdf = data_path("models/space_robot.urdf");
    let mut rng = Rng(9);
    for root in [RootJoint::Floating, RootJoint::Fixed] {
        let a = MultibodyModel::space_robot(root);
        let b = MultibodyModel::from_urdf_file(&urdf, root).unwrap();
        assert_eq!((a.nq(), a.nv(), a.n_joints()), (b.nq(), b.nv(), b.n_joints()));
        assert_eq!(a.joint_names(), b.joint_names());
        let (mut da, mut db) = (MultibodyData::new(&a), MultibodyData::new(&b));
        let close = |x: &DMatrix<f64>, y: &DMatrix<f64>, what: &str| {
            assert!(rel(x, y) < 1e-12, "{root:?} {what}: {:.3e}", rel(x, y))
        };
        let closev = |x: &DVector<f64>, y: &DVector<f64>, what: &str| {
            assert!(relv(x, y) < 1e-12, "{root:?} {what}: {:.3e}", relv(x, y))
        };
        for _ in 0..5 {
            let q = random_q(&a, &mut rng);
            let v = rng.dvec(a.nv(), 1.0);
            let acc = rng.dvec(a.nv(), 1.0);
            let (q, v, acc) = (q.as_slice(), v.as_slice(), acc.as_slice());
            close(crba(&a, &mut da, q), crba(&b, &mut db, q), "M");
            closev(bias_forces(&a, &mut da, q, v), bias_forces(&b, &mut db, q, v), "h");
            closev(rnea(&a, &mut da, q, v, acc), rnea(&b, &mut db, q, v, acc), "rnea");
            closev(aba(&a, &mut da, q, v, acc), aba(&b, &mut db, q, v, acc), "aba");
            close(coriolis_matrix(&a, &mut da, q, v), coriolis_matrix(&b, &mut db, q, v), "C");
            for f in a.frames() {
                let (fa, fb) = (a.frame_id(&f.name).unwrap(), b.frame_id(&f.name).expect("same frames"));
                let (mut ja, mut jb) = (DMatrix::zeros(6, a.nv()), DMatrix::zeros(6, b.nv()));
                frame_jacobian(&a, &mut da, q, fa, &mut ja);
                frame_jacobian(&b, &mut db, q, fb, &mut jb);
                if ja.norm() > 0.0 {
                    close(&ja, &jb, "J");
                }
                let (pa, pb) = (frame_pose(&a, &da, fa), frame_pose(&b, &db, fb));
                assert!((pa.to_homogeneous() - pb.to_homogeneous()).norm() < 1e-12, "frame {} pose", f.name);
            }
            let ee = a.frame_id("ee").unwrap();
            close(generalized_inertia(&a, &mut da, q), generalized_inertia(&b, &mut db, q), "H*");
            close(generalized_jacobian(&a, &mut da, q, ee), generalized_jacobian(&b, &mut db, q, ee), "J*");
            let (ca, cb) = (center_of_mass(&a, &mut da, q), center_of_mass(&b, &mut db, q));
            assert!((ca - cb).norm() < 1e-12 * ca.norm().max(1.0));
            let (ma, mb) = (momentum(&a, &mut da, q, v), momentum(&b, &mut db, q, v));
            assert!((ma.0 - mb.0).norm() + (ma.1 - mb.1).norm() < 1e-10 * (ma.0.norm() + ma.1.norm()));
            let (ka, kb) = (kinetic_energy(&a, &mut da, q, v), kinetic_energy(&b, &mut db, q, v));
            assert!((ka - kb).abs() < 1e-12 * ka);
        }
    }
}

#[test]
fn space_robot_structure() {
    let m = MultibodyModel::space_robot(RootJoint::Floating);
    assert_eq!((m.nq(), m.nv(), m.n_joints()), (14, 13, 7));
    let f = MultibodyModel::space_robot(RootJoint::Fixed);
    assert_eq!((f.nq(), f.nv(), f.n_joints()), (7, 7, 7));
    assert!(m.frame_id("ee").is_some() && m.frame_id("base").is_some() && m.frame_id("nope").is_none());
    assert!((m.total_mass() - (2811.0 + 4.0 * 2.8 + 2.0 * 25.39 + 10.6)).abs() < 1e-9);
    // At q = 0 joint 1 sits at the mount and the arm is ≤ 2.22 m from it.
    let mut d = MultibodyData::new(&m);
    let q = m.neutral_config();
    forward_kinematics(&m, &mut d, q.as_slice());
    let shoulder = frame_pose(&m, &d, m.frame_id("link1").unwrap()).translation.vector;
    assert!((shoulder - Vector3::new(4.0, -0.5, 0.25)).norm() < 1e-15);
    let ee = frame_pose(&m, &d, m.frame_id("ee").unwrap()).translation.vector;
    assert!((ee - shoulder).norm() <= 2.22 + 1e-9);
    // the brief's q0 reaches r_A = (5.83, 0, 0) with identity orientation (to ~1e-4 before refinement)
    let mut q0 = m.neutral_config();
    q0.as_mut_slice()[7..].copy_from_slice(&[1.9739, -1.3833, 2.0170, -1.1265, 2.2512, 1.3833, 1.1677]);
    forward_kinematics(&m, &mut d, q0.as_slice());
    let pose = frame_pose(&m, &d, m.frame_id("ee").unwrap());
    assert!((pose.translation.vector - Vector3::new(5.83, 0.0, 0.0)).norm() < 1e-3, "{}", pose.translation.vector);
    assert!(pose.rotation.angle() < 1e-3);
}

#[test]
fn scaled_model_scales_the_mass_matrix() {
    let m = MultibodyModel::space_robot(RootJoint::Floating);
    let s = m.scaled(2.0, 2.0, 2.0, 2.0);
    let mut rng = Rng(10);
    let q = random_q(&m, &mut rng);
    let (mut d1, mut d2) = (MultibodyData::new(&m), MultibodyData::new(&s));
    let m1 = crba(&m, &mut d1, q.as_slice()).clone();
    let m2 = crba(&s, &mut d2, q.as_slice()).clone();
    assert!(rel(&m2, &(&m1 * 2.0)) < 1e-14);
    // arm only: the base block mass changes by the arm mass only
    let a = m.scaled(1.5, 1.0, 1.0, 1.0);
    let mut d3 = MultibodyData::new(&a);
    let m3 = crba(&a, &mut d3, q.as_slice()).clone();
    let arm_mass = m.total_mass() - 2811.0;
    assert!((m3[(0, 0)] - m1[(0, 0)] - 0.5 * arm_mass).abs() < 1e-9);
    let b = m.scaled(1.0, 1.0, 1.0, 3.0);
    let mut d4 = MultibodyData::new(&b);
    let m4 = crba(&b, &mut d4, q.as_slice()).clone();
    assert!((m4[(0, 0)] - m1[(0, 0)]).abs() < 1e-9 && (m4[(3, 3)] - m1[(3, 3)]).abs() > 100.0);
}

#[test]
fn configuration_operations() {
    let m = MultibodyModel::space_robot(RootJoint::Floating);
    let mut rng = Rng(11);
    let q = random_q(&m, &mut rng);
    let v = rng.dvec(m.nv(), 1.0);
    let dt = 1e-3;
    let mut q1 = DVector::zeros(m.nq());
    integrate_config(&m, q.as_slice(), v.as_slice(), dt, q1.as_mut_slice());
    // the rotational part of the difference is log(R_refᵀ R): the world-frame
    // rotation ω dt expressed in the reference frame's axes, R_refᵀ ω dt
    let d = config_difference(&m, q1.as_slice(), q.as_slice());
    let mut expect = &v * dt;
    let r_ref = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[6], q[3], q[4], q[5]));
    let w_local = r_ref.inverse() * Vector3::new(v[3], v[4], v[5]) * dt;
    expect.rows_mut(3, 3).copy_from(&w_local);
    assert!(relv(&d, &expect) < 1e-12, "difference(integrate(q, v dt), q) != v dt: {d} {expect}");
    // the quaternion stays unit and the rate matches the exponential map to O(dt²)
    let n: f64 = q1.rows(3, 4).norm();
    assert!((n - 1.0).abs() < 1e-14);
    let mut qdot = DVector::zeros(m.nq());
    config_rate(&m, q.as_slice(), v.as_slice(), qdot.as_mut_slice());
    let fd = (&q1 - &q) / dt;
    assert!((fd - &qdot).norm() < 1e-2 * dt * 100.0);
    // world-frame ω: R(t) = exp(ω t) R
    let quat = |x: &DVector<f64>| UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(x[6], x[3], x[4], x[5]));
    let r_expected = UnitQuaternion::from_scaled_axis(Vector3::new(v[3], v[4], v[5]) * dt) * quat(&q);
    assert!(quat(&q1).angle_to(&r_expected) < 1e-14);
    let mut qn = q.clone();
    for k in 3..7 {
        qn[k] *= 3.0;
    }
    normalize_config(&m, qn.as_mut_slice());
    assert!((&qn - &q).norm() < 1e-14);
    let _ = Matrix3::<f64>::identity();
}

// ---- URDF rejection: each error names the element ----

const GOOD_LINK: &str =
    r#"<inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>"#;

fn urdf(links: &[(&str, &str)], joints: &[(&str, &str, &str, &str)]) -> String {
    let mut s = String::from(r#"<?xml version="1.0"?><robot name="t">"#);
    for (name, body) in links {
        s += &format!(r#"<link name="{name}">{body}</link>"#);
    }
    for (name, kind, parent, child) in joints {
        s += &format!(
            r#"<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/><axis xyz="0 0 1"/><limit effort="1" velocity="1" lower="-1" upper="1"/></joint>"#
        );
    }
    s + "</robot>"
}

fn err_of(xml: &str) -> (MultibodyError, String) {
    let e = MultibodyModel::from_urdf_str(xml, RootJoint::Fixed).expect_err("must be rejected");
    let msg = e.to_string();
    (e, msg)
}

#[test]
fn urdf_rejects_a_loop() {
    let xml = urdf(
        &[("a", GOOD_LINK), ("b", GOOD_LINK), ("c", GOOD_LINK)],
        &[("j1", "revolute", "a", "b"), ("j2", "revolute", "b", "c"), ("j3", "revolute", "a", "c")],
    );
    let (e, msg) = err_of(&xml);
    assert!(matches!(e, MultibodyError::Loop { ref link, .. } if link == "c"), "{e:?}");
    assert!(msg.contains("`c`") && msg.contains("j3"), "{msg}");
    // a closed cycle with no root
    let xml =
        urdf(&[("a", GOOD_LINK), ("b", GOOD_LINK)], &[("j1", "revolute", "a", "b"), ("j2", "revolute", "b", "a")]);
    let (e, _) = err_of(&xml);
    assert!(matches!(e, MultibodyError::Loop { .. }), "{e:?}");
}

#[test]
fn urdf_rejects_a_missing_parent() {
    let xml =
        urdf(&[("a", GOOD_LINK), ("b", GOOD_LINK)], &[("j1", "revolute", "ghost", "b"), ("j0", "fixed", "a", "b")]);
    let e = MultibodyModel::from_urdf_str(&xml, RootJoint::Fixed).expect_err("must be rejected");
    let msg = e.to_string();
    assert!(msg.contains("ghost") || msg.contains("j1"), "{msg}");
    let xml = urdf(&[("a", GOOD_LINK), ("b", GOOD_LINK)], &[("j1", "revolute", "ghost", "b")]);
    let (e, msg) = err_of(&xml);
    assert!(
        matches!(e, MultibodyError::MissingParent { ref joint, ref link } if joint == "j1" && link == "ghost"),
        "{e:?}"
    );
    assert!(msg.contains("j1") && msg.contains("ghost"));
}

#[test]
fn urdf_rejects_an_unknown_joint_type() {
    let xml = urdf(&[("a", GOOD_LINK), ("b", GOOD_LINK)], &[("elbow", "hinge", "a", "b")]);
    let (e, msg) = err_of(&xml);
    assert!(
        matches!(e, MultibodyError::UnknownJointType { ref joint, ref kind } if joint == "elbow" && kind == "hinge"),
        "{e:?}"
    );
    assert!(msg.contains("elbow") && msg.contains("hinge"));
    let xml = urdf(&[("a", GOOD_LINK), ("b", GOOD_LINK)], &[("ball", "spherical", "a", "b")]);
    let (e, msg) = err_of(&xml);
    assert!(matches!(e, MultibodyError::UnsupportedJointType { .. }) && msg.contains("ball"), "{e:?}");
}

#[test]
fn urdf_rejects_zero_or_negative_mass() {
    let zero = r#"<inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>"#;
    let xml = urdf(&[("a", GOOD_LINK), ("forearm", zero)], &[("j1", "revolute", "a", "forearm")]);
    let (e, msg) = err_of(&xml);
    assert!(matches!(e, MultibodyError::NonPositiveMass { ref link, .. } if link == "forearm"), "{e:?}");
    assert!(msg.contains("forearm"));
    let neg = r#"<inertial><mass value="-2"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>"#;
    let xml = urdf(
        &[("a", GOOD_LINK), ("b", GOOD_LINK), ("tool", neg)],
        &[("j1", "revolute", "a", "b"), ("j2", "fixed", "b", "tool")],
    );
    let (e, msg) = err_of(&xml);
    assert!(matches!(e, MultibodyError::NonPositiveMass { ref link, mass } if link == "tool" && mass == -2.0), "{e:?}");
    assert!(msg.contains("tool"));
    // a massless frame on a fixed joint is fine
    let xml = urdf(
        &[("a", GOOD_LINK), ("b", GOOD_LINK), ("tcp", zero)],
        &[("j1", "revolute", "a", "b"), ("j2", "fixed", "b", "tcp")],
    );
    assert!(MultibodyModel::from_urdf_str(&xml, RootJoint::Fixed).is_ok());
}

#[test]
fn urdf_rejects_an_inertia_violating_the_triangle_inequality() {
    let bad = r#"<inertial><origin xyz="0 0 0" rpy="0.3 0.2 0.1"/><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="3"/></inertial>"#;
    let xml = urdf(&[("a", GOOD_LINK), ("wrist", bad)], &[("j1", "revolute", "a", "wrist")]);
    let (e, msg) = err_of(&xml);
    assert!(matches!(e, MultibodyError::InvalidInertia { ref link, .. } if link == "wrist"), "{e:?}");
    assert!(msg.contains("wrist") && msg.contains("triangle"), "{msg}");
    let negative =
        r#"<inertial><mass value="1"/><inertia ixx="-1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>"#;
    let xml = urdf(&[("a", GOOD_LINK), ("w2", negative)], &[("j1", "revolute", "a", "w2")]);
    let (e, msg) = err_of(&xml);
    assert!(
        matches!(e, MultibodyError::InvalidInertia { ref link, .. } if link == "w2") && msg.contains("w2"),
        "{e:?}"
    );
}

#[test]
fn urdf_inertial_origin_and_rotation_are_honoured() {
    // A link whose inertial frame is rotated and offset equals one given directly.
    let rotated = r#"<inertial><origin xyz="0.1 0.2 0.3" rpy="0 0 1.5707963267948966"/><mass value="2"/><inertia ixx="1" ixy="0" ixz="0" iyy="2" iyz="0" izz="2.5"/></inertial>"#;
    let direct = r#"<inertial><origin xyz="0.1 0.2 0.3" rpy="0 0 0"/><mass value="2"/><inertia ixx="2" ixy="0" ixz="0" iyy="1" iyz="0" izz="2.5"/></inertial>"#;
    let a = MultibodyModel::from_urdf_str(
        &urdf(&[("a", GOOD_LINK), ("b", rotated)], &[("j", "revolute", "a", "b")]),
        RootJoint::Floating,
    )
    .unwrap();
    let b = MultibodyModel::from_urdf_str(
        &urdf(&[("a", GOOD_LINK), ("b", direct)], &[("j", "revolute", "a", "b")]),
        RootJoint::Floating,
    )
    .unwrap();
    let q = a.neutral_config();
    let (mut da, mut db) = (MultibodyData::new(&a), MultibodyData::new(&b));
    let ma = crba(&a, &mut da, q.as_slice()).clone();
    let mb = crba(&b, &mut db, q.as_slice()).clone();
    assert!(rel(&ma, &mb) < 1e-12, "{ma} {mb}");
}

// ---- allocation-free hot paths ----

mod counting_alloc {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    thread_local! {
        /// Allocations made by this thread (each test runs on its own thread).
        pub static COUNT: Cell<usize> = const { Cell::new(0) };
    }

    pub struct Counting;
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, l: Layout) -> *mut u8 {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
            unsafe { System.alloc(l) }
        }
        unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
            unsafe { System.dealloc(p, l) }
        }
        unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
            unsafe { System.realloc(p, l, n) }
        }
    }

    pub fn count() -> usize {
        COUNT.with(|c| c.get())
    }
}

#[global_allocator]
static ALLOC: counting_alloc::Counting = counting_alloc::Counting;

#[test]
fn algorithms_do_not_allocate() {
    for (name, model) in models() {
        let mut data = MultibodyData::new(&model);
        let mut rng = Rng(12);
        let q = random_q(&model, &mut rng);
        let v = rng.dvec(model.nv(), 1.0);
        let a = rng.dvec(model.nv(), 1.0);
        let mut jac = DMatrix::zeros(6, model.nv());
        let mut qd = vec![0.0; model.nq()];
        let mut q1 = vec![0.0; model.nq()];
        let mut dq = vec![0.0; model.nv()];
        let frame = model.frame_id(if name.starts_with("panda") { "panda_hand" } else { "ee" }).unwrap();
        let (q, v, a) = (q.as_slice(), v.as_slice(), a.as_slice());
        let before = counting_alloc::count();
        forward_kinematics(&model, &mut data, q);
        let _ = frame_pose(&model, &data, frame);
        frame_jacobian(&model, &mut data, q, frame, &mut jac);
        crba(&model, &mut data, q);
        rnea(&model, &mut data, q, v, a);
        bias_forces(&model, &mut data, q, v);
        aba(&model, &mut data, q, v, a);
        coriolis_matrix(&model, &mut data, q, v);
        mass_coriolis_product(&model, &mut data, q, v, a, v);
        let _ = center_of_mass(&model, &mut data, q);
        let _ = momentum(&model, &mut data, q, v);
        let _ = kinetic_energy(&model, &mut data, q, v);
        generalized_inertia(&model, &mut data, q);
        generalized_jacobian(&model, &mut data, q, frame);
        config_rate(&model, q, v, &mut qd);
        integrate_config(&model, q, v, 1e-3, &mut q1);
        normalize_config(&model, &mut q1);
        config_difference_into(&model, &q1, q, &mut dq);
        let after = counting_alloc::count();
        assert_eq!(after - before, 0, "{name}: {} allocations in the hot path", after - before);
    }
}

#[test]
fn model_and_data_are_send_and_sync() {
    fn check<T: Send + Sync + Clone>() {}
    check::<MultibodyModel>();
    check::<MultibodyData>();
}
