//! Generated polytopes: the computed-torque error dynamics of an n-DOF plant whose
//! inertia is uncertain, and the check of a synthesised gain on a grid of the family.
//!
//! Under τ = M0(q)(q̈_d + u) + C0 q̇ the plant M(q) q̈ + C q̇ = τ has, linearised about
//! the reference, the error dynamics ë = G u with the input gain G = M(q)⁻¹ M0(q)
//! (= I on the nominal plant). With x = [ė; e] and the disturbance w where u enters:
//! ẋ = A x + B (u + w), A = [[0, 0], [I, 0]], B = [G; 0], and the performance output
//! z = [Q^{1/2} x; R^{1/2} u].
//!
//! The 2-link arm: G(ε, q) depends on ε (ΔM is quadratic in it) and on q through
//! cos(q2 − q1), and enters through M⁻¹, so it is not affine in ε: the polytope is the box
//! of G's four entries over ε in its range and q2 − q1 in [0, π] (the bounds from a grid,
//! widened by [`BOX_PAD`] of each range), 16 vertices. The space robot with every mass and
//! inertia scaled by s ∈ [s_lo, s_hi]: M = s M0, G = I/s, exactly the segment between
//! the vertices G = I/s_hi and G = I/s_lo (2 vertices; with scalar weights solved on
//! one coordinate, see [`crate::control::lmi::file::Generated`]).

use nalgebra::DMatrix;
use rayon::prelude::*;

use super::analysis::{StateSpace, hinf_norm_brl, spectral_abscissa};
use super::synthesis::{Polytope, Vertex};
use crate::model::Plant;
use crate::model::two_link::{TwoLink, TwoLinkParams};

/// The weights of z = [Q^{1/2} x; R^{1/2} u].
#[derive(Debug, Clone)]
pub struct ErrorWeights {
    /// Q (2n × 2n) on x = [ė; e], symmetric positive definite.
    pub q: DMatrix<f64>,
    /// R (n × n) on u, symmetric positive definite.
    pub r: DMatrix<f64>,
}

fn sym_sqrt(m: &DMatrix<f64>) -> DMatrix<f64> {
    let e = m.clone().symmetric_eigen();
    let d = e.eigenvalues.map(|x| x.max(0.0).sqrt());
    &e.eigenvectors * DMatrix::from_diagonal(&d) * e.eigenvectors.transpose()
}

/// The error system's vertex at input gain `g` (n × n).
pub fn error_vertex(g: &DMatrix<f64>, w: &ErrorWeights) -> Vertex {
    let n = g.nrows();
    let mut a = DMatrix::zeros(2 * n, 2 * n);
    a.view_mut((n, 0), (n, n)).fill_with_identity();
    let mut b = DMatrix::zeros(2 * n, n);
    b.view_mut((0, 0), (n, n)).copy_from(g);
    let mut c1 = DMatrix::zeros(3 * n, 2 * n);
    c1.view_mut((0, 0), (2 * n, 2 * n)).copy_from(&sym_sqrt(&w.q));
    let mut d12 = DMatrix::zeros(3 * n, n);
    d12.view_mut((2 * n, 0), (n, n)).copy_from(&sym_sqrt(&w.r));
    Vertex { a, b1: b.clone(), b2: b, c1, d11: DMatrix::zeros(3 * n, n), d12 }
}

/// G = M(q, ε)⁻¹ M0(q) of the 2-link arm at q = [0, angle] (only q2 − q1 matters);
/// `None` where M is singular.
pub fn two_link_input_gain(params: &TwoLinkParams, eps: f64, angle_rad: f64) -> Option<DMatrix<f64>> {
    let q = [0.0, angle_rad];
    let m0 = TwoLink::nominal(params).mass_matrix(&q);
    let m = TwoLink::true_plant(&TwoLinkParams { eps, ..params.clone() }).mass_matrix(&q);
    let g = m.try_inverse()? * m0;
    Some(DMatrix::from_fn(2, 2, |i, j| g[(i, j)]))
}

/// Fraction of each entry's range by which the grid bounds of the 2-link box are widened.
pub const BOX_PAD: f64 = 0.02;
/// Grid of the 2-link box bounds: ε points × angle points over [0, π].
const BOX_GRID: (usize, usize) = (41, 181);

/// `k` evenly spaced points from lo to hi (lo alone for k = 1).
pub fn linspace(lo: f64, hi: f64, k: usize) -> impl Iterator<Item = f64> {
    (0..k).map(move |i| if k == 1 { lo } else { lo + (hi - lo) * i as f64 / (k - 1) as f64 })
}

/// The (ε, angle, G) of a grid over ε ∈ eps and q2 − q1 ∈ [0, π]; `None` if M is singular somewhere.
pub fn two_link_grid(
    params: &TwoLinkParams,
    eps: [f64; 2],
    points: (usize, usize),
) -> Option<Vec<([f64; 2], DMatrix<f64>)>> {
    let mut out = Vec::with_capacity(points.0 * points.1);
    for e in linspace(eps[0], eps[1], points.0) {
        for angle in linspace(0.0, std::f64::consts::PI, points.1) {
            out.push(([e, angle], two_link_input_gain(params, e, angle)?));
        }
    }
    Some(out)
}

