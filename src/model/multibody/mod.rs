//! Rigid-body dynamics of kinematic trees (the 13-DOF free-floating space
//! robot and any URDF arm), on nalgebra static types, allocation-free per call.
//!
//! * [`spatial`]: 6-D motion/force vectors, rigid transforms (rotation +
//!   translation), spatial inertias, `[linear; angular]` ordering.
//! * [`tree`]: bodies with revolute, prismatic or fixed joints (fixed-joint
//!   links merged into their parent), root fixed or floating (6 DOF).
//! * [`urdf`], [`dh`], [`space_robot`]: model sources.
//! * [`algorithms`]: forward kinematics, frame Jacobian, CRBA, RNEA, ABA,
//!   Coriolis matrix and its products M a + C w, centre of mass, momentum, kinetic energy.
//! * [`floating`]: generalized inertia H* and Jacobian J* of a free-floating
//!   arm; configuration rate, integration and difference.
//!
//! Floating-base convention: `q = [p (3, world, m) | quaternion (i, j, k, w) |
//! joints]`, `v = [velocity of the base origin (world) | angular velocity
//! (world) | joint rates]`; generalized forces are their power duals (world
//! force at the base origin, world torque about it, joint torques). No gravity.
//!
//! References: R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer
//! 2008 (RNEA ch. 5, CRBA ch. 6, ABA ch. 7); J. Carpentier et al., "The
//! Pinocchio C++ library", SII 2019; S. Echeandia and P. M. Wensing,
//! "Numerical methods to compute the Coriolis matrix and Christoffel symbols
//! for rigid-body systems", J. Comput. Nonlinear Dyn. 16 (2021); Y. Umetani and
//! K. Yoshida, "Resolved motion rate control of space manipulators with
//! generalized Jacobian matrix", IEEE TRA 5(3) 1989.

pub mod algorithms;
pub mod dh;
pub mod floating;
pub mod space_robot;
pub mod spatial;
pub mod tree;
pub mod urdf;

pub use algorithms::{
    MultibodyData, aba, bias_forces, center_of_mass, coriolis_matrix, crba, forward_kinematics, frame_jacobian,
    frame_pose, frame_se3, kinetic_energy, mass_coriolis_product, momentum, rnea,
};
pub use floating::{
    config_difference, config_difference_into, config_rate, generalized_inertia, generalized_jacobian,
    integrate_config, normalize_config,
};
pub use tree::{FrameId, JointKind, MultibodyModel, RootJoint};

/// Errors of model construction; each names the offending element.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum MultibodyError {
    #[error("cannot read `{path}`: {message}")]
    Io { path: String, message: String },
    #[error("URDF parse error: {message}")]
    Urdf { message: String },
    #[error("the URDF has {count} {what}: more than the limit of {limit}")]
    TooLarge { what: &'static str, count: usize, limit: usize },
    #[error("link `{link}` is defined twice")]
    DuplicateLink { link: String },
    #[error("joint `{joint}` is defined twice")]
    DuplicateJoint { joint: String },
    #[error("joint `{joint}`: parent link `{link}` does not exist")]
    MissingParent { joint: String, link: String },
    #[error("joint `{joint}`: child link `{link}` does not exist")]
    MissingChild { joint: String, link: String },
    #[error("kinematic loop: link `{link}` {detail}")]
    Loop { link: String, detail: String },
    #[error("no root link: {detail}")]
    NoRoot { detail: String },
    #[error("several root links (`{first}`, `{second}`): the links must form one tree")]
    MultipleRoots { first: String, second: String },
    #[error("joint `{joint}` has unknown type `{kind}`")]
    UnknownJointType { joint: String, kind: String },
    #[error("joint `{joint}` has unsupported type `{kind}` (revolute, continuous, prismatic, fixed only)")]
    UnsupportedJointType { joint: String, kind: String },
    #[error("joint `{joint}` has a zero or non-finite axis")]
    ZeroAxis { joint: String },
    #[error(
        "link `{link}` has mass {mass} kg: a moving body needs a positive mass (zero is allowed only for frames attached by fixed joints)"
    )]
    NonPositiveMass { link: String, mass: f64 },
    #[error("link `{link}` has no <inertial>: a moving body needs a mass and an inertia")]
    MissingInertial { link: String },
    #[error("link `{link}` has an invalid inertia: {reason}")]
    InvalidInertia { link: String, reason: String },
}
