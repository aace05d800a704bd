//! URDF import (via `urdf-rs`): links with their `<inertial>` (origin xyz and
//! rpy honoured: `I_link = R I Rᵀ`, centre of mass at xyz), revolute /
//! continuous / prismatic / fixed joints (axis in the child frame, origin =
//! child frame in the parent frame, `R = Rz(yaw) Ry(pitch) Rx(roll)`).
//! Other joint types are rejected; every error names the element.
//!
//! Sizes are bounded before anything is built: at most [`MAX_URDF_BYTES`] of text,
//! [`MAX_LINKS`] `<link>` elements and [`MAX_DOF`] moving (revolute, continuous,
//! prismatic) `<joint>` elements, counted in the XML itself.

use std::io::Read;
use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use super::MultibodyError;
use super::spatial::{Inertia, Se3, rpy_to_matrix};
use super::tree::{JointSpec, JointSpecKind, LinkSpec, MultibodyModel, RootJoint};

/// Largest URDF text: real robot descriptions (meshes are separate files) have tens of KiB.
pub const MAX_URDF_BYTES: usize = 4 << 20;
/// Most `<link>` elements, frames included (fixed-joint links are merged into their parent).
pub const MAX_LINKS: usize = 256;
/// Most moving joints: a humanoid has some 30–40, the Panda 9 (7 + 2 fingers); the mass
/// matrix and Jacobians grow with the square of this.
pub const MAX_DOF: usize = 64;
const MOVING_JOINT_TYPES: [&str; 3] = ["revolute", "continuous", "prismatic"];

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

/// The attribute text of every `<name ...>` tag of `xml`, in order (`<joint` but not `<jointx`).
fn tags<'a>(xml: &'a str, name: &str) -> impl Iterator<Item = &'a str> {
    let open = format!("<{name}");
    let mut rest = xml;
    std::iter::from_fn(move || {
        loop {
            let pos = rest.find(&open)?;
            let after = &rest[pos + open.len()..];
            let is_tag = after.chars().next().is_some_and(|c| c.is_whitespace() || c == '>' || c == '/');
            let end = after.find('>').unwrap_or(after.len());
            rest = &after[end..];
            if is_tag {
                return Some(&after[..end]);
            }
        }
    })
}

/// Refuses a URDF above [`MAX_LINKS`] links or [`MAX_DOF`] moving joints, counting the
/// tags in the text (`<joint>` references inside `<transmission>` have no type).
fn check_sizes(xml: &str) -> Result<(), MultibodyError> {
    let links = tags(xml, "link").count();
    if links > MAX_LINKS {
        return Err(MultibodyError::TooLarge { what: "<link> elements", count: links, limit: MAX_LINKS });
    }
    let moving = |tag: &&str| attribute(tag, "type").is_some_and(|t| MOVING_JOINT_TYPES.contains(&t));
    let dof = tags(xml, "joint").filter(moving).count();
    if dof > MAX_DOF {
        return Err(MultibodyError::TooLarge { what: "moving <joint> elements (DOF)", count: dof, limit: MAX_DOF });
    }
    Ok(())
}

/// Scans `<joint ... type="...">` tags so that an unknown type is reported
/// with the joint's name (urdf-rs only names the bad value).
fn check_joint_types(xml: &str) -> Result<(), MultibodyError> {
    for tag in tags(xml, "joint") {
        if let Some(kind) = attribute(tag, "type")
            && !KNOWN_JOINT_TYPES.contains(&kind)
        {
            return Err(MultibodyError::UnknownJointType {
                joint: attribute(tag, "name").unwrap_or("?").to_string(),
                kind: kind.to_string(),
            });
        }
    }
    Ok(())
}

fn pose_to_se3(p: &urdf_rs::Pose) -> Se3 {
    Se3::new(rpy_to_matrix(p.rpy[0], p.rpy[1], p.rpy[2]), Vector3::new(p.xyz[0], p.xyz[1], p.xyz[2]))
}

/// The links and joints of URDF text, checked (sizes, joint types, inertias), before the
/// tree is built: a description that callers may amend (a base to mount the root on,
/// per-link factors) and then build with [`MultibodyModel::from_links_joints`].
pub fn urdf_links_joints(xml: &str) -> Result<(Vec<LinkSpec>, Vec<JointSpec>), MultibodyError> {
    if xml.len() > MAX_URDF_BYTES {
        return Err(MultibodyError::TooLarge { what: "bytes", count: xml.len(), limit: MAX_URDF_BYTES });
    }
    check_sizes(xml)?;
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
    Ok((links, joints))
}

