#!/usr/bin/env python3
"""Reference outputs of `detumble dynamics`, computed with Pinocchio.

Usage:
  pinocchio_reference.py --erd-path kinova_description/robots/kinova.urdf
      # prints the absolute path of a file of the example-robot-data package
  pinocchio_reference.py --model FILE.urdf (--floating | --fixed) --ee FRAME \
      --input cases.json --output ref.json
  pinocchio_reference.py --model FILE.urdf --floating --bench   # µs per call

Conventions converted from Pinocchio's:
  * Pinocchio's free-flyer velocity is the base twist in the LOCAL base frame,
    at the base origin: v_pin = T v with T = blockdiag(R^T, R^T, I), our
    v = [velocity of the base origin (world); angular velocity (world); joints].
  * M = T^T M_pin T; generalized forces tau = T^T tau_pin.
  * Our a = 0 corresponds to Pinocchio's a_pin = Tdot v = [-w_b x v_b; 0; 0],
    so h = T^T rnea(q, v_pin, Tdot v); qdd = T^T (aba(q, v_pin, T tau) - Tdot v).
  * Frame Jacobian in LOCAL_WORLD_ALIGNED, times T.
  * Coriolis matrix: C = T^T C_pin T + T^T M_pin Tdot, Tdot = d/dt blockdiag(R^T, R^T, I)
    = blockdiag(-[w_b]x R^T, -[w_b]x R^T, 0).
  * No gravity (space).
"""
import argparse
import json
import sys
import time

import numpy as np
import pinocchio as pin


def skew(x):
    return np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])


def build(model_path, floating):
    if floating:
        model = pin.buildModelFromUrdf(model_path, pin.JointModelFreeFlyer())
    else:
        model = pin.buildModelFromUrdf(model_path)
    model.gravity.setZero()
    return model


def joint_config(model, qj, floating):
    """Pinocchio joint positions from joint angles (continuous joints use cos, sin)."""
    out = []
    k = 0
    for j in model.joints[(2 if floating else 1):]:
        if j.nq == 2 and j.nv == 1:
            out += [np.cos(qj[k]), np.sin(qj[k])]
        else:
            out.append(qj[k])
        k += j.nv
    assert k == len(qj), f"{len(qj)} joint angles for a model with {k} joint velocities"
    return np.array(out)


def state(model, inputs, floating):
    qj_angles = np.array(inputs["q_joints"], dtype=float)
    qj = joint_config(model, qj_angles, floating)
    qdj = np.array(inputs["qd_joints"], dtype=float)
    tauj = np.array(inputs["tau_joints"], dtype=float)
    n = len(qdj)
    if floating:
        p = np.array(inputs["base_position"], dtype=float)
        R = np.array(inputs["base_R"], dtype=float)
        vl = np.array(inputs["base_lin_vel_world"], dtype=float)
        w = np.array(inputs["base_ang_vel_world"], dtype=float)
        quat = pin.Quaternion(R)
        quat.normalize()
        q = np.concatenate([p, quat.coeffs(), qj])  # coeffs(): x, y, z, w
        v_ours = np.concatenate([vl, w, qdj])
        tau_ours = np.concatenate([np.zeros(6), tauj])
        T = np.eye(6 + n)
        T[:3, :3] = R.T
        T[3:6, 3:6] = R.T
        v_pin = T @ v_ours
        Tdot_v = np.zeros(6 + n)
        Tdot_v[:3] = -np.cross(v_pin[3:6], v_pin[:3])
    else:
        q, v_ours, tau_ours = qj, qdj, tauj
        T = np.eye(n)
        v_pin = v_ours
        Tdot_v = np.zeros(n)
    assert q.shape[0] == model.nq, f"q has {q.shape[0]} entries, model nq = {model.nq}"
    return q, v_ours, tau_ours, T, v_pin, Tdot_v


