//! A plant from any URDF arm (`plant.kind = "urdf"`): the description is read once per
//! configuration, its uncertainty factors applied to give the true plant, and the pair
//! (nominal, true) handed out with its size in its type ([`UrdfPlants`]):
//!
//! - `base = "fixed"`: the root link welded to the world, a [`FixedArm<N>`] of the N
//!   moving joints (N = 6 or 7);
//! - `base = "free-flying"` / `"free-floating"`: a 6-DOF floating base, a
//!   [`SpaceRobot`] (7 joints, 13 DOF) with the URDF's end-effector frame. The base is
//!   the URDF's root link, or, with a `[plant.base_body]` table, a rigid body of the given
//!   inertial parameters that carries the root link at its mount (a fixed joint).
//!
//! Uncertainty (true = nominal × factor): per link first (`link_mass_factors`,
//! `link_inertia_factors`: mass, and rotational inertia about the link's centre of mass),
//! then over the merged bodies as for the built-in space robot (`mass_factor`,
//! `inertia_factor` on the arm, `base_mass_factor`, `base_inertia_factor` on the base).
//!
//! URDF paths: a study file's relative path is resolved against the study file's folder
//! when the study is read ([`crate::study::builtin::study_text`]); a relative path left
//! after that (a built-in study's) names one of the models compiled in ([`BUILTIN_MODELS`],
//! relative to `studies/`), else a file relative to the working directory.

// `!(x < bound)` on purpose throughout: a NaN must fail the check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::config_error::{ConfigError, check};
use crate::model::fixed_arm::FixedArm;
use crate::model::multibody::spatial::{Inertia, Se3, rpy_to_matrix};
use crate::model::multibody::tree::{JointSpec, JointSpecKind, LinkSpec};
use crate::model::multibody::urdf::{name_missing_inertial, read_urdf_file, urdf_links_joints};
use crate::model::multibody::{MultibodyModel, RootJoint};
use crate::model::space_robot::{SpaceRobot, SpaceRobotMode};

/// URDF models compiled into the binary, by their path in the repository: what a
/// built-in study's relative path (from `studies/`) names.
pub const BUILTIN_MODELS: &[(&str, &str)] = &[
    ("models/space_robot.urdf", include_str!("../../models/space_robot.urdf")),
    ("models/panda_arm.urdf", include_str!("../../models/panda_arm.urdf")),
];

/// How the URDF's root link is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UrdfBase {
    /// Welded to the world.
    Fixed,
    /// A 6-DOF base with all coordinates actuated (thrusters and wheels).
    FreeFlying,
    /// A 6-DOF base, unactuated: the controller acts on the joints only.
    FreeFloating,
}

/// The base body a floating arm is mounted on (`[plant.base_body]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaseBody {
    /// Mass (kg), > 0.
    pub mass_kg: f64,
    /// Principal moments of inertia about its centre of mass, base axes [Ixx, Iyy, Izz]
    /// (kg·m²); the base frame is at the centre of mass.
    pub inertia_kg_m2: [f64; 3],
    /// Position of the arm's root link in the base frame (m). Default 0.
    #[serde(default)]
    pub mount_xyz_m: [f64; 3],
    /// Orientation of the arm's root link in the base frame, roll-pitch-yaw as in URDF (rad). Default 0.
    #[serde(default)]
    pub mount_rpy_rad: [f64; 3],
}

fn one() -> f64 {
    1.0
}

/// Parameters of a URDF plant (the outer enum tag consumes `kind`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UrdfParams {
    /// The URDF file (see the module docs for relative paths).
    pub urdf: PathBuf,
    /// `"fixed"` | `"free-flying"` | `"free-floating"`.
    pub base: UrdfBase,
    /// Name of the end-effector link (a frame of the URDF).
    pub ee_frame: String,
    /// Joint configuration at rest, the default initial state (rad or m, one per moving
    /// joint in the URDF's tree order). Default zeros.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q0_rad: Option<Vec<f64>>,
    /// The base body of a floating arm; default: the URDF's root link is the base.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_body: Option<BaseBody>,
    /// Factor on every arm body's mass. Default 1.
    #[serde(default = "one")]
    pub mass_factor: f64,
    /// Factor on every arm body's rotational inertia about its centre of mass. Default 1.
    #[serde(default = "one")]
    pub inertia_factor: f64,
    /// Factor on the base mass (floating base). Default 1.
    #[serde(default = "one")]
    pub base_mass_factor: f64,
    /// Factor on the base rotational inertia (floating base). Default 1.
    #[serde(default = "one")]
    pub base_inertia_factor: f64,
    /// Factors on single links' masses, by link name. Default none.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub link_mass_factors: BTreeMap<String, f64>,
    /// Factors on single links' rotational inertias about their centres of mass. Default none.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub link_inertia_factors: BTreeMap<String, f64>,
}