/// Names of the `<link>` elements of `xml` that have no `<inertial>` (urdf-rs reads them
/// as massless).
fn links_without_inertial(xml: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = xml;
    while let Some(pos) = rest.find("<link") {
        let after = &rest[pos + 5..];
        rest = after;
        if !after.chars().next().is_some_and(|c| c.is_whitespace() || c == '>' || c == '/') {
            continue;
        }
        let end = after.find('>').unwrap_or(after.len());
        let name = attribute(&after[..end], "name").unwrap_or("?").to_string();
        let body = if after[..end].ends_with('/') {
            ""
        } else {
            let close = after.find("</link>").unwrap_or(after.len());
            &after[end.min(close)..close]
        };
        if !body.contains("<inertial") {
            out.push(name);
        }
    }
    out
}

/// A massless moving body reported as the missing `<inertial>` it comes from, if it does.
pub fn name_missing_inertial(xml: &str, e: MultibodyError) -> MultibodyError {
    match e {
        MultibodyError::NonPositiveMass { link, mass }
            if mass == 0.0 && links_without_inertial(xml).contains(&link) =>
        {
            MultibodyError::MissingInertial { link }
        }
        other => other,
    }
}

impl MultibodyModel {
    /// Model from URDF text. The root link becomes the world (`Fixed`) or the
    /// floating base (`Floating`).
    pub fn from_urdf_str(xml: &str, root: RootJoint) -> Result<Self, MultibodyError> {
        let (links, joints) = urdf_links_joints(xml)?;
        // A link with zero mass is accepted only as a frame (merged through a
        // fixed joint) or as the world root: the tree builder rejects a moving body
        // without mass, naming its link (or its missing `<inertial>`).
        MultibodyModel::from_links_joints(&links, &joints, root).map_err(|e| name_missing_inertial(xml, e))
    }

    /// Model from a URDF file (UTF-8, at most [`MAX_URDF_BYTES`]; no more than that is read).
    pub fn from_urdf_file(path: &Path, root: RootJoint) -> Result<Self, MultibodyError> {
        MultibodyModel::from_urdf_str(&read_urdf_file(path)?, root)
    }
}

/// The text of a URDF file (UTF-8, at most [`MAX_URDF_BYTES`]; no more than that is read).
/// Only a regular file is opened: a FIFO, a device or a socket could block the open or the
/// read for ever. It is checked before the open (which then does not block either:
/// `O_NONBLOCK`) and again on the file opened.
pub fn read_urdf_file(path: &Path) -> Result<String, MultibodyError> {
    use std::os::unix::fs::OpenOptionsExt;
    let io = |e: std::io::Error| MultibodyError::Io { path: path.display().to_string(), message: e.to_string() };
    let regular = |m: std::fs::Metadata| {
        let what = m.file_type();
        if what.is_file() {
            return Ok(m);
        }
        let kind = if what.is_dir() { "a folder" } else { "a FIFO, a device or a socket" };
        Err(io(std::io::Error::other(format!("not a regular file ({kind})"))))
    };
    regular(std::fs::metadata(path).map_err(io)?)?;
    let file = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NONBLOCK).open(path).map_err(io)?;
    let len = regular(file.metadata().map_err(io)?)?.len();
    if len > MAX_URDF_BYTES as u64 {
        return Err(MultibodyError::TooLarge { what: "bytes", count: len as usize, limit: MAX_URDF_BYTES });
    }
    let mut bytes = Vec::new();
    file.take(MAX_URDF_BYTES as u64 + 1).read_to_end(&mut bytes).map_err(io)?;
    String::from_utf8(bytes).map_err(|e| MultibodyError::Urdf {
        message: format!("not UTF-8 text (invalid byte at offset {})", e.utf8_error().valid_up_to()),
    })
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
        let tagged: Vec<&str> = tags(r#"<link name="a"/><linked/><link>"#, "link").collect();
        assert_eq!(tagged, [r#" name="a"/"#, ""]);
    }

    #[test]
    fn sizes_are_counted_in_the_text() {
        let joint = |i: usize, kind: &str| format!(r#"<joint name="j{i}" type="{kind}"></joint>"#);
        let moving: String = (0..=MAX_DOF).map(|i| joint(i, "revolute")).collect();
        let fixed: String = (0..=MAX_DOF).map(|i| joint(i, "fixed")).collect();
        let references: String = (0..=MAX_DOF).map(|i| format!(r#"<joint name="j{i}"/>"#)).collect();
        assert!(matches!(check_sizes(&moving), Err(MultibodyError::TooLarge { count, .. }) if count == MAX_DOF + 1));
        assert!(check_sizes(&fixed).is_ok() && check_sizes(&references).is_ok());
        let links: String = (0..=MAX_LINKS).map(|i| format!(r#"<link name="l{i}"/>"#)).collect();
        assert!(matches!(check_sizes(&links), Err(MultibodyError::TooLarge { limit: MAX_LINKS, .. })));
    }
}
