//! Kinematic tree: bodies, joints, frames, and the builder that turns a
//! link/joint description (from URDF or a DH table) into a [`MultibodyModel`].
//!
//! Bodies are numbered in topological order (a parent before its children).
//! Links attached by fixed joints are merged into their parent body (their
//! inertia is added, their frame kept as a [`FrameId`]). With a fixed root,
//! the root link and everything rigidly attached to it is the world; with a
//! floating root it is body 0, moved by a 6-DOF free joint.

use std::collections::HashMap;

use nalgebra::{DVector, Matrix3, SymmetricEigen, Vector3};

use super::MultibodyError;
use super::spatial::{Inertia, Se3};

/// How the root link is attached to the world.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RootJoint {
    /// Root link welded to the world; q = joint positions, v = joint rates.
    Fixed,
    /// Root link free (6 DOF): q = [p (3) | quaternion i,j,k,w (4) | joints],
    /// v = [base-origin velocity, world (3) | angular velocity, world (3) | joint rates].
    Floating,
}

/// Joint of a body to its parent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointKind {
    /// Rotation about a unit axis of the joint frame, rad.
    Revolute { axis: Vector3<f64> },
    /// Translation along a unit axis of the joint frame, m.
    Prismatic { axis: Vector3<f64> },
    /// Floating root (6 DOF, see [`RootJoint::Floating`]).
    Free,
}

/// A moving body of the tree.
#[derive(Clone, Debug)]
pub struct Body {
    /// Name of the (first) link of the body.
    pub name: String,
    /// Name of the joint that moves the body.
    pub joint_name: String,
    /// Parent body, `None` for the world.
    pub parent: Option<usize>,
    pub joint: JointKind,
    /// Joint frame in the parent body frame at zero joint position.
    pub placement: Se3,
    /// Inertia of the body (merged links included) in its frame.
    pub inertia: Inertia,
    /// Index of the first configuration coordinate.
    pub iq: usize,
    /// Index of the first velocity coordinate.
    pub iv: usize,
    /// True for the root (base) body when floating: scaled by the base factors.
    pub is_base: bool,
}

/// A named frame rigidly attached to a body (or to the world).
#[derive(Clone, Debug)]
pub struct Frame {
    pub name: String,
    /// Body carrying the frame, `None` for the world.
    pub body: Option<usize>,
    /// Frame in the body frame.
    pub placement: Se3,
}

/// Index of a frame of a [`MultibodyModel`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct FrameId(pub usize);

/// Immutable description of a rigid multibody tree (no gravity: space).
#[derive(Clone, Debug)]
pub struct MultibodyModel {
    pub(crate) bodies: Vec<Body>,
    pub(crate) frames: Vec<Frame>,
    pub(crate) joint_names: Vec<String>,
    pub(crate) root: RootJoint,
    pub(crate) nq: usize,
    pub(crate) nv: usize,
    /// True when every body's parent is the previous body (a serial chain):
    /// then every pair of joints is related and all of M is written.
    pub(crate) chain: bool,
}

/// Kind of a joint in a link/joint description.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointSpecKind {
    Revolute(Vector3<f64>),
    Prismatic(Vector3<f64>),
    Fixed,
}

/// A link of a description: name and inertia in the link frame.
#[derive(Clone, Debug)]
pub struct LinkSpec {
    pub name: String,
    pub inertia: Inertia,
}

/// A joint of a description: the child link frame is `origin` in the parent
/// link frame at zero joint position (URDF convention).
#[derive(Clone, Debug)]
pub struct JointSpec {
    pub name: String,
    pub kind: JointSpecKind,
    pub parent: String,
    pub child: String,
    pub origin: Se3,
}