/// The nominal and true plants of a URDF configuration, sized by its joint count.
#[derive(Debug, Clone)]
pub enum UrdfPlants {
    /// A 6-joint arm on a fixed base.
    Fixed6(FixedArm<6>, FixedArm<6>),
    /// A 7-joint arm on a fixed base.
    Fixed7(FixedArm<7>, FixedArm<7>),
    /// A 7-joint arm on a floating base (13 DOF).
    Floating(SpaceRobot, SpaceRobot),
}

/// The text of the URDF at `path` (see the module docs).
fn urdf_text(path: &Path) -> Result<String, String> {
    if path.is_relative() {
        let joined = Path::new("studies").join(path);
        let mut parts: Vec<Component> = Vec::new();
        for c in joined.components() {
            match c {
                Component::ParentDir => {
                    parts.pop();
                }
                Component::CurDir => {}
                other => parts.push(other),
            }
        }
        let key: PathBuf = parts.iter().collect();
        if let Some((_, text)) = BUILTIN_MODELS.iter().find(|(name, _)| Path::new(name) == key) {
            return Ok(text.to_string());
        }
    }
    read_urdf_file(path).map_err(|e| e.to_string())
}

impl UrdfParams {
    /// Whether the base floats.
    pub fn floating(&self) -> bool {
        self.base != UrdfBase::Fixed
    }

    /// Number of generalized coordinates, from the URDF.
    pub fn dof(&self, prefix: &str) -> Result<usize, ConfigError> {
        Ok(self.model(prefix, false)?.nv())
    }

