//! `detumble dynamics`: evaluates the rigid-body quantities of a model on a
//! list of states read from JSON (for cross-checks against other libraries).
//!
//! Input `{"cases": [{"inputs": {...}}, ...]}` with `q_joints`, `qd_joints`,
//! `tau_joints` (chain order) and, floating, `base_position`, `base_R` (3×3
//! row-major), `base_lin_vel_world` (velocity of the base origin),
//! `base_ang_vel_world`. Output `{"cases": [{"outputs": {...}}, ...]}` in the
//! same order, SI units, matrices as row-major nested lists.

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, UnitQuaternion};
use serde_json::{Map, Value, json};

use crate::model::multibody::{
    MultibodyData, MultibodyModel, RootJoint, aba, bias_forces, crba, frame_jacobian, frame_se3, generalized_inertia,
    generalized_jacobian, kinetic_energy, momentum,
};

/// Arguments of `detumble dynamics`.
#[derive(clap::Args, Debug, Clone)]
pub struct DynamicsArgs {
    /// A URDF file, or `space-robot` for the Table 1 robot built from its DH table.
    #[arg(long)]
    pub model: String,
    /// Floating (6-DOF) root.
    #[arg(long, conflicts_with = "fixed", required_unless_present = "fixed")]
    pub floating: bool,
    /// Root welded to the world.
    #[arg(long)]
    pub fixed: bool,
    /// Name of the end-effector frame (a link name).
    #[arg(long)]
    pub ee: String,
    /// Input case file (JSON).
    #[arg(long)]
    pub input: PathBuf,
    /// Output file (JSON).
    #[arg(long)]
    pub output: PathBuf,
}

fn vec_field(inputs: &Map<String, Value>, ctx: &str, name: &str, len: usize) -> Result<Vec<f64>> {
    let v = inputs.get(name).ok_or_else(|| anyhow!("{ctx}.{name}: missing"))?;
    let arr = v.as_array().ok_or_else(|| anyhow!("{ctx}.{name}: expected a list of {len} numbers"))?;
    if arr.len() != len {
        bail!("{ctx}.{name}: expected {len} numbers, got {}", arr.len());
    }
    arr.iter()
        .enumerate()
        .map(|(k, x)| {
            x.as_f64().filter(|f| f.is_finite()).ok_or_else(|| anyhow!("{ctx}.{name}[{k}]: not a finite number"))
        })
        .collect()
}

fn mat3_field(inputs: &Map<String, Value>, ctx: &str, name: &str) -> Result<Matrix3<f64>> {
    let v = inputs.get(name).ok_or_else(|| anyhow!("{ctx}.{name}: missing"))?;
    let rows = v.as_array().filter(|r| r.len() == 3).ok_or_else(|| anyhow!("{ctx}.{name}: expected 3 rows"))?;
    let mut m = Matrix3::zeros();
    for (r, row) in rows.iter().enumerate() {
        let row =
            row.as_array().filter(|c| c.len() == 3).ok_or_else(|| anyhow!("{ctx}.{name}[{r}]: expected 3 numbers"))?;
        for (c, x) in row.iter().enumerate() {
            m[(r, c)] = x
                .as_f64()
                .filter(|f| f.is_finite())
                .ok_or_else(|| anyhow!("{ctx}.{name}[{r}][{c}]: not a finite number"))?;
        }
    }
    let err = (m.transpose() * m - Matrix3::identity()).norm();
    if err > 1e-6 || m.determinant() <= 0.0 {
        bail!("{ctx}.{name}: not a rotation matrix (‖RᵀR − I‖ = {err:.3e}, det = {:.6})", m.determinant());
    }
    Ok(m)
}

fn mat_json(m: &DMatrix<f64>) -> Value {
    Value::Array((0..m.nrows()).map(|r| Value::Array((0..m.ncols()).map(|c| json!(m[(r, c)])).collect())).collect())
}

fn vec_json(v: &[f64]) -> Value {
    Value::Array(v.iter().map(|x| json!(x)).collect())
}