def outputs(model, data, ee_id, inputs, floating):
    q, v, tau, T, v_pin, Tdot_v = state(model, inputs, floating)
    nv = model.nv
    M_pin = pin.crba(model, data, q).copy()
    M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
    M = T.T @ M_pin @ T
    h = T.T @ pin.rnea(model, data, q, v_pin, Tdot_v)
    # Coriolis matrix: with J_ours = J_pin T, C = T^T C_pin T + T^T M_pin Tdot
    C_pin = pin.computeCoriolisMatrix(model, data, q, v_pin).copy()
    Tdot = np.zeros_like(T)
    if floating:
        w_b = v_pin[3:6]
        Tdot[:3, :3] = -skew(w_b) @ T[:3, :3]
        Tdot[3:6, 3:6] = -skew(w_b) @ T[3:6, 3:6]
    C = T.T @ C_pin @ T + T.T @ M_pin @ Tdot
    a_pin = pin.aba(model, data, q, v_pin, T @ tau)
    qdd = T.T @ (a_pin - Tdot_v)
    pin.forwardKinematics(model, data, q, v_pin)
    pin.updateFramePlacements(model, data)
    oMf = data.oMf[ee_id]
    J_pin = pin.computeFrameJacobian(model, data, q, ee_id, pin.LOCAL_WORLD_ALIGNED)
    J = J_pin @ T
    ke = pin.computeKineticEnergy(model, data, q, v_pin)
    off = 6 if floating else 0
    out = {
        "M": M.tolist(),
        "h": h.tolist(),
        "qdd": qdd.tolist(),
        "C": C.tolist(),
        "qdd_joints": qdd[off:].tolist(),
        "ee_position": oMf.translation.tolist(),
        "ee_rotation": oMf.rotation.tolist(),
        "J_ee": J.tolist(),
        "kinetic_energy": float(ke),
    }
    if floating:
        Hbb, Hbm, Hmm = M[:6, :6], M[:6, 6:], M[6:, 6:]
        X = np.linalg.solve(Hbb, Hbm)
        out["M_joints"] = Hmm.tolist()
        out["H_star"] = (Hmm - Hbm.T @ X).tolist()
        out["J_star"] = (J[:, 6:] - J[:, :6] @ X).tolist()
        out["com_position"] = pin.centerOfMass(model, data, q).tolist()
        hg = pin.computeCentroidalMomentum(model, data, q, v_pin)
        out["linear_momentum"] = hg.linear.tolist()
        out["angular_momentum_com"] = hg.angular.tolist()
    return out


def bench(model, n_calls=200000):
    data = model.createData()
    rng = np.random.default_rng(1)
    q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    v = rng.standard_normal(model.nv)
    a = rng.standard_normal(model.nv)
    res = {}
    for name, fn in [
        ("crba", lambda: pin.crba(model, data, q)),
        ("rnea", lambda: pin.rnea(model, data, q, v, a)),
        ("aba", lambda: pin.aba(model, data, q, v, a)),
    ]:
        for _ in range(1000):
            fn()
        t0 = time.perf_counter()
        for _ in range(n_calls):
            fn()
        res[name] = (time.perf_counter() - t0) / n_calls * 1e6
    # Python-call overhead of a trivial bound function, to subtract
    t0 = time.perf_counter()
    for _ in range(n_calls):
        pin.neutral(model)
    res["call_overhead_upper_bound"] = (time.perf_counter() - t0) / n_calls * 1e6
    return res


def erd_path(rel):
    """Absolute path of `rel` in example-robot-data (PyPI `example-robot-data`
    installs its robots under the cmeel prefix, next to Pinocchio)."""
    import os

    candidates = []
    try:
        import example_robot_data  # older releases ship a Python module

        candidates.append(os.path.join(os.path.dirname(example_robot_data.__file__), "robots"))
    except ImportError:
        pass
    prefix = os.path.dirname(pin.__file__)
    for _ in range(6):
        prefix = os.path.dirname(prefix)
        candidates.append(os.path.join(prefix, "share", "example-robot-data", "robots"))
    for c in candidates:
        path = os.path.join(c, rel)
        if os.path.isfile(path):
            return os.path.abspath(path)
    raise SystemExit(f"example-robot-data file {rel} not found (pip install example-robot-data); looked in {candidates}")


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "--erd-path":
        print(erd_path(sys.argv[2]))
        return 0
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--floating", action="store_true")
    g.add_argument("--fixed", action="store_true")
    ap.add_argument("--ee")
    ap.add_argument("--input")
    ap.add_argument("--output")
    ap.add_argument("--bench", action="store_true")
    args = ap.parse_args()
    model = build(args.model, args.floating)
    if args.bench:
        print(json.dumps(bench(model)))
        return 0
    if not (args.ee and args.input and args.output):
        ap.error("--ee, --input and --output are required")
    data = model.createData()
    if not model.existFrame(args.ee):
        print(f"no frame named {args.ee}", file=sys.stderr)
        return 2
    ee_id = model.getFrameId(args.ee)
    with open(args.input) as f:
        cases = json.load(f)["cases"]
    out = [{"outputs": outputs(model, data, ee_id, c["inputs"], args.floating)} for c in cases]
    with open(args.output, "w") as f:
        json.dump({"cases": out}, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