    /// Check the factors, the URDF, its joint count and the frame; `prefix` is the dotted
    /// key of this table.
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        self.build(prefix).map(|_| ())
    }

    /// The multibody model, nominal or with the uncertainty factors applied.
    pub fn model(&self, prefix: &str, with_factors: bool) -> Result<MultibodyModel, ConfigError> {
        let key = |f: &str| format!("{prefix}.{f}");
        for (name, f) in [
            ("mass_factor", self.mass_factor),
            ("inertia_factor", self.inertia_factor),
            ("base_mass_factor", self.base_mass_factor),
            ("base_inertia_factor", self.base_inertia_factor),
        ] {
            check::positive(&key(name), f)?;
        }
        let bad = |e: String| ConfigError::new(key("urdf"), format!("{}: {e}", self.urdf.display()));
        let xml = urdf_text(&self.urdf).map_err(bad)?;
        let (mut links, mut joints) = urdf_links_joints(&xml).map_err(|e| bad(e.to_string()))?;
        for (table, factors) in
            [("link_mass_factors", &self.link_mass_factors), ("link_inertia_factors", &self.link_inertia_factors)]
        {
            for (link, &f) in factors {
                let k = format!("{prefix}.{table}.{link}");
                check::positive(&k, f)?;
                let Some(l) = links.iter_mut().find(|l| &l.name == link) else {
                    return Err(ConfigError::new(k, format!("no link `{link}` in {}", self.urdf.display())));
                };
                if with_factors {
                    if table == "link_mass_factors" {
                        l.inertia.mass *= f;
                    } else {
                        l.inertia.inertia_com *= f;
                    }
                }
            }
        }
        if let Some(b) = &self.base_body {
            if !self.floating() {
                return Err(ConfigError::new(
                    key("base_body"),
                    "only for a floating base (base = \"free-flying\" or \"free-floating\")",
                ));
            }
            self.mount(b, &key("base_body"), &mut links, &mut joints)?;
        }
        let root = if self.floating() { RootJoint::Floating } else { RootJoint::Fixed };
        let model = MultibodyModel::from_links_joints(&links, &joints, root)
            .map_err(|e| bad(name_missing_inertial(&xml, e).to_string()))?;
        Ok(if with_factors {
            model.scaled(self.mass_factor, self.inertia_factor, self.base_mass_factor, self.base_inertia_factor)
        } else {
            model
        })
    }

    /// Add the base body and the fixed joint that carries the URDF's root link.
    fn mount(
        &self,
        b: &BaseBody,
        key: &str,
        links: &mut Vec<LinkSpec>,
        joints: &mut Vec<JointSpec>,
    ) -> Result<(), ConfigError> {
        check::positive(&format!("{key}.mass_kg"), b.mass_kg)?;
        if !b.inertia_kg_m2.iter().all(|&i| i > 0.0 && i.is_finite()) {
            return Err(ConfigError::new(format!("{key}.inertia_kg_m2"), "must be three positive moments"));
        }
        for (name, v) in [("mount_xyz_m", b.mount_xyz_m), ("mount_rpy_rad", b.mount_rpy_rad)] {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(ConfigError::new(format!("{key}.{name}"), "must be finite"));
            }
        }
        // The root link: the one no joint has as its child (the tree builder reports the
        // URDF's own errors if there is not exactly one).
        let Some(root) = links.iter().find(|l| joints.iter().all(|j| j.child != l.name)).map(|l| l.name.clone()) else {
            return Ok(());
        };
        let [ixx, iyy, izz] = b.inertia_kg_m2;
        let base = "base_body";
        if links.iter().any(|l| l.name == base) {
            return Err(ConfigError::new(key, format!("the URDF has a link `{base}` already")));
        }
        links.push(LinkSpec {
            name: base.into(),
            inertia: Inertia::new(b.mass_kg, Vector3::zeros(), Matrix3::from_diagonal(&Vector3::new(ixx, iyy, izz))),
        });
        let [r, p, y] = b.mount_rpy_rad;
        joints.push(JointSpec {
            name: "base_body_mount".into(),
            kind: JointSpecKind::Fixed,
            parent: base.into(),
            child: root,
            origin: Se3::new(rpy_to_matrix(r, p, y), Vector3::from(b.mount_xyz_m)),
        });
        Ok(())
    }

    /// The nominal and true plants.
    pub fn build(&self, prefix: &str) -> Result<UrdfPlants, ConfigError> {
        let nominal = self.model(prefix, false)?;
        let truth = self.model(prefix, true)?;
        let ee = nominal.frame_id(&self.ee_frame).ok_or_else(|| {
            ConfigError::new(
                format!("{prefix}.ee_frame"),
                format!("no link `{}` in {}", self.ee_frame, self.urdf.display()),
            )
        })?;
        let n = nominal.n_joints();
        let q0 = self.q0_rad.clone().unwrap_or_else(|| vec![0.0; n]);
        check::length(&format!("{prefix}.q0_rad"), q0.len(), n)?;
        let unsupported = || {
            let supported = if self.floating() { "7 on a floating base" } else { "6 or 7 on a fixed base" };
            ConfigError::new(
                format!("{prefix}.urdf"),
                format!("{} has {n} moving joints: supported are {supported}", self.urdf.display()),
            )
        };
        let neutral = |n: usize| -> Vec<f64> { q0[..n].to_vec() };
        Ok(match (self.base, n) {
            (UrdfBase::Fixed, 6) => {
                let q: [f64; 6] = neutral(6).try_into().expect("6 joints");
                UrdfPlants::Fixed6(FixedArm::new(nominal, ee, q), FixedArm::new(truth, ee, q))
            }
            (UrdfBase::Fixed, 7) => {
                let q: [f64; 7] = neutral(7).try_into().expect("7 joints");
                UrdfPlants::Fixed7(FixedArm::new(nominal, ee, q), FixedArm::new(truth, ee, q))
            }
            (UrdfBase::FreeFlying | UrdfBase::FreeFloating, 7) => {
                let mode = if self.base == UrdfBase::FreeFlying {
                    SpaceRobotMode::FreeFlying
                } else {
                    SpaceRobotMode::FreeFloating
                };
                let q: [f64; 7] = neutral(7).try_into().expect("7 joints");
                UrdfPlants::Floating(
                    SpaceRobot::with_end_effector(nominal, mode, ee, q),
                    SpaceRobot::with_end_effector(truth, mode, ee, q),
                )
            }
            _ => return Err(unsupported()),
        })
    }
}
