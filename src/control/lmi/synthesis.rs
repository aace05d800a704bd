//! Polytopic state-feedback H∞ synthesis with a common Lyapunov matrix.
//!
//! Vertices ẋ = Aᵢ x + B1ᵢ w + B2ᵢ u, z = C1ᵢ x + D11ᵢ w + D12ᵢ u; feedback u = K x.
//! With X = P⁻¹ ≻ 0 and W = K X, the bounded-real lemma of each closed-loop vertex is
//!
//! ```text
//! [[Aᵢ X + X Aᵢᵀ + B2ᵢ W + Wᵀ B2ᵢᵀ,  B1ᵢ,  X C1ᵢᵀ + Wᵀ D12ᵢᵀ],
//!  [B1ᵢᵀ,                           −γ I,  D11ᵢᵀ            ],
//!  [C1ᵢ X + D12ᵢ W,                 D11ᵢ,  −γ I             ]]  ≺ 0,
//! ```
//!
//! affine in (X, W, γ); minimise γ, then K = W X⁻¹. Every system in the convex hull of
//! the vertices then has ‖T_zw‖∞ < γ with the common P = X⁻¹ (quadratic stability).
//!
//! The infimum of γ is often reached only as K grows without bound (X → singular): with
//! a matched disturbance it is √λ_max(R) on the nominal plant, approached by infinite
//! gain. A pole region bounds the gain: with a radius ρ (1/s), the LMI
//! [[−ρ X, Aᵢ X + B2ᵢ W], [·, −ρ X]] ≺ 0 at every vertex puts the closed-loop eigenvalues
//! of the whole polytope in the disc |λ| < ρ (Chilali & Gahinet 1996), with the same X.

use nalgebra::DMatrix;

use super::expr::AffineMatrix;
use super::problem::{Certificate, Problem, Solution, Status};

/// One vertex of the polytope (A, B1, B2, C1, D11, D12).
#[derive(Debug, Clone, PartialEq)]
pub struct Vertex {
    /// A (n × n).
    pub a: DMatrix<f64>,
    /// B1 (n × n_w), disturbance input.
    pub b1: DMatrix<f64>,
    /// B2 (n × n_u), control input.
    pub b2: DMatrix<f64>,
    /// C1 (n_z × n), performance output.
    pub c1: DMatrix<f64>,
    /// D11 (n_z × n_w).
    pub d11: DMatrix<f64>,
    /// D12 (n_z × n_u).
    pub d12: DMatrix<f64>,
}

/// A wrong matrix shape in a polytope: which vertex, which matrix, its shape and the required one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("vertex {vertex}: {matrix} is {got:?}, needs {required:?}")]
pub struct ShapeError {
    /// Index of the vertex.
    pub vertex: usize,
    /// Which matrix (`a`, `b1`, …).
    pub matrix: &'static str,
    /// Its shape (rows, columns).
    pub got: (usize, usize),
    /// The shape it needs.
    pub required: (usize, usize),
}

/// A polytope of systems of one shape, at least one vertex.
#[derive(Debug, Clone)]
pub struct Polytope {
    vertices: Vec<Vertex>,
}

impl Polytope {
    /// Check every vertex against the first one's dimensions (n from A, n_w from B1,
    /// n_u from B2, n_z from C1).
    pub fn new(vertices: Vec<Vertex>) -> Result<Polytope, ShapeError> {
        let Some(v0) = vertices.first() else {
            return Err(ShapeError { vertex: 0, matrix: "a", got: (0, 0), required: (1, 1) });
        };
        let (n, nw, nu, nz) = (v0.a.nrows(), v0.b1.ncols(), v0.b2.ncols(), v0.c1.nrows());
        for (i, v) in vertices.iter().enumerate() {
            let shapes = [
                ("a", v.a.shape(), (n, n)),
                ("b1", v.b1.shape(), (n, nw)),
                ("b2", v.b2.shape(), (n, nu)),
                ("c1", v.c1.shape(), (nz, n)),
                ("d11", v.d11.shape(), (nz, nw)),
                ("d12", v.d12.shape(), (nz, nu)),
            ];
            for (matrix, got, required) in shapes {
                if got != required || n == 0 {
                    return Err(ShapeError { vertex: i, matrix, got, required });
                }
            }
        }
        Ok(Polytope { vertices })
    }

    /// The vertices.
    pub fn vertices(&self) -> &[Vertex] {
        &self.vertices
    }
}

/// Margins of the strict inequalities: X ⪰ margin · I and each vertex LMI ⪯ −margin · I.
pub const SYNTHESIS_MARGIN: f64 = 1e-7;

/// The synthesis result: the status, and γ, K, X only when optimal or certified;
/// iterations and time of both solves (stabilisability, then γ).
#[derive(Debug, Clone)]
pub struct Synthesis {
    /// What the solver and the certificate concluded.
    pub status: Status,
    /// The solver's own status of the last solve (`Solved`, `AlmostSolved`, …).
    pub solver_status: String,
    /// The eigenvalue check of the last solve's point.
    pub certificate: Certificate,
    /// The least γ over the polytope: the certified bound (the solver's γ, or that γ
    /// raised by at most [`super::problem::RELAX_MAX`] relative where rounding required).
    pub gamma: Option<f64>,
    /// K = W X⁻¹ (n_u × n).
    pub k: Option<DMatrix<f64>>,
    /// The common X = P⁻¹.
    pub x: Option<DMatrix<f64>>,
    /// Interior-point iterations.
    pub iterations: u32,
    /// Solve time (s).
    pub solve_time_s: f64,
}

