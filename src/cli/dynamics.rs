//! `detumble dynamics`: evaluates the rigid-body quantities of a model on a
//! list of states read from JSON (for cross-checks against other libraries).
//!
//! Input `{"cases": [{"inputs": {...}}, ...]}` with `q_joints`, `qd_joints`,
//! `tau_joints` (chain order) and, floating, `base_position`, `base_R` (3×3
//! row-major), `base_lin_vel_world` (velocity of the base origin),
//! `base_ang_vel_world`. Output `{"cases": [{"outputs": {...}}, ...]}` in the
//! same order, SI units, matrices as row-major nested lists. Besides the
//! keys of the issue, `C` is the Coriolis matrix (`C v = h`, `Ṁ − 2C` skew).
//! A non-finite output (inputs too large for the model) is refused, naming the
//! quantity and the case, and nothing is written.

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, UnitQuaternion};
use serde_json::{Map, Value, json};

use super::Failure;
use crate::model::multibody::{
    FrameId, MultibodyData, MultibodyError, MultibodyModel, RootJoint, aba, bias_forces, coriolis_matrix, crba,
    frame_jacobian, frame_se3, generalized_inertia, generalized_jacobian, kinetic_energy, momentum,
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

/// The outputs of one case, each checked finite as it is added (a non-finite value
/// names its quantity and case instead of turning into a JSON `null`).
struct Outputs {
    /// `cases[k].outputs`, for messages.
    ctx: String,
    map: Map<String, Value>,
}

impl Outputs {
    /// Add `json` as output `name` if every one of `values` (its entries) is finite.
    fn values(&mut self, name: &str, json: Value, values: impl IntoIterator<Item = f64>) -> Result<()> {
        if let Some((i, x)) = values.into_iter().enumerate().find(|(_, x)| !x.is_finite()) {
            bail!(
                "{}.{name}: not finite ({x} at index {i}, row-major): the case's inputs are out of the range \
                 this model can evaluate",
                self.ctx
            );
        }
        self.map.insert(name.into(), json);
        Ok(())
    }

    fn matrix(&mut self, name: &str, m: &DMatrix<f64>) -> Result<()> {
        let rows = (0..m.nrows()).map(|r| Value::Array((0..m.ncols()).map(|c| json!(m[(r, c)])).collect()));
        self.values(name, Value::Array(rows.collect()), m.transpose().iter().copied())
    }

    fn vector(&mut self, name: &str, v: &[f64]) -> Result<()> {
        self.values(name, Value::Array(v.iter().map(|x| json!(x)).collect()), v.iter().copied())
    }

    fn scalar(&mut self, name: &str, x: f64) -> Result<()> {
        self.values(name, json!(x), [x])
    }
}

/// Runs the command: bad input (model, case file, a non-finite output) exits 2 with
/// nothing written, a file that cannot be read or written 1.
pub fn run(args: &DynamicsArgs) -> Result<(), Failure> {
    let model = load_model(args)?;
    let ee = model.frame_id(&args.ee).ok_or_else(|| {
        let frames: Vec<&str> = model.frames().iter().map(|f| f.name.as_str()).collect();
        Failure::input(anyhow!("--ee: no frame named `{}` in the model (its frames: {})", args.ee, frames.join(", ")))
    })?;
    let bytes = std::fs::read(&args.input).with_context(|| format!("reading {}", args.input.display()));
    let doc: Value = serde_json::from_slice(&bytes.map_err(Failure::io)?)
        .with_context(|| format!("parsing {}", args.input.display()))
        .map_err(Failure::input)?;
    let cases = doc.get("cases").and_then(Value::as_array);
    let cases = cases.ok_or_else(|| Failure::input(anyhow!("cases: missing or not a list")))?;
    let out_cases = evaluate(&model, ee, cases).map_err(Failure::input)?;
    let text = serde_json::to_string_pretty(&json!({ "cases": out_cases })).map_err(Failure::io)?;
    crate::atomic_write::write_file(&args.output, text.as_bytes())
        .with_context(|| format!("writing {}", args.output.display()))
        .map_err(Failure::io)
}

/// The model of `--model`: a file that cannot be read is an I/O failure, anything else bad input.
fn load_model(args: &DynamicsArgs) -> Result<MultibodyModel, Failure> {
    let root = if args.floating { RootJoint::Floating } else { RootJoint::Fixed };
    if args.model == "space-robot" {
        return Ok(MultibodyModel::space_robot(root));
    }
    MultibodyModel::from_urdf_file(std::path::Path::new(&args.model), root).map_err(|e| {
        let io = matches!(e, MultibodyError::Io { .. });
        let e = anyhow::Error::new(e).context(format!("--model {}", args.model));
        if io { Failure::io(e) } else { Failure::input(e) }
    })
}

/// The outputs of every case, in order.
fn evaluate(model: &MultibodyModel, ee: FrameId, cases: &[Value]) -> Result<Vec<Value>> {
    let n = model.n_joints();
    let nv = model.nv();
    let off = model.joint_offset();
    let floating = model.is_floating();
    let mut data = MultibodyData::new(model);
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

        let mut out = Outputs { ctx: format!("cases[{k}].outputs"), map: Map::new() };
        let m = crba(model, &mut data, q).clone();
        out.matrix("M", &m)?;
        out.vector("h", bias_forces(model, &mut data, q, v).as_slice())?;
        let qdd = aba(model, &mut data, q, v, tau).clone();
        out.vector("qdd", qdd.as_slice())?;
        out.matrix("C", coriolis_matrix(model, &mut data, q, v))?;
        out.vector("qdd_joints", &qdd.as_slice()[off..])?;
        frame_jacobian(model, &mut data, q, ee, &mut jac);
        let pose = frame_se3(model, &data, ee);
        out.vector("ee_position", pose.trans.as_slice())?;
        out.matrix("ee_rotation", &DMatrix::from_fn(3, 3, |r, c| pose.rot[(r, c)]))?;
        out.matrix("J_ee", &jac)?;
        out.scalar("kinetic_energy", kinetic_energy(model, &mut data, q, v))?;
        if floating {
            out.matrix("M_joints", &m.view((6, 6), (n, n)).into_owned())?;
            out.matrix("H_star", generalized_inertia(model, &mut data, q))?;
            out.matrix("J_star", generalized_jacobian(model, &mut data, q, ee))?;
            let com = crate::model::multibody::center_of_mass(model, &mut data, q);
            out.vector("com_position", com.as_slice())?;
            let (lin, ang) = momentum(model, &mut data, q, v);
            out.vector("linear_momentum", lin.as_slice())?;
            out.vector("angular_momentum_com", ang.as_slice())?;
        }
        out_cases.push(json!({ "outputs": Value::Object(out.map) }));
    }
    Ok(out_cases)
}