/// Entry-wise bounds (lo, hi) of the 2-link G over the ε range and every q.
pub fn two_link_gain_box(params: &TwoLinkParams, eps: [f64; 2]) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let grid = two_link_grid(params, eps, BOX_GRID)?;
    let mut lo = DMatrix::from_element(2, 2, f64::INFINITY);
    let mut hi = DMatrix::from_element(2, 2, f64::NEG_INFINITY);
    for (_, g) in &grid {
        lo = lo.zip_map(g, f64::min);
        hi = hi.zip_map(g, f64::max);
    }
    let pad = (&hi - &lo) * BOX_PAD;
    Some((&lo - &pad, &hi + &pad))
}

/// The 2^(r·c) corners of the box lo ≤ G ≤ hi (entry-wise).
pub fn box_corners(lo: &DMatrix<f64>, hi: &DMatrix<f64>) -> Vec<DMatrix<f64>> {
    let k = lo.len();
    (0..1usize << k)
        .map(|bits| {
            DMatrix::from_fn(lo.nrows(), lo.ncols(), |i, j| {
                let idx = i + j * lo.nrows();
                if bits >> idx & 1 == 1 { hi[(i, j)] } else { lo[(i, j)] }
            })
        })
        .collect()
}

/// The 2-link polytope over the ε range (16 vertices); `None` if M is singular in it.
pub fn two_link_polytope(params: &TwoLinkParams, eps: [f64; 2], w: &ErrorWeights) -> Option<Polytope> {
    let (lo, hi) = two_link_gain_box(params, eps)?;
    let vertices = box_corners(&lo, &hi).iter().map(|g| error_vertex(g, w)).collect();
    Some(Polytope::new(vertices).expect("generated vertices share one shape"))
}

/// The n-DOF polytope of M = s M0, s ∈ [s_lo, s_hi] (2 vertices, G = I/s).
pub fn scaling_polytope(n: usize, scale: [f64; 2], w: &ErrorWeights) -> Polytope {
    let vertices = scale.iter().map(|s| error_vertex(&(DMatrix::identity(n, n) / *s), w)).collect();
    Polytope::new(vertices).expect("generated vertices share one shape")
}

/// The grid check of a gain: every grid point's closed-loop eigenvalues and H∞ norm.
#[derive(Debug, Clone)]
pub struct GridCheck {
    /// Number of grid points.
    pub points: usize,
    /// Largest real part of a closed-loop eigenvalue over the grid (1/s).
    pub max_real_eigenvalue: f64,
    /// Largest closed-loop H∞ norm (bounded-real lemma, each point's γ optimal or
    /// certified), `None` if some point is unstable or its norm could not be certified.
    pub worst_norm: Option<f64>,
    /// Points stable by their eigenvalues whose norm's LMI ended neither optimal nor
    /// certified (a numerical failure, not an instability).
    pub uncertified_points: usize,
    /// Grid coordinates of the worst point (stability first, then norm).
    pub worst_at: Vec<f64>,
}

impl GridCheck {
    /// Whether every point is stable with a norm ≤ γ.
    pub fn passed(&self, gamma: f64) -> bool {
        self.worst_norm.is_some_and(|w| w <= gamma)
    }
}

/// The check of u = K x on the error systems at the grid's input gains.
pub fn grid_check<'a>(
    grid: impl Iterator<Item = (&'a [f64], &'a DMatrix<f64>)>,
    k: &DMatrix<f64>,
    w: &ErrorWeights,
) -> GridCheck {
    let mut check = GridCheck {
        points: 0,
        max_real_eigenvalue: f64::NEG_INFINITY,
        worst_norm: Some(0.0),
        uncertified_points: 0,
        worst_at: Vec::new(),
    };
    let mut worst = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    // each point's solve on the current rayon pool, then the reduction in grid order
    let grid: Vec<(&[f64], &DMatrix<f64>)> = grid.collect();
    let solved: Vec<(f64, Option<f64>)> = grid
        .par_iter()
        .map(|(_, g)| {
            let v = error_vertex(g, w);
            let closed = StateSpace { a: &v.a + &v.b2 * k, b: v.b1.clone(), c: &v.c1 + &v.d12 * k, d: v.d11.clone() };
            (spectral_abscissa(&closed.a), hinf_norm_brl(&closed).gamma)
        })
        .collect();
    for (&(at, _), (abscissa, norm)) in grid.iter().zip(solved) {
        check.points += 1;
        check.max_real_eigenvalue = check.max_real_eigenvalue.max(abscissa);
        check.worst_norm = check.worst_norm.zip(norm).map(|(a, b)| a.max(b));
        check.uncertified_points += usize::from(norm.is_none() && abscissa < 0.0);
        // unstable points rank above every stable one
        let rank = (if norm.is_none() { abscissa } else { f64::NEG_INFINITY }, norm.unwrap_or(f64::INFINITY));
        if rank > worst {
            worst = rank;
            check.worst_at = at.to_vec();
        }
    }
    check
}