/// Checks a link inertia: mass ≥ 0, symmetric positive semi-definite rotational
/// inertia whose principal moments satisfy the triangle inequality.
pub fn validate_link_inertia(link: &str, i: &Inertia) -> Result<(), MultibodyError> {
    if !i.mass.is_finite() || i.mass < 0.0 {
        return Err(MultibodyError::NonPositiveMass { link: link.to_string(), mass: i.mass });
    }
    let m = &i.inertia_com;
    if m.iter().any(|x| !x.is_finite()) {
        return Err(MultibodyError::InvalidInertia { link: link.to_string(), reason: "non-finite entry".into() });
    }
    let scale = m.norm().max(1e-300);
    if (m - m.transpose()).norm() > 1e-12 * scale {
        return Err(MultibodyError::InvalidInertia { link: link.to_string(), reason: "not symmetric".into() });
    }
    if i.mass == 0.0 {
        if m.norm() > 0.0 {
            return Err(MultibodyError::InvalidInertia {
                link: link.to_string(),
                reason: "zero mass with a non-zero rotational inertia".into(),
            });
        }
        return Ok(());
    }
    let eig = SymmetricEigen::new(*m).eigenvalues;
    let tol = 1e-9 * scale;
    for k in 0..3 {
        if eig[k] < -tol {
            return Err(MultibodyError::InvalidInertia {
                link: link.to_string(),
                reason: format!("negative principal moment {:.6e} kg·m²", eig[k]),
            });
        }
        let (a, b) = (eig[(k + 1) % 3], eig[(k + 2) % 3]);
        if eig[k] > a + b + tol {
            return Err(MultibodyError::InvalidInertia {
                link: link.to_string(),
                reason: format!(
                    "principal moments {:.6e}, {:.6e}, {:.6e} kg·m² violate the triangle inequality",
                    eig[0], eig[1], eig[2]
                ),
            });
        }
    }
    Ok(())
}

