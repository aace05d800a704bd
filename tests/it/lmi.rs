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
    prob.negative("lyapunov", &(&a.transpose() * &p).sym() + &AffineMatrix::constant(&q), 0.0);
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
        prob.positive("psd", f, 0.0);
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

// --- robustness of the solve: the same answers with the data perturbed ---

/// The synthesis of a synth file's text with `edit` applied to its `[synth]` table (and
/// the vertices reversed if `reverse`): the status, γ and whether the grid check passed.
fn synth_perturbed(text: &str, edit: impl Fn(&mut toml::Table), reverse: bool) -> (Status, Option<f64>, bool) {
    let mut doc: toml::Table = text.parse().unwrap();
    edit(doc.get_mut("synth").unwrap().as_table_mut().unwrap());
    let file = detumble::control::lmi::file::SynthFile::from_toml_str(&doc.to_string()).unwrap();
    let mut vertices = file.polytope.vertices().to_vec();
    if reverse {
        vertices.reverse();
    }
    let syn = synthesise(&Polytope::new(vertices).unwrap(), file.pole_radius_rad_s);
    let passed =
        syn.k.as_ref().and_then(|k| file.check_grid(k)).is_some_and(|c| syn.gamma.is_some_and(|g| c.passed(g)));
    (syn.status, syn.gamma, passed)
}

fn scale_key(t: &mut toml::Table, key: &str, c: f64) {
    let v = t[key].as_float().unwrap();
    t.insert(key.into(), toml::Value::Float(v * c));
}

/// Every shipped synth file, as shipped and with its weights scaled by 0.5 and 2 (γ then
/// scales by √c exactly: z scales by √c, the feasible gains do not change), its vertices
/// reversed (the same γ), and a pole radius of 50 and 200 (a smaller disc can only raise
/// γ): each solve optimal or certified, its grid check passed.
#[test]
fn shipped_synth_files_solve_with_their_data_perturbed() {
    for name in ["synth_2link", "synth_space_robot"] {
        let text = std::fs::read_to_string(format!("{}/studies/{name}.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
        let solve = |edit: &dyn Fn(&mut toml::Table), reverse: bool, case: &str| {
            let (status, gamma, passed) = synth_perturbed(&text, edit, reverse);
            assert!(
                status.has_solution() && passed,
                "{name}, {case}: {status:?}, γ {gamma:?}, grid check passed {passed}"
            );
            gamma.unwrap()
        };
        let base = solve(&|_| {}, false, "as shipped");
        for c in [0.5, 2.0] {
            let g =
                solve(&|t| ["q1", "q2", "r"].iter().for_each(|k| scale_key(t, k, c)), false, &format!("weights × {c}"));
            assert!(rel(g, base * c.sqrt()) < 1e-5, "{name}, weights × {c}: γ {g}, expected {}", base * c.sqrt());
        }
        let g = solve(&|_| {}, true, "vertices reversed");
        assert!(rel(g, base) < 1e-6, "{name}, vertices reversed: γ {g} against {base}");
        let small = solve(&|t| scale_key(t, "pole_radius_rad_s", 0.5), false, "pole radius 50");
        let large = solve(&|t| scale_key(t, "pole_radius_rad_s", 2.0), false, "pole radius 200");
        assert!(
            small >= base * (1.0 - 1e-6) && base >= large * (1.0 - 1e-6),
            "{name}: γ(50) {small}, γ(100) {base}, γ(200) {large}"
        );
        eprintln!("{name}: γ {base:.9}; ρ 50: {small:.9}; ρ 200: {large:.9}");
    }
}

/// The known-answer problems with their data scaled: the bounded-real norms with C × c
/// (the norm × c), the full-information synthesis with its weights × c (γ × √c).
#[test]
fn known_answer_lmis_solve_with_their_data_scaled() {
    let lag =
        |c: f64| StateSpace { a: m(1, 1, &[-2.0]), b: m(1, 1, &[3.0]), c: m(1, 1, &[1.5 * c]), d: m(1, 1, &[0.0]) };
    let (zeta, wn) = (0.05, 3.0);
    let resonant = |c: f64| StateSpace {
        a: m(2, 2, &[0.0, 1.0, -wn * wn, -2.0 * zeta * wn]),
        b: m(2, 1, &[0.0, 1.0]),
        c: m(1, 2, &[wn * wn * c, 0.0]),
        d: m(1, 1, &[0.0]),
    };
    let peak = 1.0 / (2.0 * zeta * (1.0 - zeta * zeta).sqrt());
    for c in [0.5, 1.0, 2.0, 1e-3, 1e3] {
        for (sys, exact) in [(lag(c), 2.25 * c), (resonant(c), peak * c)] {
            let bound = hinf_norm_brl(&sys);
            assert!(bound.status.has_solution(), "C × {c}: {:?}", bound.status);
            let g = bound.gamma.unwrap();
            assert!(rel(g, exact) < 1e-6, "C × {c}: γ {g}, exact {exact}");
        }
    }
    let vertex = |c: f64| Vertex {
        a: m(2, 2, &[0.0, 1.0, 2.0, -1.0]),
        b1: m(2, 1, &[1.0, 0.5]),
        b2: m(2, 1, &[0.0, 1.0]),
        c1: m(3, 2, &[c.sqrt(), 0.0, 0.0, 2.0 * c.sqrt(), 0.0, 0.0]),
        d11: m(3, 1, &[0.0, 0.0, 0.0]),
        d12: m(3, 1, &[0.0, 0.0, (0.5 * c).sqrt()]),
    };
    let gamma = |c: f64| {
        let syn = synthesise(&Polytope::new(vec![vertex(c)]).unwrap(), Some(50.0));
        assert!(syn.status.has_solution(), "weights × {c}: {:?}", syn.status);
        syn.gamma.unwrap()
    };
    let base = gamma(1.0);
    for c in [0.5, 2.0] {
        assert!(rel(gamma(c), base * c.sqrt()) < 1e-5, "weights × {c}: γ {}, expected {}", gamma(c), base * c.sqrt());
    }
}

/// The certificate is the solver's check, not its word: a point that violates an LMI is
/// never certified (the strict X ≻ 0 margin recomputed by eigenvalues at the solution).
#[test]
fn synthesis_reports_its_certificate_margins() {
    let text = std::fs::read_to_string(format!("{}/studies/synth_2link.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let file = detumble::control::lmi::file::SynthFile::from_toml_str(&text).unwrap();
    let syn = synthesise(&file.polytope, file.pole_radius_rad_s);
    assert_eq!(syn.status, Status::Optimal, "{}", syn.solver_status);
    let x = syn.x.as_ref().unwrap();
    let lambda_min = x.clone().symmetric_eigen().eigenvalues.min();
    assert!(rel(syn.certificate.margin("x_positive"), lambda_min) < 1e-9);
    for group in ["bounded_real", "pole_disc"] {
        assert!(syn.certificate.margin(group) > 0.0, "{group}: {}", syn.certificate.margin(group));
    }
    // the published γ of this problem (cvxpy + Clarabel with a reference BLAS)
    assert!((syn.gamma.unwrap() - 1.449675).abs() < 1e-6, "γ = {:?}", syn.gamma);
}
