//! What a URDF plant reports of its reference, sampled along it: β1 of backstepping
//! (Theorem 1 asks β1 ≥ sup_q ‖ΔM(q)‖₂, ΔM = M_true − M0, eq. 40; where no closed form is
//! known, the 2-link arm's of eq. 66, the bound is sampled on the model the design acts
//! on: the joints' H* under a free-floating base, the full M otherwise), and the smallest
//! manipulability √det(J Jᵀ) of the arm (J the end-effector Jacobian of the joints: base
//! held for a fixed or free-flying base, the generalized Jacobian J* under a free-floating one).

use crate::config_error::ConfigError;
use crate::control::RefPoint;
use crate::model::Plant;
use nalgebra::SMatrix;

use crate::model::space_robot::{GeneralizedArm, SpaceRobotMode};
use crate::model::urdf_plant::{UrdfParams, UrdfPlants};
use crate::sim::trajectory::{Reference, ReferenceConfig, build_reference, pseudo_inverse};

/// Number of configurations [`sample_along`] evaluates along a reference.
pub const BOUND_SAMPLES: usize = 201;

/// What [`sample_along`] finds along a reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathSamples {
    /// max ‖M_true(q) − M0(q)‖₂ over the samples (kg·m²): backstepping's default β1.
    pub mass_bound: f64,
    /// min √det(J Jᵀ) over the samples (m³ for a revolute 6-row Jacobian: mixed units).
    pub min_manipulability: f64,
}

/// [`PathSamples`] over [`BOUND_SAMPLES`] configurations evenly spaced in time over
/// [0, duration_s] along the reference `r`. Sampled extremes: a larger ‖ΔM‖ or a smaller
/// manipulability between two samples (1/200 of the run apart) can be missed.
pub fn sample_along(
    p: &UrdfParams,
    r: &ReferenceConfig,
    dt_s: f64,
    duration_s: f64,
) -> Result<PathSamples, ConfigError> {
    Ok(match p.build("plant")? {
        UrdfPlants::Fixed6(mut n, mut t) => {
            let qs = samples(&*build_reference::<6, _>(r, dt_s, duration_s, &n, Some(&n))?, duration_s);
            let min_manipulability = min_manipulability(&qs, |q| n.ee_jacobian(q));
            PathSamples { mass_bound: max_mass_difference::<6, _>(&mut t, &mut n, &qs), min_manipulability }
        }
        UrdfPlants::Fixed7(mut n, mut t) => {
            let qs = samples(&*build_reference::<7, _>(r, dt_s, duration_s, &n, Some(&n))?, duration_s);
            let min_manipulability = min_manipulability(&qs, |q| n.ee_jacobian(q));
            PathSamples { mass_bound: max_mass_difference::<7, _>(&mut t, &mut n, &qs), min_manipulability }
        }
        UrdfPlants::Floating(mut n, mut t) => {
            let qs = samples(&*build_reference::<13, _>(r, dt_s, duration_s, &n, Some(&n))?, duration_s);
            let free_floating = n.mode() == SpaceRobotMode::FreeFloating;
            let min = min_manipulability(&qs, |q| {
                if free_floating {
                    n.generalized_jacobian(q)
                } else {
                    n.ee_jacobian(q).fixed_columns::<7>(6).into_owned()
                }
            });
            let mass_bound = if free_floating {
                max_mass_difference::<7, _>(&mut GeneralizedArm::new(t), &mut GeneralizedArm::new(n), &qs)
            } else {
                max_mass_difference::<13, _>(&mut t, &mut n, &qs)
            };
            PathSamples { mass_bound, min_manipulability: min }
        }
    })
}

/// min over `qs` of √det(J Jᵀ), 0 where J Jᵀ is singular.
fn min_manipulability<const M: usize>(qs: &[Vec<f64>], mut jacobian: impl FnMut(&[f64]) -> SMatrix<f64, 6, M>) -> f64 {
    qs.iter().map(|q| pseudo_inverse(&jacobian(q)).map_or(0.0, |(_, m)| m)).fold(f64::INFINITY, f64::min)
}

/// The reference's configuration at [`BOUND_SAMPLES`] times evenly spaced over [0, duration_s].
fn samples<const N: usize>(r: &dyn Reference<N>, duration_s: f64) -> Vec<Vec<f64>> {
    let mut point = RefPoint::<N>::at_rest(Vec::new());
    (0..BOUND_SAMPLES)
        .map(|k| {
            r.at(duration_s * k as f64 / (BOUND_SAMPLES - 1) as f64, &mut point);
            point.q.clone()
        })
        .collect()
}

/// max over `qs` of the spectral norm ‖M_a(q) − M_b(q)‖₂ (the largest |eigenvalue| of the
/// symmetric difference).
fn max_mass_difference<const N: usize, P: Plant<N>>(a: &mut P, b: &mut P, qs: &[Vec<f64>]) -> f64 {
    let norm = |q: &Vec<f64>, a: &mut P, b: &mut P| {
        let d = a.mass_matrix(q) - b.mass_matrix(q);
        nalgebra::DMatrix::from_column_slice(N, N, d.as_slice()).symmetric_eigen().eigenvalues.amax()
    };
    qs.iter().map(|q| norm(q, a, b)).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::trajectory::JointQuinticParams;

    /// Scaling every mass and inertia by 1 + δ scales M by 1 + δ: ΔM = δ M0 and the bound
    /// is δ max_q λ_max(M0(q)), here at the single configuration of a rest reference.
    #[test]
    fn a_uniform_scaling_gives_delta_times_the_largest_eigenvalue() {
        let text = format!(
            "urdf = {:?}\nbase = \"fixed\"\nee_frame = \"panda_hand_tcp\"\nmass_factor = 1.25\ninertia_factor = 1.25",
            concat!(env!("CARGO_MANIFEST_DIR"), "/models/panda_arm.urdf")
        );
        let p: UrdfParams = toml::from_str(&text).unwrap();
        let UrdfPlants::Fixed7(mut n, _) = p.build("plant").unwrap() else { panic!("7 joints, fixed") };
        let q = [0.0; 7];
        let m0 = n.mass_matrix(&q);
        let expected = 0.25 * m0.symmetric_eigen().eigenvalues.max();
        let bound = sample_along(&p, &ReferenceConfig::Rest, 1e-3, 1.0).unwrap().mass_bound;
        assert!((bound - expected).abs() < 1e-12 * expected, "{bound} vs {expected}");
        // along a move the bound is the largest over the samples: at least the rest value
        let moving = ReferenceConfig::JointQuintic(JointQuinticParams {
            start_rad: q.to_vec(),
            end_rad: vec![0.5, -0.5, 0.5, -1.5, 0.5, 1.5, 0.5],
            move_s: 1.0,
        });
        assert!(sample_along(&p, &moving, 1e-3, 1.0).unwrap().mass_bound >= bound);
    }
}