impl MultibodyModel {
    /// Builds a tree from links and joints (any order). Errors name the
    /// offending link or joint: duplicate names, a joint whose parent or child
    /// link does not exist, a link with two parent joints or on a cycle
    /// (kinematic loop), several roots, bad inertias, a zero axis, a moving
    /// body without mass.
    pub fn from_links_joints(
        links: &[LinkSpec],
        joints: &[JointSpec],
        root: RootJoint,
    ) -> Result<Self, MultibodyError> {
        let mut link_index: HashMap<&str, usize> = HashMap::new();
        for (k, l) in links.iter().enumerate() {
            if link_index.insert(l.name.as_str(), k).is_some() {
                return Err(MultibodyError::DuplicateLink { link: l.name.clone() });
            }
            validate_link_inertia(&l.name, &l.inertia)?;
        }
        let mut joint_names = std::collections::HashSet::new();
        let mut parent_joint: Vec<Option<usize>> = vec![None; links.len()];
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
        for (jk, j) in joints.iter().enumerate() {
            if !joint_names.insert(j.name.as_str()) {
                return Err(MultibodyError::DuplicateJoint { joint: j.name.clone() });
            }
            let p = *link_index
                .get(j.parent.as_str())
                .ok_or_else(|| MultibodyError::MissingParent { joint: j.name.clone(), link: j.parent.clone() })?;
            let c = *link_index
                .get(j.child.as_str())
                .ok_or_else(|| MultibodyError::MissingChild { joint: j.name.clone(), link: j.child.clone() })?;
            if let Some(prev) = parent_joint[c] {
                return Err(MultibodyError::Loop {
                    link: j.child.clone(),
                    detail: format!("is the child of both joint `{}` and joint `{}`", joints[prev].name, j.name),
                });
            }
            match j.kind {
                JointSpecKind::Revolute(a) | JointSpecKind::Prismatic(a) => {
                    if !(a.norm() > 1e-12) || a.iter().any(|x| !x.is_finite()) {
                        return Err(MultibodyError::ZeroAxis { joint: j.name.clone() });
                    }
                }
                JointSpecKind::Fixed => {}
            }
            parent_joint[c] = Some(jk);
            children[p].push(jk);
        }
        let roots: Vec<usize> = (0..links.len()).filter(|&k| parent_joint[k].is_none()).collect();
        if links.is_empty() {
            return Err(MultibodyError::NoRoot { detail: "the description has no link".into() });
        }
        if roots.is_empty() {
            return Err(MultibodyError::Loop {
                link: links[0].name.clone(),
                detail: "lies on a closed kinematic loop (no root link)".into(),
            });
        }
        if roots.len() > 1 {
            return Err(MultibodyError::MultipleRoots {
                first: links[roots[0]].name.clone(),
                second: links[roots[1]].name.clone(),
            });
        }
        let root_link = roots[0];

        // Depth-first traversal from the root, children in file order.
        let mut bodies: Vec<Body> = Vec::new();
        let mut frames: Vec<Frame> = Vec::new();
        let mut link_body: Vec<Option<Option<usize>>> = vec![None; links.len()]; // Some(body or world)
        let mut link_pose: Vec<Se3> = vec![Se3::IDENTITY; links.len()]; // link frame in its body frame
        let mut world_merged_mass_links: Vec<usize> = Vec::new();
        let (mut nq, mut nv) = (0usize, 0usize);
        match root {
            RootJoint::Fixed => {
                link_body[root_link] = Some(None);
                world_merged_mass_links.push(root_link);
            }
            RootJoint::Floating => {
                bodies.push(Body {
                    name: links[root_link].name.clone(),
                    joint_name: "root_joint".into(),
                    parent: None,
                    joint: JointKind::Free,
                    placement: Se3::IDENTITY,
                    inertia: links[root_link].inertia,
                    iq: 0,
                    iv: 0,
                    is_base: true,
                });
                nq = 7;
                nv = 6;
                link_body[root_link] = Some(Some(0));
            }
        }
        frames.push(Frame {
            name: links[root_link].name.clone(),
            body: link_body[root_link].unwrap(),
            placement: Se3::IDENTITY,
        });
        let mut joint_order_names = Vec::new();
        let mut stack: Vec<usize> = children[root_link].iter().rev().copied().collect();
        let mut visited = 1usize;
        while let Some(jk) = stack.pop() {
            let j = &joints[jk];
            let p = link_index[j.parent.as_str()];
            let c = link_index[j.child.as_str()];
            visited += 1;
            let pbody = link_body[p].expect("parent visited first");
            let pose_in_pbody = link_pose[p].compose(&j.origin);
            match j.kind {
                JointSpecKind::Fixed => {
                    link_body[c] = Some(pbody);
                    link_pose[c] = pose_in_pbody;
                    if let Some(b) = pbody {
                        let add = links[c].inertia.transformed(&pose_in_pbody);
                        bodies[b].inertia = bodies[b].inertia.add(&add);
                    }
                }
                JointSpecKind::Revolute(axis) | JointSpecKind::Prismatic(axis) => {
                    let axis = axis.normalize();
                    let kind = if matches!(j.kind, JointSpecKind::Revolute(_)) {
                        JointKind::Revolute { axis }
                    } else {
                        JointKind::Prismatic { axis }
                    };
                    bodies.push(Body {
                        name: links[c].name.clone(),
                        joint_name: j.name.clone(),
                        parent: pbody,
                        joint: kind,
                        placement: pose_in_pbody,
                        inertia: links[c].inertia,
                        iq: nq,
                        iv: nv,
                        is_base: false,
                    });
                    nq += 1;
                    nv += 1;
                    joint_order_names.push(j.name.clone());
                    link_body[c] = Some(Some(bodies.len() - 1));
                    link_pose[c] = Se3::IDENTITY;
                }
            }
            frames.push(Frame { name: links[c].name.clone(), body: link_body[c].unwrap(), placement: link_pose[c] });
            for &cj in children[c].iter().rev() {
                stack.push(cj);
            }
        }
        if visited < links.len() {
            let k = (0..links.len()).find(|&k| link_body[k].is_none()).unwrap();
            return Err(MultibodyError::Loop {
                link: links[k].name.clone(),
                detail: "lies on a closed kinematic loop".into(),
            });
        }
        for b in &bodies {
            if !(b.inertia.mass > 0.0) {
                return Err(MultibodyError::NonPositiveMass { link: b.name.clone(), mass: b.inertia.mass });
            }
        }
        let _ = world_merged_mass_links;
        let chain = bodies.iter().enumerate().all(|(i, b)| b.parent == i.checked_sub(1));
        Ok(MultibodyModel { bodies, frames, joint_names: joint_order_names, root, nq, nv, chain })
    }

