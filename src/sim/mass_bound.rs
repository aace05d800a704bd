//! β1 of backstepping on a URDF plant (Theorem 1 asks β1 ≥ sup_q ‖ΔM(q)‖₂, ΔM = M_true − M0,
//! eq. 40): where no closed form is known (the 2-link arm's, eq. 66), the bound is
//! sampled along the run's reference, on the model the design acts on (the joints' H*
//! under a free-floating base, the full M otherwise).

use crate::config_error::ConfigError;
use crate::control::RefPoint;
use crate::model::Plant;
use crate::model::space_robot::{GeneralizedArm, SpaceRobotMode};
use crate::model::urdf_plant::{UrdfParams, UrdfPlants};
use crate::sim::trajectory::{Reference, ReferenceConfig, build_reference};

/// Number of configurations [`sampled_mass_bound`] evaluates along a reference.
pub const BOUND_SAMPLES: usize = 201;

/// max ‖M_true(q) − M0(q)‖₂ (kg·m²) over [`BOUND_SAMPLES`] configurations evenly spaced
/// in time over [0, duration_s] along the reference `r`. A sampled sup: it can miss a
/// larger value between two samples (1/200 of the run apart).
pub fn sampled_mass_bound(p: &UrdfParams, r: &ReferenceConfig, dt_s: f64, duration_s: f64) -> Result<f64, ConfigError> {
    Ok(match p.build("plant")? {
        UrdfPlants::Fixed6(mut n, mut t) => {
            let qs = samples(&*build_reference::<6, _>(r, dt_s, duration_s, &n, Some(&n))?, duration_s);
            max_mass_difference::<6, _>(&mut t, &mut n, &qs)
        }
        UrdfPlants::Fixed7(mut n, mut t) => {
            let qs = samples(&*build_reference::<7, _>(r, dt_s, duration_s, &n, Some(&n))?, duration_s);
            max_mass_difference::<7, _>(&mut t, &mut n, &qs)
        }
        UrdfPlants::Floating(mut n, mut t) => {
            let qs = samples(&*build_reference::<13, _>(r, dt_s, duration_s, &n, Some(&n))?, duration_s);
            if n.mode() == SpaceRobotMode::FreeFloating {
                max_mass_difference::<7, _>(&mut GeneralizedArm::new(t), &mut GeneralizedArm::new(n), &qs)
            } else {
                max_mass_difference::<13, _>(&mut t, &mut n, &qs)
            }
        }
    })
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
        let bound = sampled_mass_bound(&p, &ReferenceConfig::Rest, 1e-3, 1.0).unwrap();
        assert!((bound - expected).abs() < 1e-12 * expected, "{bound} vs {expected}");
        // along a move the bound is the largest over the samples: at least the rest value
        let moving = ReferenceConfig::JointQuintic(JointQuinticParams {
            start_rad: q.to_vec(),
            end_rad: vec![0.5, -0.5, 0.5, -1.5, 0.5, 1.5, 0.5],
            move_s: 1.0,
        });
        assert!(sampled_mass_bound(&p, &moving, 1e-3, 1.0).unwrap() >= bound);
    }
}
