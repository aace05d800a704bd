//! The LMI layer: known answers (bounded-real norms, the Lyapunov LMI, full-information
//! synthesis against the Riccati γ-iteration, an uncontrollable unstable mode), the
//! vectorisation on its own, and the 2-link polytope containing its family.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT::NonnegativeConeT,
    SupportedConeT::ZeroConeT,
};
use nalgebra::DMatrix;

use detumble::control::care::solve_care;
use detumble::control::care::solve_lyapunov;
use detumble::control::lmi::analysis::{StateSpace, hinf_norm_brl, quadratic_stability, spectral_abscissa};
use detumble::control::lmi::generated::{ErrorWeights, two_link_input_gain, two_link_polytope};
use detumble::control::lmi::synthesis::{Polytope, Vertex, synthesise};
use detumble::control::lmi::{Affine, AffineMatrix, Problem, Status, svec};
use detumble::model::two_link::TwoLinkParams;

fn m(r: usize, c: usize, v: &[f64]) -> DMatrix<f64> {
    DMatrix::from_row_slice(r, c, v)
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn brl_norm_of_first_order_lag_is_cb_over_a() {
    let (a, b, c) = (-2.0, 3.0, 1.5);
    let sys = StateSpace { a: m(1, 1, &[a]), b: m(1, 1, &[b]), c: m(1, 1, &[c]), d: m(1, 1, &[0.0]) };
    let bound = hinf_norm_brl(&sys);
    assert_eq!(bound.status, Status::Optimal);
    let gamma = bound.gamma.unwrap();
    let exact = (c * b / a).abs();
    assert!(rel(gamma, exact) < 1e-6, "γ = {gamma}, |cb/a| = {exact}");
}

#[test]
fn brl_norm_of_lightly_damped_second_order_is_its_peak() {
    let (zeta, wn) = (0.05, 3.0);
    let sys = StateSpace {
        a: m(2, 2, &[0.0, 1.0, -wn * wn, -2.0 * zeta * wn]),
        b: m(2, 1, &[0.0, 1.0]),
        c: m(1, 2, &[wn * wn, 0.0]),
        d: m(1, 1, &[0.0]),
    };
    let peak = 1.0 / (2.0 * zeta * (1.0 - zeta * zeta).sqrt());
    let bound = hinf_norm_brl(&sys);
    let gamma = bound.gamma.expect("optimal");
    assert!(rel(gamma, peak) < 1e-6, "γ = {gamma}, peak = {peak}");
}

#[test]
fn brl_of_an_unstable_system_has_no_norm() {
    let sys = StateSpace { a: m(1, 1, &[0.5]), b: m(1, 1, &[1.0]), c: m(1, 1, &[1.0]), d: m(1, 1, &[0.0]) };
    let bound = hinf_norm_brl(&sys);
    assert_eq!(bound.status, Status::Infeasible);
    assert_eq!(bound.gamma, None);
}

#[test]
fn minimum_trace_lyapunov_lmi_is_the_lyapunov_solution() {
    let a = m(3, 3, &[-1.0, 2.0, 0.0, -0.5, -3.0, 1.0, 0.2, 0.0, -0.7]);
    let q = m(3, 3, &[2.0, 0.3, 0.0, 0.3, 1.0, -0.2, 0.0, -0.2, 1.5]);
    let mut prob = Problem::new();
    let p = prob.symmetric(3);
    prob.negative(&(&a.transpose() * &p).sym() + &AffineMatrix::constant(&q), 0.0);
    prob.minimise(p.trace());
    let sol = prob.solve();
    assert_eq!(sol.status, Status::Optimal);
    let p_lmi = sol.matrix(&p).unwrap();
    let p_lyap = solve_lyapunov(&a, &q).unwrap();
    let err = (&p_lmi - &p_lyap).norm() / p_lyap.norm();
    assert!(err < 1e-6, "‖P_lmi − P_lyap‖/‖P_lyap‖ = {err:e}");
}

/// Full information: ẋ = A x + B1 w + B2 u, z = [Q^{1/2} x; R^{1/2} u]; the optimal γ is
/// where the stabilising P ⪰ 0 of Aᵀ P + P A + Q − P (B2 R⁻¹ B2ᵀ − γ⁻² B1 B1ᵀ) P = 0 ceases to exist.
#[test]
fn full_information_synthesis_matches_riccati_gamma_iteration() {
    let a = m(2, 2, &[0.0, 1.0, 2.0, -1.0]);
    let b1 = m(2, 1, &[1.0, 0.5]);
    let b2 = m(2, 1, &[0.0, 1.0]);
    let q = m(2, 2, &[1.0, 0.0, 0.0, 4.0]);
    let r = 0.5;
    let riccati_ok = |gamma: f64| {
        let s = &b2 * b2.transpose() / r - &b1 * b1.transpose() / (gamma * gamma);
        solve_care(&a, &s, &q).is_ok_and(|sol| sol.p.symmetric_eigen().eigenvalues.min() > -1e-9)
    };
    let (mut lo, mut hi) = (1e-3, 1e3);
    assert!(!riccati_ok(lo) && riccati_ok(hi));
    while hi - lo > 1e-10 * hi {
        let mid = 0.5 * (lo + hi);
        if riccati_ok(mid) { hi = mid } else { lo = mid }
    }
    let vertex = Vertex {
        a: a.clone(),
        b1: b1.clone(),
        b2: b2.clone(),
        c1: m(3, 2, &[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]),
        d11: m(3, 1, &[0.0, 0.0, 0.0]),
        d12: m(3, 1, &[0.0, 0.0, r.sqrt()]),
    };
    let syn = synthesise(&Polytope::new(vec![vertex.clone()]).unwrap(), None);
    assert_eq!(syn.status, Status::Optimal);
    let gamma = syn.gamma.unwrap();
    eprintln!("γ_LMI = {gamma}, γ_Riccati = {hi}, iterations {}, {:.1} ms", syn.iterations, syn.solve_time_s * 1e3);
    assert!(rel(gamma, hi) < 1e-5, "γ_LMI = {gamma}, γ_Riccati = {hi}");
    // here the optimum is reached only by a gain that grows without bound (X → singular):
    // K is finite but large, and stabilising
    let k = syn.k.unwrap();
    assert!(spectral_abscissa(&(&a + &b2 * &k)) < 0.0);
}

#[test]
fn unstable_uncontrollable_mode_is_infeasible() {
    let vertex = Vertex {
        a: m(2, 2, &[1.0, 0.0, 0.0, -1.0]),
        b1: m(2, 1, &[1.0, 1.0]),
        b2: m(2, 1, &[0.0, 1.0]),
        c1: m(3, 2, &[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]),
        d11: m(3, 1, &[0.0, 0.0, 0.0]),
        d12: m(3, 1, &[0.0, 0.0, 1.0]),
    };
    let syn = synthesise(&Polytope::new(vec![vertex]).unwrap(), None);
    assert_eq!(syn.status, Status::Infeasible);
    assert!(syn.gamma.is_none() && syn.k.is_none());
}

#[test]
fn quadratic_stability_of_polytopes() {
    // both stable, a common P exists (P = I: both symmetric parts negative definite)
    let stable = [m(2, 2, &[-1.0, 0.5, -0.5, -1.0]), m(2, 2, &[-2.0, 0.0, 0.3, -1.0])];
    assert_eq!(quadratic_stability(&stable), Status::Optimal);
    // each vertex stable, but their midpoint is not: no common Lyapunov function
    let a1 = m(2, 2, &[-0.1, 10.0, -0.1, -0.1]);
    let a2 = m(2, 2, &[-0.1, -0.1, 10.0, -0.1]);
    let mid = (&a1 + &a2) * 0.5;
    assert!(spectral_abscissa(&mid) > 0.0);
    assert_eq!(quadratic_stability(&[a1, a2]), Status::Infeasible);
}

// --- vectorisation ---

#[test]
fn svec_is_the_scaled_upper_triangle_column_by_column() {
    let x = m(3, 3, &[1.0, 2.0, 4.0, 2.0, 3.0, 5.0, 4.0, 5.0, 6.0]);
    let s = std::f64::consts::SQRT_2;
    assert_eq!(svec(&x), vec![1.0, 2.0 * s, 3.0, 4.0 * s, 5.0 * s, 6.0]);
}

#[test]
fn svec_preserves_the_trace_inner_product() {
    let x = m(3, 3, &[1.0, -2.0, 0.5, -2.0, 3.0, 0.7, 0.5, 0.7, -1.0]);
    let y = m(3, 3, &[2.0, 0.1, -1.5, 0.1, 0.4, 2.2, -1.5, 2.2, 1.0]);
    let dot: f64 = svec(&x).iter().zip(svec(&y)).map(|(a, b)| a * b).sum();
    assert!((dot - (&x * &y).trace()).abs() < 1e-12);
}

#[test]
fn symmetric_variable_shares_mirrored_entries() {
    let mut prob = Problem::new();
    let x = prob.symmetric(4);
    assert_eq!(prob.n_vars(), 10);
    for i in 0..4 {
        for j in 0..4 {
            assert_eq!(x.entry(i, j), x.entry(j, i));
        }
    }
    let all: std::collections::BTreeSet<_> =
        (0..4).flat_map(|j| (0..=j).map(move |i| (i, j))).map(|(i, j)| x.entry(i, j).terms()[0].0).collect();
    assert_eq!(all.len(), 10);
}

/// max t s.t. [[1, 0, t], [0, 4, 0], [t, 0, 9]] ⪰ 0 is t = 3; a wrong order or a missing
/// √2 puts t elsewhere or scales its bound (6, 2, 3/√2, …).
#[test]
fn off_diagonal_placement_reaches_the_solver_unchanged() {
    for (row, col, bound) in [(0, 2, 3.0), (1, 2, 6.0), (0, 1, 2.0)] {
        let mut prob = Problem::new();
        let t = prob.scalar();
        let f = AffineMatrix::from_fn(3, 3, |i, j| {
            if (i, j) == (row, col) || (j, i) == (row, col) {
                t.clone()
            } else if i == j {
                Affine::constant([1.0, 4.0, 9.0][i])
            } else {
                Affine::default()
            }
        });
        prob.positive(f, 0.0);
        prob.minimise(t.scaled(-1.0));
        let sol = prob.solve();
        let got = sol.value(&t).expect("optimal");
        assert!(rel(got, bound) < 1e-6, "entry ({row}, {col}): t = {got}, expected {bound}");
    }
}

// --- the 2-link polytope contains its family ---

/// Whether `g` is a convex combination of `corners` (an LP: λ ≥ 0, Σλ = 1, Σ λₖ Gₖ = G).
fn in_convex_hull(g: &DMatrix<f64>, corners: &[DMatrix<f64>]) -> bool {
    let k = corners.len();
    let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
    let mut b = Vec::new();
    for e in 0..g.len() {
        for (j, c) in corners.iter().enumerate() {
            rows.push(e);
            cols.push(j);
            vals.push(c.as_slice()[e]);
        }
        b.push(g.as_slice()[e]);
    }
    for j in 0..k {
        rows.push(g.len());
        cols.push(j);
        vals.push(1.0);
        rows.push(g.len() + 1 + j);
        cols.push(j);
        vals.push(-1.0);
    }
    b.push(1.0);
    b.extend(std::iter::repeat_n(0.0, k));
    let a = CscMatrix::new_from_triplets(b.len(), k, rows, cols, vals);
    let p = CscMatrix::zeros((k, k));
    let cones = [ZeroConeT(g.len() + 1), NonnegativeConeT(k)];
    let settings = DefaultSettingsBuilder::default().verbose(false).build().unwrap();
    let mut solver = DefaultSolver::new(&p, &vec![0.0; k], &a, &b, &cones, settings).unwrap();
    solver.solve();
    solver.solution.status == SolverStatus::Solved
}

#[test]
fn two_link_polytope_contains_its_family() {
    let params = TwoLinkParams::default();
    let w = ErrorWeights {
        q: DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&[1.0, 1.0, 900.0, 900.0])),
        r: DMatrix::identity(2, 2),
    };
    let eps = [0.0, 1.0];
    let poly = two_link_polytope(&params, eps, &w).unwrap();
    let v0 = &poly.vertices()[0];
    // the vertices differ only in B = [G; 0] (b1 = b2)
    for v in poly.vertices() {
        assert_eq!((&v.a, &v.c1, &v.d11, &v.d12), (&v0.a, &v0.c1, &v0.d11, &v0.d12));
        assert_eq!(v.b1, v.b2);
        assert_eq!(v.b1.rows(2, 2), DMatrix::zeros(2, 2));
    }
    let corners: Vec<DMatrix<f64>> = poly.vertices().iter().map(|v| v.b2.rows(0, 2).into_owned()).collect();
    let mut x = 0x9e3779b97f4a7c15u64;
    let mut uniform = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..200 {
        let e = eps[0] + (eps[1] - eps[0]) * uniform();
        let q = [6.0 * uniform() - 3.0, 6.0 * uniform() - 3.0];
        let g = two_link_input_gain(&params, e, q[1] - q[0]).unwrap();
        assert!(in_convex_hull(&g, &corners), "ε = {e}, q = {q:?}: G = {g} outside the polytope");
    }
    // the LP can say no: a system well outside the family
    let outside = two_link_input_gain(&params, 1.0, 0.0).unwrap() * 1.5;
    assert!(!in_convex_hull(&outside, &corners));
}