/// Whether one X ≻ 0 and W make every Aᵢ X + X Aᵢᵀ + B2ᵢ W + Wᵀ B2ᵢᵀ ≺ 0 (quadratic
/// stabilisability): posed with unit margins (X ⪰ I, ⪯ −I; homogeneous in (X, W), so any
/// strict solution scales to them), an infeasible polytope is infeasible by a clear
/// certificate. The γ problem is feasible iff this is (for γ large the rest of the LMI
/// is dominated by its (1, 1) block).
pub fn quadratic_stabilisability(polytope: &Polytope, pole_radius: Option<f64>) -> Status {
    stabilisability_problem(polytope, pole_radius).solve().status
}

fn stabilisability_problem(polytope: &Polytope, pole_radius: Option<f64>) -> Problem {
    let v0 = &polytope.vertices[0];
    let mut prob = Problem::new();
    let x = prob.symmetric(v0.a.nrows());
    let w = prob.full(v0.b2.ncols(), v0.a.nrows());
    for v in &polytope.vertices {
        prob.negative("stabilising", (&(&v.a * &x) + &(&v.b2 * &w)).sym(), 1.0);
    }
    add_pole_disc(&mut prob, polytope, &x, &w, pole_radius, 1.0);
    prob.positive("x_positive", x, 1.0);
    prob
}

/// [[−X, (Aᵢ X + B2ᵢ W)/ρ], [·, −X]] ⪯ −(margin/ρ) I at every vertex: the disc LMI with
/// its margin, divided by ρ (the same feasible set; homogeneous in X, W).
fn add_pole_disc(
    prob: &mut Problem,
    polytope: &Polytope,
    x: &AffineMatrix,
    w: &AffineMatrix,
    radius: Option<f64>,
    margin: f64,
) {
    let Some(rho) = radius else { return };
    let minus_x = -x;
    let per_rho = DMatrix::identity(x.nrows(), x.nrows()) / rho;
    for v in &polytope.vertices {
        let ax_bw = &per_rho * &(&(&v.a * x) + &(&v.b2 * w));
        prob.negative(
            "pole_disc",
            AffineMatrix::symmetric_block(&[vec![minus_x.clone(), ax_bw], vec![minus_x.clone()]]),
            margin / rho,
        );
    }
}

/// Minimise γ over the polytope, with the closed-loop poles in the disc of `pole_radius`
/// (1/s) if given (see the module doc); first [`quadratic_stabilisability`] (with the
/// same disc), whose `infeasible` is the answer.
pub fn synthesise(polytope: &Polytope, pole_radius: Option<f64>) -> Synthesis {
    let pre = stabilisability_problem(polytope, pole_radius).solve();
    if !pre.status.has_solution() {
        return Synthesis::without_solution(pre);
    }
    let v0 = &polytope.vertices[0];
    let (n, nw, nu, nz) = (v0.a.nrows(), v0.b1.ncols(), v0.b2.ncols(), v0.c1.nrows());
    let mut prob = Problem::new();
    let x = prob.symmetric(n);
    let w = prob.full(nu, n);
    let gamma = prob.scalar();
    let neg_gamma = gamma.scaled(-1.0);
    for v in &polytope.vertices {
        let ax_bw = &(&v.a * &x) + &(&v.b2 * &w);
        let cx_dw = &(&v.c1 * &x) + &(&v.d12 * &w);
        let lmi = AffineMatrix::symmetric_block(&[
            vec![ax_bw.sym(), AffineMatrix::constant(&v.b1), cx_dw.transpose()],
            vec![AffineMatrix::scaled_identity(nw, &neg_gamma), AffineMatrix::constant(&v.d11.transpose())],
            vec![AffineMatrix::scaled_identity(nz, &neg_gamma)],
        ]);
        prob.negative("bounded_real", lmi, SYNTHESIS_MARGIN);
    }
    add_pole_disc(&mut prob, polytope, &x, &w, pole_radius, SYNTHESIS_MARGIN);
    prob.positive("x_positive", x.clone(), SYNTHESIS_MARGIN);
    prob.minimise(gamma.clone());
    let sol = prob.solve();
    let xv = sol.matrix(&x);
    let k = match (&xv, sol.matrix(&w)) {
        (Some(xv), Some(wv)) => xv.clone().try_inverse().map(|xi| wv * xi),
        _ => None,
    };
    let status = match (&sol.status, &k) {
        (s, None) if s.has_solution() => Status::NumericalFailure("X singular at the solution".into()),
        (s, _) => s.clone(),
    };
    let solved = status.has_solution();
    Synthesis {
        gamma: sol.certified_objective().filter(|_| solved),
        k: k.filter(|_| solved),
        x: xv.filter(|_| solved),
        status,
        solver_status: sol.solver_status,
        certificate: sol.certificate,
        iterations: pre.iterations + sol.iterations,
        solve_time_s: pre.solve_time_s + sol.solve_time_s,
    }
}

impl Synthesis {
    /// The result of a stabilisability solve that found no point: its status, no numbers.
    fn without_solution(pre: Solution) -> Synthesis {
        Synthesis {
            status: pre.status,
            solver_status: pre.solver_status,
            certificate: pre.certificate,
            gamma: None,
            k: None,
            x: None,
            iterations: pre.iterations,
            solve_time_s: pre.solve_time_s,
        }
    }
}
