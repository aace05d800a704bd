//! Analysis of LTI systems ẋ = A x + B w, z = C x + D w: the H∞ norm by the bounded-real
//! lemma (an SDP), and quadratic stability of a polytope of A matrices.
//!
//! Bounded-real lemma: ‖C (sI − A)⁻¹ B + D‖∞ ≤ γ with A Hurwitz iff some P ≻ 0 has
//! [[AᵀP + PA, PB, Cᵀ], [BᵀP, −γI, Dᵀ], [C, D, −γI]] ⪯ 0; the least such γ is the norm.
//!
//! (A bisection on the imaginary eigenvalues of the Hamiltonian matrix was tried for the
//! grid check and dropped: nalgebra's real Schur iteration stalls on some of them.)

use nalgebra::{Complex, DMatrix, Schur};

use super::expr::AffineMatrix;
use super::problem::{Certificate, Problem, Solution, Status};

/// An LTI system ẋ = A x + B w, z = C x + D w.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    /// A (n × n).
    pub a: DMatrix<f64>,
    /// B (n × m).
    pub b: DMatrix<f64>,
    /// C (p × n).
    pub c: DMatrix<f64>,
    /// D (p × m).
    pub d: DMatrix<f64>,
}

/// A bound found by an SDP: the status, and the bound only when optimal or certified.
#[derive(Debug, Clone)]
pub struct Bound {
    /// What the solver and the certificate concluded.
    pub status: Status,
    /// The solver's own status (`Solved`, `AlmostSolved`, …).
    pub solver_status: String,
    /// The eigenvalue check of the returned P and γ (`p_positive`, `bounded_real`).
    pub certificate: Certificate,
    /// The least γ, when optimal or certified: a guaranteed bound ‖T‖∞ ≤ γ (P ≻ 0 and
    /// the bounded-real LMI ≺ 0 at γ verified by eigenvalues).
    pub gamma: Option<f64>,
    /// Interior-point iterations.
    pub iterations: u32,
    /// Solve time (s).
    pub solve_time_s: f64,
}

/// Margin of P ≻ 0 in the bounded-real LMI (P ⪰ margin · I).
const BRL_P_MARGIN: f64 = 1e-9;

/// The H∞ norm of `sys` by the bounded-real lemma; `infeasible` when A is not Hurwitz
/// (found first by [`quadratic_stability`] of A alone, with its clear certificate).
///
/// The LMI is solved for the system scaled to ‖B‖_F = ‖C‖_F = 1 (B/β, C/κ, D/(βκ): the
/// norm divides by βκ exactly), then γ multiplied back, so that the margin of P ≻ 0 and
/// the solver's tolerances mean the same whatever the size of B and C (with C × 10⁻³ the
/// unscaled solve was 3·10⁻⁶ off).
pub fn hinf_norm_brl(sys: &StateSpace) -> Bound {
    let pre = stability_problem(std::slice::from_ref(&sys.a)).solve();
    if !pre.status.has_solution() {
        let (iterations, solve_time_s) = (pre.iterations, pre.solve_time_s);
        return Bound { gamma: None, iterations, solve_time_s, ..Bound::of(pre) };
    }
    let size = |m: &DMatrix<f64>| if m.norm() > 0.0 { m.norm() } else { 1.0 };
    let (beta, kappa) = (size(&sys.b), size(&sys.c));
    let scaled = StateSpace { a: sys.a.clone(), b: &sys.b / beta, c: &sys.c / kappa, d: &sys.d / (beta * kappa) };
    let mut bound = brl_bound(&scaled);
    bound.gamma = bound.gamma.map(|g| g * beta * kappa);
    Bound {
        iterations: pre.iterations + bound.iterations,
        solve_time_s: pre.solve_time_s + bound.solve_time_s,
        ..bound
    }
}

/// The least γ of the bounded-real LMI of `sys` (A Hurwitz).
fn brl_bound(sys: &StateSpace) -> Bound {
    let (n, m, p) = (sys.a.nrows(), sys.b.ncols(), sys.c.nrows());
    let mut prob = Problem::new();
    let pv = prob.symmetric(n);
    let gamma = prob.scalar();
    let neg_gamma = gamma.scaled(-1.0);
    let lmi = AffineMatrix::symmetric_block(&[
        vec![(&sys.a.transpose() * &pv).sym(), pv.times(&sys.b), AffineMatrix::constant(&sys.c.transpose())],
        vec![AffineMatrix::scaled_identity(m, &neg_gamma), AffineMatrix::constant(&sys.d.transpose())],
        vec![AffineMatrix::scaled_identity(p, &neg_gamma)],
    ]);
    prob.negative("bounded_real", lmi, 0.0);
    prob.positive("p_positive", pv, BRL_P_MARGIN);
    prob.minimise(gamma);
    Bound::of(prob.solve())
}

impl Bound {
    /// The bound of one solve: its status, certificate and certified γ.
    fn of(sol: Solution) -> Bound {
        Bound {
            gamma: sol.certified_objective(),
            status: sol.status,
            solver_status: sol.solver_status,
            certificate: sol.certificate,
            iterations: sol.iterations,
            solve_time_s: sol.solve_time_s,
        }
    }
}

/// Whether the A matrices share a quadratic Lyapunov function: some P ⪰ I with
/// AᵢᵀP + PAᵢ ⪯ −I for all i (homogeneous, so any strict solution scales to these margins).
/// `optimal` means quadratically stable, `infeasible` means not.
pub fn quadratic_stability(a: &[DMatrix<f64>]) -> Status {
    stability_problem(a).solve().status
}

fn stability_problem(a: &[DMatrix<f64>]) -> Problem {
    let n = a.first().map_or(0, |a| a.nrows());
    let mut prob = Problem::new();
    let p = prob.symmetric(n);
    for ai in a {
        prob.negative("lyapunov", (&ai.transpose() * &p).sym(), 1.0);
    }
    prob.positive("p_positive", p, 1.0);
    prob
}

/// The eigenvalues of `m` by a real Schur decomposition, `None` if the QR iteration does
/// not converge (nalgebra's `complex_eigenvalues` iterates without a limit); where it
/// stalls, that of m + σ I (σ = ‖m‖_F / 7) is tried, its eigenvalues shifted back.
pub fn eigenvalues(m: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    let n = m.nrows();
    let max_iterations = 1000 * n.max(1);
    let schur = |m: DMatrix<f64>| -> Option<Vec<Complex<f64>>> {
        Schur::try_new(m, f64::EPSILON, max_iterations).map(|s| s.complex_eigenvalues().iter().copied().collect())
    };
    schur(m.clone()).or_else(|| {
        let sigma = m.norm() / 7.0;
        let shifted = schur(m + DMatrix::<f64>::identity(n, n) * sigma)?;
        Some(shifted.into_iter().map(|l| l - sigma).collect())
    })
}

/// Largest real part of the eigenvalues of `a` (1/s), NaN if they cannot be computed.
pub fn spectral_abscissa(a: &DMatrix<f64>) -> f64 {
    eigenvalues(a).map_or(f64::NAN, |ls| ls.iter().map(|l| l.re).fold(f64::NEG_INFINITY, f64::max))
}
