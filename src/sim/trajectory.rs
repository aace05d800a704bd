//! Reference trajectories (placeholder on main until the trajectory branch lands).

use crate::control::RefPoint;

/// A reference q_d(t), q̇_d(t), q̈_d(t).
pub trait Reference<const N: usize>: Send + Sync {
    /// The reference at `t` (s) into `out`.
    fn at(&self, t: f64, out: &mut RefPoint<N>);
}

/// A constant configuration at rest.
#[derive(Debug, Clone)]
pub struct Rest {
    /// The configuration (length nq).
    pub q: Vec<f64>,
}

impl<const N: usize> Reference<N> for Rest {
    fn at(&self, _t: f64, out: &mut RefPoint<N>) {
        out.q.copy_from_slice(&self.q);
        out.v.fill(0.0);
        out.a.fill(0.0);
    }
}
