//! URDF import (via `urdf-rs`): links with their `<inertial>` (origin xyz and
//! rpy honoured: `I_link = R I Rᵀ`, centre of mass at xyz), revolute /
//! continuous / prismatic / fixed joints (axis in the child frame, origin =
//! child frame in the parent frame, `R = Rz(yaw) Ry(pitch) Rx(roll)`).
//! Other joint types are rejected; every error names the element.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use super::MultibodyError;
use super::spatial::{Inertia, Se3, rpy_to_matrix};
use super::tree::{JointSpec, JointSpecKind, LinkSpec, MultibodyModel, RootJoint};

const KNOWN_JOINT_TYPES: [&str; 7] =
    ["revolute", "continuous", "prismatic", "fixed", "floating", "planar", "spherical"];

/// Value of attribute `name` inside the tag text `tag` (`<joint name="a" type="b">`).
fn attribute<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let mut rest = tag;
    while let Some(pos) = rest.find(name) {
        let before_ok = pos > 0 && rest.as_bytes()[pos - 1].is_ascii_whitespace();
        let after = rest[pos + name.len()..].trim_start();
        if before_ok && after.starts_with('=') {
            let after = after[1..].trim_start();
            let quote = after.chars().next()?;
            if quote == '"' || quote == '\'' {
                let body = &after[1..];
                let end = body.find(quote)?;
                return Some(&body[..end]);
            }
        }
        rest = &rest[pos + name.len()..];
    }
    None
}

/// Scans `<joint ... type="...">` tags so that an unknown type is reported
/// with the joint's name (urdf-rs only names the bad value).
fn check_joint_types(xml: &str) -> Result<(), MultibodyError> {
    let mut rest = xml;
    while let Some(pos) = rest.find("<joint") {
        let after = &rest[pos + 6..];
        let is_tag = after.chars().next().is_some_and(|c| c.is_whitespace() || c == '>' || c == '/');
        let end = after.find('>').unwrap_or(after.len());
        if is_tag {
            let tag = &after[..end];
            if let Some(kind) = attribute(tag, "type") {
                if !KNOWN_JOINT_TYPES.contains(&kind) {
                    return Err(MultibodyError::UnknownJointType {
                        joint: attribute(tag, "name").unwrap_or("?").to_string(),
                        kind: kind.to_string(),
                    });
                }
            }
        }
        rest = &after[end.min(after.len())..];
    }
    Ok(())
}

fn pose_to_se3(p: &urdf_rs::Pose) -> Se3 {
    Se3::new(rpy_to_matrix(p.rpy[0], p.rpy[1], p.rpy[2]), Vector3::new(p.xyz[0], p.xyz[1], p.xyz[2]))
}

impl MultibodyModel {
    /// Model from URDF text. The root link becomes the world (`Fixed`) or the
    /// floating base (`Floating`).
    pub fn from_urdf_str(xml: &str, root: RootJoint) -> Result<Self, MultibodyError> {
        check_joint_types(xml)?;
        let robot = urdf_rs::read_from_string(xml).map_err(|e| MultibodyError::Urdf { message: e.to_string() })?;
        let mut links = Vec::with_capacity(robot.links.len());
        for l in &robot.links {
            let inr = &l.inertial;
            let mass = inr.mass.value;
            if !mass.is_finite() || mass < 0.0 {
                return Err(MultibodyError::NonPositiveMass { link: l.name.clone(), mass });
            }
            let t = &inr.inertia;
            let i_local = Matrix3::new(t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz);
            let x = pose_to_se3(&inr.origin);
            super::tree::validate_link_inertia(&l.name, &Inertia::new(mass, Vector3::zeros(), i_local))?;
            let inertia = Inertia::new(mass, x.trans, x.rot * i_local * x.rot.transpose());
            links.push(LinkSpec { name: l.name.clone(), inertia });
        }
        let mut joints = Vec::with_capacity(robot.joints.len());
        for j in &robot.joints {
            let axis = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
            let kind = match j.joint_type {
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => JointSpecKind::Revolute(axis),
                urdf_rs::JointType::Prismatic => JointSpecKind::Prismatic(axis),
                urdf_rs::JointType::Fixed => JointSpecKind::Fixed,
                ref other => {
                    return Err(MultibodyError::UnsupportedJointType {
                        joint: j.name.clone(),
                        kind: format!("{other:?}").to_lowercase(),
                    });
                }
            };
            joints.push(JointSpec {
                name: j.name.clone(),
                kind,
                parent: j.parent.link.clone(),
                child: j.child.link.clone(),
                origin: pose_to_se3(&j.origin),
            });
        }
        // A link with zero mass is accepted only as a frame (merged through a
        // fixed joint) or as the world root: the tree builder rejects a moving body
        // without mass, naming its link.
        MultibodyModel::from_links_joints(&links, &joints, root)
    }

    /// Model from a URDF file.
    pub fn from_urdf_file(path: &Path, root: RootJoint) -> Result<Self, MultibodyError> {
        let xml = std::fs::read_to_string(path)
            .map_err(|e| MultibodyError::Io { path: path.display().to_string(), message: e.to_string() })?;
        MultibodyModel::from_urdf_str(&xml, root)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attribute_scanner() {
        let tag = r#" name="j1"  type = 'weird' "#;
        assert_eq!(attribute(tag, "name"), Some("j1"));
        assert_eq!(attribute(tag, "type"), Some("weird"));
        assert!(matches!(
            check_joint_types(r#"<robot><joint name="j1" type="weird"></joint></robot>"#),
            Err(MultibodyError::UnknownJointType { joint, kind }) if joint == "j1" && kind == "weird"
        ));
        assert!(check_joint_types(r#"<robot><transmission><joint name="j1"/></transmission></robot>"#).is_ok());
    }
}