/// Runs the command.
pub fn run(args: &DynamicsArgs) -> Result<()> {
    let root = if args.floating { RootJoint::Floating } else { RootJoint::Fixed };
    let model = if args.model == "space-robot" {
        MultibodyModel::space_robot(root)
    } else {
        MultibodyModel::from_urdf_file(std::path::Path::new(&args.model), root)
            .with_context(|| format!("--model {}", args.model))?
    };
    let ee = model.frame_id(&args.ee).ok_or_else(|| anyhow!("--ee: no frame named `{}` in the model", args.ee))?;
    let text = std::fs::read_to_string(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let doc: Value = serde_json::from_str(&text).with_context(|| format!("parsing {}", args.input.display()))?;
    let cases = doc.get("cases").and_then(Value::as_array).ok_or_else(|| anyhow!("cases: missing or not a list"))?;

    let n = model.n_joints();
    let nv = model.nv();
    let off = model.joint_offset();
    let floating = model.is_floating();
    let mut data = MultibodyData::new(&model);
    let mut jac = DMatrix::zeros(6, nv);
    let mut out_cases = Vec::with_capacity(cases.len());
    for (k, case) in cases.iter().enumerate() {
        let ctx = format!("cases[{k}].inputs");
        let inputs =
            case.get("inputs").and_then(Value::as_object).ok_or_else(|| anyhow!("{ctx}: missing or not an object"))?;
        let qj = vec_field(inputs, &ctx, "q_joints", n)?;
        let qdj = vec_field(inputs, &ctx, "qd_joints", n)?;
        let tauj = vec_field(inputs, &ctx, "tau_joints", n)?;
        let mut q = DVector::zeros(model.nq());
        let mut v = DVector::zeros(nv);
        let mut tau = DVector::zeros(nv);
        if floating {
            let p = vec_field(inputs, &ctx, "base_position", 3)?;
            let r = mat3_field(inputs, &ctx, "base_R")?;
            let vl = vec_field(inputs, &ctx, "base_lin_vel_world", 3)?;
            let w = vec_field(inputs, &ctx, "base_ang_vel_world", 3)?;
            let quat = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
            q.as_mut_slice()[..3].copy_from_slice(&p);
            q.as_mut_slice()[3..7].copy_from_slice(quat.coords.as_slice());
            q.as_mut_slice()[7..].copy_from_slice(&qj);
            v.as_mut_slice()[..3].copy_from_slice(&vl);
            v.as_mut_slice()[3..6].copy_from_slice(&w);
        } else {
            q.as_mut_slice().copy_from_slice(&qj);
        }
        v.as_mut_slice()[off..].copy_from_slice(&qdj);
        tau.as_mut_slice()[off..].copy_from_slice(&tauj);
        let (q, v, tau) = (q.as_slice(), v.as_slice(), tau.as_slice());

        let mut out = Map::new();
        let m = crba(&model, &mut data, q).clone();
        out.insert("M".into(), mat_json(&m));
        out.insert("h".into(), vec_json(bias_forces(&model, &mut data, q, v).as_slice()));
        let qdd = aba(&model, &mut data, q, v, tau).clone();
        out.insert("qdd".into(), vec_json(qdd.as_slice()));
        out.insert("qdd_joints".into(), vec_json(&qdd.as_slice()[off..]));
        frame_jacobian(&model, &mut data, q, ee, &mut jac);
        let pose = frame_se3(&model, &data, ee);
        out.insert("ee_position".into(), vec_json(pose.trans.as_slice()));
        let rot = DMatrix::from_fn(3, 3, |r, c| pose.rot[(r, c)]);
        out.insert("ee_rotation".into(), mat_json(&rot));
        out.insert("J_ee".into(), mat_json(&jac));
        out.insert("kinetic_energy".into(), json!(kinetic_energy(&model, &mut data, q, v)));
        if floating {
            let mj = m.view((6, 6), (n, n)).into_owned();
            out.insert("M_joints".into(), mat_json(&mj));
            out.insert("H_star".into(), mat_json(generalized_inertia(&model, &mut data, q)));
            out.insert("J_star".into(), mat_json(generalized_jacobian(&model, &mut data, q, ee)));
            let com = crate::model::multibody::center_of_mass(&model, &mut data, q);
            out.insert("com_position".into(), vec_json(com.as_slice()));
            let (lin, ang) = momentum(&model, &mut data, q, v);
            out.insert("linear_momentum".into(), vec_json(lin.as_slice()));
            out.insert("angular_momentum_com".into(), vec_json(ang.as_slice()));
        }
        out_cases.push(json!({ "outputs": Value::Object(out) }));
    }
    let text = serde_json::to_string_pretty(&json!({ "cases": out_cases }))?;
    std::fs::write(&args.output, text).with_context(|| format!("writing {}", args.output.display()))?;
    Ok(())
}
