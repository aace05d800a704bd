//! Serial arms from a standard (distal) Denavit–Hartenberg table,
//! `T_{i−1,i} = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)`, `θ_i = q_i` (zero offset).
//!
//! Link frames follow URDF: the frame of link i has its origin at joint i and
//! is DH frame i−1 rotated by θ_i about z, so joint i+1 sits at `(a_i, 0, d_i)`
//! in it, rotated by α_i about x. The end-effector frame is DH frame n.

use nalgebra::Vector3;

use super::MultibodyError;
use super::spatial::{Inertia, Se3, axis_angle};
use super::tree::{JointSpec, JointSpecKind, LinkSpec, MultibodyModel, RootJoint};

/// One row of a standard DH table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DhRow {
    /// Link length a_i, m.
    pub a: f64,
    /// Link twist α_i, rad.
    pub alpha: f64,
    /// Link offset d_i, m.
    pub d: f64,
}

impl DhRow {
    /// `Tz(d) Tx(a) Rx(α)`: DH frame i in the link-i frame.
    pub fn distal_transform(&self) -> Se3 {
        Se3::new(
            axis_angle(&Vector3::x(), self.alpha),
            Vector3::new(self.a, 0.0, self.d),
        )
    }
}

/// A DH arm on a base: base link inertia, mount (DH frame 0 in the base
/// frame), rows, link inertias in link frames.
#[derive(Clone, Debug)]
pub struct DhArm {
    pub base_name: String,
    pub base_inertia: Inertia,
    pub mount: Se3,
    pub rows: Vec<DhRow>,
    pub link_inertias: Vec<Inertia>,
    /// Name of the end-effector frame (DH frame n).
    pub ee_name: String,
}

impl DhArm {
    /// Builds the model: links `base`, `link1..linkn`, `ee`; joints `joint1..jointn`.
    pub fn build(&self, root: RootJoint) -> Result<MultibodyModel, MultibodyError> {
        let n = self.rows.len();
        assert_eq!(self.link_inertias.len(), n, "one inertia per DH row");
        let mut links = vec![LinkSpec {
            name: self.base_name.clone(),
            inertia: self.base_inertia,
        }];
        let mut joints = Vec::new();
        for i in 0..n {
            links.push(LinkSpec {
                name: format!("link{}", i + 1),
                inertia: self.link_inertias[i],
            });
            let (parent, origin) = if i == 0 {
                (self.base_name.clone(), self.mount)
            } else {
                (format!("link{i}"), self.rows[i - 1].distal_transform())
            };
            joints.push(JointSpec {
                name: format!("joint{}", i + 1),
                kind: JointSpecKind::Revolute(Vector3::z()),
                parent,
                child: format!("link{}", i + 1),
                origin,
            });
        }
        links.push(LinkSpec {
            name: self.ee_name.clone(),
            inertia: Inertia::ZERO,
        });
        joints.push(JointSpec {
            name: format!("{}_joint", self.ee_name),
            kind: JointSpecKind::Fixed,
            parent: format!("link{n}"),
            child: self.ee_name.clone(),
            origin: self.rows[n - 1].distal_transform(),
        });
        MultibodyModel::from_links_joints(&links, &joints, root)
    }
}