    /// Number of configuration coordinates.
    pub fn nq(&self) -> usize {
        self.nq
    }
    /// Number of velocity coordinates.
    pub fn nv(&self) -> usize {
        self.nv
    }
    /// Number of actuated (revolute/prismatic) joints.
    pub fn n_joints(&self) -> usize {
        self.joint_names.len()
    }
    /// Number of moving bodies (base included when floating).
    pub fn n_bodies(&self) -> usize {
        self.bodies.len()
    }
    /// Joint names in chain (velocity) order.
    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }
    /// Root kind.
    pub fn root(&self) -> RootJoint {
        self.root
    }
    /// True when the root is floating.
    pub fn is_floating(&self) -> bool {
        self.root == RootJoint::Floating
    }
    /// Bodies in topological order.
    pub fn bodies(&self) -> &[Body] {
        &self.bodies
    }
    /// All frames (one per link, merged links included).
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }
    /// Frame of a link by name.
    pub fn frame_id(&self, name: &str) -> Option<FrameId> {
        self.frames.iter().position(|f| f.name == name).map(FrameId)
    }
    /// Index of the first joint velocity coordinate (6 floating, 0 fixed).
    pub fn joint_offset(&self) -> usize {
        if self.is_floating() { 6 } else { 0 }
    }
    /// Total mass of the moving bodies, kg.
    pub fn total_mass(&self) -> f64 {
        self.bodies.iter().map(|b| b.inertia.mass).sum()
    }

    /// Model with arm-link masses and inertias scaled by `mass_factor`,
    /// `inertia_factor` (rotational inertia about each body's centre of mass)
    /// and the base's by `base_mass_factor`, `base_inertia_factor`.
    pub fn scaled(
        &self,
        mass_factor: f64,
        inertia_factor: f64,
        base_mass_factor: f64,
        base_inertia_factor: f64,
    ) -> Self {
        let mut out = self.clone();
        for b in &mut out.bodies {
            let (fm, fi) =
                if b.is_base { (base_mass_factor, base_inertia_factor) } else { (mass_factor, inertia_factor) };
            b.inertia.mass *= fm;
            b.inertia.inertia_com *= fi;
        }
        out
    }

    /// Neutral configuration: zero position, identity attitude, zero joints.
    pub fn neutral_config(&self) -> DVector<f64> {
        let mut q = DVector::zeros(self.nq);
        if self.is_floating() {
            q[6] = 1.0;
        }
        q
    }

    /// Rotation of the floating base from q (normalised quaternion i, j, k, w).
    #[inline(always)]
    pub(crate) fn base_rotation(q: &[f64]) -> Matrix3<f64> {
        let (x, y, z, w) = (q[3], q[4], q[5], q[6]);
        let n2 = x * x + y * y + z * z + w * w;
        let s = 2.0 / n2;
        Matrix3::new(
            1.0 - s * (y * y + z * z),
            s * (x * y - z * w),
            s * (x * z + y * w),
            s * (x * y + z * w),
            1.0 - s * (x * x + z * z),
            s * (y * z - x * w),
            s * (x * z - y * w),
            s * (y * z + x * w),
            1.0 - s * (x * x + y * y),
        )
    }
}
