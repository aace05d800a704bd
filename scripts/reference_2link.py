#!/usr/bin/env python3
"""Scalar pure-Python reference of the S2 closed-loop run of the 2-link arm.

What it is: an independent re-implementation, by default in plain Python floats
and small tuples (standard library only, deliberately scalar), of the paper's
scenario S2 (studies/paper_2link_s2.toml): the 2-link arm under backstepping
control with a finite-time integral sliding-mode disturbance observer (FTISMDO).

What it implements: our reading of the paper (docs/paper.md) with the `paper`
preset: corrected coupling M2 = m2 r2 l1 cos(q2 - q1) with Christoffel C,
epsilon = 0.5, the
sign-consistent law with dynamic compensation tau = M0 u + C0 qdot_m, torque
disturbance channel, kinematic observer channel, a Levant differentiator of
order 1, the ||xdot2|| 10 ms lag, boundary layer eps1 = 0.01, a 2 N*m clip per
coordinate, measurement errors of eq. 67. One augmented 16-state ODE
[q, qdot, p, I, phi_hat, y0, y1, lag] is integrated by RK4 (dt = 1e-4 s, 50 s:
500 000 steps, 4 right-hand sides each) with the controller evaluated at every
stage. Pulses and noise are evaluated at the step midpoint (constant over a
step), measurement errors at each stage time. The noise (uniform in
[-4e-6, 4e-6] N*m, 1 ms hold) is drawn from random.Random(seed), not Rust's
ChaCha8, so only metrics, not trajectories, are comparable with noise on.
beta1 is sup_q ||dM(q)||_2 = 0.0243759 as the spec says, as is the Rust default
(--beta1 to change it).

How it is used: `cargo bench --bench per_run -- 2-link --python [--numpy]` runs
it once (per path) and reports the ratio cpu_s(Python) / cpu_s(Rust) for the same
work, a figure that does not depend on the machine (as much as an absolute time
does); with --no-noise --trajectory it is the short-horizon cross-check of the
Rust run in tests/it/two_link_paper.rs (the scalar path agrees to the bit for about
half a second, then drifts apart through the sgn terms, from round-off alone).

With --numpy it runs the same model as a "numpy per-step implementation", the way
one would typically write it in numpy: the state, the 2-vectors and the 2x2
matrices (M, C, M0^-1) are np.float64 arrays and every RK stage evaluates the
right-hand side with small-array numpy operations (@, np.linalg.inv/solve/norm,
np.copysign, **, np.clip, np.sin), with no vectorisation over time (the closed
loop cannot be) and no compilation. Everything but the per-stage arithmetic (the
parameters, the pulse and noise schedule, the RK4 loop, the output) is shared
with the scalar path; numpy is imported only then, with OPENBLAS_NUM_THREADS
defaulting to 1 so that cpu_s is one thread's work, like the scalar path's. The
two paths differ only in rounding order, where BLAS/LAPACK (@, inv, solve, norm)
do not follow the closed forms above; the chattering observer (|s|^0.04 near
s = 0) amplifies that, chiefly the plant's LU solve vs solve2's Cramer rule, so
with --no-noise they agree over 0.3 s to ~1e-11 in q, ~1e-10 in qdot, ~1e-7 in tau
(to the bit with the 2x2 algebra done in the scalar order), and their metrics
with noise on agree closely. cpu_s is then the cost of the numpy way.

    python3 scripts/reference_2link.py [--duration S] [--no-noise] [--numpy] [--trajectory out.csv]
"""
import argparse
import csv
import json
import math
import os
import random
import time
from collections import namedtuple

# --- plant (eq. 62-66), epsilon = 0.5 ---
J1, J2, M1, M2, L1_LEN, R1, R2, EPS = 0.1169, 0.0042, 6.1643, 1.3212, 0.27, 0.1235, 0.1133, 0.5
DM1 = 0.01 + 0.004 * EPS + 0.014 * EPS * EPS
DM3 = 0.008 + 0.007 * EPS + 0.015 * EPS * EPS
DM2 = 0.018 * EPS
NOM = (J1 + M1 * R1 * R1 + M2 * L1_LEN * L1_LEN, J2 + M2 * R2 * R2, M2 * R2 * L1_LEN)  # M11, M22, K
TRUE = (NOM[0] + DM1, NOM[1] + DM3, NOM[2] + DM2)
# beta1 = sup_q ||dM(q)||_2 (largest eigenvalue magnitude, at |cos| = 1): 0.0243759...
BETA1 = abs(0.5 * (DM1 + DM3)) + math.sqrt((0.5 * (DM1 - DM3)) ** 2 + DM2 * DM2)

# --- controller (eq. 68-70, paper preset) ---
K1, K2, LAG_TC, EPS1, TAU_MAX = 0.5, 0.0, 0.01, 0.01, 2.0
OBS_L1, OBS_L2, OBS_A1, OBS_A2, OBS_C1, OBS_B1, OBS_B2, OBS_BIG_L1 = 0.08, 0.07, 0.04, 0.04, 0.04, 0.07, 0.08, 0.08
DIFF_LIP, DIFF_LAMBDA0, DIFF_LAMBDA1 = 1.0, 1.1, 1.5

# --- scenario S2 (studies/paper_2link_s2.toml) ---
DT = 1e-4
Q0 = (1.0471975511965976, -0.5235987755982988)
ERR_POS, ERR_VEL, ERR_PHASE, ERR_OMEGA = (1e-4, 8e-5), (3e-5, 2e-5), (5.0, 3.0), (0.5, 0.7)
ONE_SHOT = ((0.0, 10.0, 30.0), 0.02, (15.0, 15.0))  # onsets (s), width (s), torque per joint (N*m)
TRAINS = ((10.0, 0.03, (15.0, 0.0)), (10.0, 0.02, (0.0, 10.0)))  # period, width, torque; from t = 0
NOISE_AMP, NOISE_HOLD = 4e-6, 1e-3
RECORD_EVERY = 10  # steps (1 ms)


def sgn(x):
    return 0.0 if x == 0.0 else math.copysign(1.0, x)


def sig(x, a):
    """|x|^a sgn(x)."""
    return 0.0 if x == 0.0 else math.copysign(abs(x) ** a, x)


def measurement_errors(t):
    """Delta x1, Delta x2 of eq. 67 at time t."""
    s1, s2 = math.sin(ERR_PHASE[0] + ERR_OMEGA[0] * t), math.sin(ERR_PHASE[1] + ERR_OMEGA[1] * t)
    return (ERR_POS[0] * s1, ERR_POS[1] * s2), (ERR_VEL[0] * s1, ERR_VEL[1] * s2)


def mass_coriolis(coef, q, v):
    """M(q) as (m11, m12, m22) and C(q, v) v for coefficients (M11, M22, K)."""
    m11, m22, k = coef
    d = q[1] - q[0]
    s, c = math.sin(d), math.cos(d)
    return (m11, k * c, m22), (-k * s * v[1] * v[1], k * s * v[0] * v[0])


def solve2(m, f):
    """M^-1 f for symmetric M = (a, b, c)."""
    a, b, c = m
    inv_det = 1.0 / (a * c - b * b)
    return ((c * f[0] - b * f[1]) * inv_det, (a * f[1] - b * f[0]) * inv_det)


def inv_norm2(m):
    """||M^-1||_2 = 1 / lambda_min = lambda_max / det for symmetric positive definite M."""
    a, b, c = m
    hs, hd = 0.5 * (a + c), 0.5 * (a - c)
    return (abs(hs) + math.sqrt(hd * hd + b * b)) / abs(a * c - b * b)


def norm2(x):
    return math.sqrt(x[0] * x[0] + x[1] * x[1])


def observer_outputs(s0, y1, integral):
    """FTISMDO of one joint: (integrand g, dphi_hat/dt), with s0' estimated by y1."""
    s1 = y1 + integral
    g = OBS_L1 * sig(s0, OBS_A1) + OBS_L2 * sig(y1, OBS_A2)
    return g, g + OBS_B1 * sig(s1, OBS_C1) + OBS_B2 * s1 + OBS_BIG_L1 * sgn(s1)


def differentiator_rates(s0, y0, y1):
    """Levant differentiator of order 1 (super-twisting) fed s0: (y0', y1')."""
    e = y0 - s0
    h0 = -DIFF_LAMBDA1 * math.sqrt(DIFF_LIP) * math.copysign(math.sqrt(abs(e)), e) + y1
    return h0, -DIFF_LAMBDA0 * DIFF_LIP * sgn(y1 - h0)


def pulses(t_mid, duration):
    """Pulse torques (N*m) over the step with midpoint t_mid; each active on [t_k, t_k + width)."""
    d = [0.0, 0.0]
    onsets, width, amp = ONE_SHOT
    if any(o <= t_mid < o + width for o in onsets if o < duration):
        d[0] += amp[0]
        d[1] += amp[1]
    for period, width, amp in TRAINS:
        last = period * math.floor(t_mid / period)
        if t_mid < last + width:
            d[0] += amp[0]
            d[1] += amp[1]
    return d


def law(z1, z2, ev, phi, phi_rate, robust):
    """Sign-consistent law (acceleration) of one joint; robust = rho nu_j."""
    return -z1 - K2 * z2 - K1 * ev - K1 * phi - phi_rate - robust


def clip(tau):
    return min(max(tau, -TAU_MAX), TAU_MAX)


def rhs(t, x, dist, beta1):
    """Derivative of the augmented state at stage time t; also (tau_cmd, tau_applied)."""
    q, v = (x[0], x[1]), (x[2], x[3])
    dq1, dv1 = measurement_errors(t)
    qm, vm = (q[0] + dq1[0], q[1] + dq1[1]), (v[0] + dv1[0], v[1] + dv1[1])
    p, integral, phi, y0, y1, lag = x[4:6], x[6:8], x[8:10], x[10:12], x[12:14], x[14:16]

    # observer (kinematic channel: y = z1 = q_m, known rate w = qdot_m)
    s0 = (qm[0] - p[0], qm[1] - p[1])
    g_1, phi_rate_1 = observer_outputs(s0[0], y1[0], integral[0])
    g_2, phi_rate_2 = observer_outputs(s0[1], y1[1], integral[1])
    phi_rate = (phi_rate_1, phi_rate_2)

    # backstepping law (eq. 34, 35, sign-consistent 50, 69) and dynamic compensation
    m0, h = mass_coriolis(NOM, qm, vm)
    z1, ev = qm, vm
    z2 = (ev[0] + (K1 * z1[0] + phi[0]), ev[1] + (K1 * z1[1] + phi[1]))  # e_v - r, r = -(k1 z1 + phi_hat)
    rho = beta1 * inv_norm2(m0) * (K1 * norm2(z1) + norm2(phi) + norm2(lag))
    scale = 1.0 / (norm2(z2) + EPS1)  # nu(z2) = z2 * scale
    u = (law(z1[0], z2[0], ev[0], phi[0], phi_rate[0], z2[0] * scale * rho),
         law(z1[1], z2[1], ev[1], phi[1], phi_rate[1], z2[1] * scale * rho))
    tau_cmd = (m0[0] * u[0] + m0[1] * u[1] + h[0], m0[1] * u[0] + m0[2] * u[1] + h[1])
    tau = (clip(tau_cmd[0]), clip(tau_cmd[1]))

    # nominal acceleration of the applied torque, for the ||xdot2|| lag
    a_nom = solve2(m0, (tau[0] - h[0], tau[1] - h[1]))
    d0_1, d1_1 = differentiator_rates(s0[0], y0[0], y1[0])
    d0_2, d1_2 = differentiator_rates(s0[1], y0[1], y1[1])

    # true plant: (M0 + dM) qddot + (C0 + dC) qdot = tau + d
    m, cv = mass_coriolis(TRUE, q, v)
    acc = solve2(m, (tau[0] + dist[0] - cv[0], tau[1] + dist[1] - cv[1]))
    dx = [v[0], v[1], acc[0], acc[1],
          ev[0] + phi[0], ev[1] + phi[1], g_1, g_2, phi_rate_1, phi_rate_2,
          d0_1, d0_2, d1_1, d1_2,
          (a_nom[0] - lag[0]) / LAG_TC, (a_nom[1] - lag[1]) / LAG_TC]
    return dx, tau_cmd, tau


def initial_state():
    """Plant at rest at Q0; observer p = q_m(0) (s0 = 0), everything else 0."""
    dq1, _ = measurement_errors(0.0)
    return [Q0[0], Q0[1], 0.0, 0.0, Q0[0] + dq1[0], Q0[1] + dq1[1]] + [0.0] * 10


# The pieces of the RK4 loop that depend on how the state is represented.
Model = namedtuple("Model", "initial_state rhs vector axpy rk4_sum")
SCALAR = Model(
    initial_state=initial_state,
    rhs=rhs,
    vector=tuple,
    axpy=lambda x, c, k: [x[i] + c * k[i] for i in range(16)],  # x + c k
    rk4_sum=lambda x, k1, k2, k3, k4, h6, h3: [x[i] + h6 * k1[i] + h3 * k2[i] + h3 * k3[i] + h6 * k4[i]
                                               for i in range(16)],
)


def numpy_model():
    """The same model as `rhs` above, written per step with numpy arrays (--numpy)."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads OpenBLAS
    import numpy as np

    err_pos, err_vel = np.array(ERR_POS), np.array(ERR_VEL)
    err_phase, err_omega = np.array(ERR_PHASE), np.array(ERR_OMEGA)
    norm = np.linalg.norm

    def sig(x, a):
        """|x|^a sgn(x), elementwise (0 at 0)."""
        return np.copysign(np.abs(x) ** a, x)

    def measurement_errors_np(t):
        s = np.sin(err_phase + err_omega * t)
        return err_pos * s, err_vel * s

    def mass_coriolis_np(coef, q, v):
        """M(q) and C(q, v) as 2x2 arrays (Christoffel C, so C(q, v) v = (-K s v2^2, K s v1^2))."""
        m11, m22, k = coef
        d = q[1] - q[0]
        s, c = np.sin(d), np.cos(d)
        return np.array([[m11, k * c], [k * c, m22]]), np.array([[0.0, -k * s * v[1]], [k * s * v[0], 0.0]])

    def observer_outputs_np(s0, y1, integral):
        s1 = y1 + integral
        g = OBS_L1 * sig(s0, OBS_A1) + OBS_L2 * sig(y1, OBS_A2)
        return g, g + OBS_B1 * sig(s1, OBS_C1) + OBS_B2 * s1 + OBS_BIG_L1 * np.sign(s1)

    def differentiator_rates_np(s0, y0, y1):
        e = y0 - s0
        h0 = -DIFF_LAMBDA1 * math.sqrt(DIFF_LIP) * np.copysign(np.sqrt(np.abs(e)), e) + y1
        return h0, -DIFF_LAMBDA0 * DIFF_LIP * np.sign(y1 - h0)

    def rhs_np(t, x, dist, beta1):
        """`rhs`, line for line, on arrays: both joints at once."""
        q, v = x[0:2], x[2:4]
        dq1, dv1 = measurement_errors_np(t)
        qm, vm = q + dq1, v + dv1
        p, integral, phi, y0, y1, lag = x[4:6], x[6:8], x[8:10], x[10:12], x[12:14], x[14:16]

        # observer (kinematic channel: y = z1 = q_m, known rate w = qdot_m)
        s0 = qm - p
        g, phi_rate = observer_outputs_np(s0, y1, integral)

        # backstepping law (eq. 34, 35, sign-consistent 50, 69) and dynamic compensation
        m0, c0 = mass_coriolis_np(NOM, qm, vm)
        h = c0 @ vm
        m0_inv = np.linalg.inv(m0)
        z1, ev = qm, vm
        z2 = ev + (K1 * z1 + phi)  # e_v - r, r = -(k1 z1 + phi_hat)
        rho = beta1 * norm(m0_inv, 2) * (K1 * norm(z1) + norm(phi) + norm(lag))
        scale = 1.0 / (norm(z2) + EPS1)  # nu(z2) = z2 * scale
        u = law(z1, z2, ev, phi, phi_rate, z2 * scale * rho)
        tau_cmd = m0 @ u + h
        tau = np.clip(tau_cmd, -TAU_MAX, TAU_MAX)

        # nominal acceleration of the applied torque, for the ||xdot2|| lag
        a_nom = m0_inv @ (tau - h)
        d0, d1 = differentiator_rates_np(s0, y0, y1)

        # true plant: (M0 + dM) qddot + (C0 + dC) qdot = tau + d
        m, c = mass_coriolis_np(TRUE, q, v)
        acc = np.linalg.solve(m, tau + dist - c @ v)
        dx = np.concatenate((v, acc, ev + phi, g, phi_rate, d0, d1, (a_nom - lag) / LAG_TC))
        return dx, tau_cmd, tau

    return Model(
        initial_state=lambda: np.array(initial_state(), dtype=np.float64),
        rhs=rhs_np,
        vector=lambda d: np.array(d, dtype=np.float64),
        axpy=lambda x, c, k: x + c * k,
        rk4_sum=lambda x, k1, k2, k3, k4, h6, h3: x + h6 * k1 + h3 * k2 + h3 * k3 + h6 * k4,
    )


def simulate(duration, noise=True, seed=0, beta1=BETA1, model=SCALAR):
    """The S2 run; returns (final state, 1 ms trajectory rows, max |q| over the last 5 s, cpu_s)."""
    n_steps = round(duration / DT)
    rng = random.Random(seed)
    n_noise = math.ceil(duration / NOISE_HOLD) + 1
    noise_samples = [(rng.uniform(-NOISE_AMP, NOISE_AMP), rng.uniform(-NOISE_AMP, NOISE_AMP)) if noise
                     else (0.0, 0.0) for _ in range(n_noise)]
    rhs_, vector, axpy, rk4_sum = model.rhs, model.vector, model.axpy, model.rk4_sum
    x = model.initial_state()
    rows, tail = [], [0.0, 0.0]
    started = time.process_time()
    for k in range(n_steps + 1):
        t, t_next = k * DT, (k + 1) * DT
        h = t_next - t
        t_mid = t + 0.5 * DT
        d = pulses(t_mid, duration)
        w = noise_samples[min(int(math.floor(t_mid / NOISE_HOLD)), n_noise - 1)]
        dist = vector((d[0] + w[0], d[1] + w[1]))
        k1, _, tau = rhs_(t, x, dist, beta1)  # first stage at (t_k, x_k): the sample
        if k % RECORD_EVERY == 0 or k == n_steps:
            rows.append((t, x[0], x[1], x[2], x[3], tau[0], tau[1]))
        if t >= duration - 5.0:
            tail = [max(tail[0], abs(x[0])), max(tail[1], abs(x[1]))]
        if k == n_steps:
            break
        k2 = rhs_(t + 0.5 * h, axpy(x, h * 0.5, k1), dist, beta1)[0]
        k3 = rhs_(t + 0.5 * h, axpy(x, h * 0.5, k2), dist, beta1)[0]
        k4 = rhs_(t + h, axpy(x, h, k3), dist, beta1)[0]
        h6, h3 = h * (1.0 / 6.0), h * (1.0 / 3.0)
        x = rk4_sum(x, k1, k2, k3, k4, h6, h3)
    return x, rows, tail, time.process_time() - started


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=50.0, help="simulated time (s), default 50")
    ap.add_argument("--no-noise", action="store_true", help="turn the random torque noise off")
    ap.add_argument("--seed", type=int, default=0, help="seed of random.Random for the noise")
    ap.add_argument("--beta1", type=float, default=BETA1, help="beta1 (kg m^2), default sup_q ||dM(q)||_2")
    ap.add_argument("--trajectory", help="write the 1 ms trajectory to this CSV file")
    ap.add_argument("--numpy", action="store_true", help="the numpy per-step implementation of the same run")
    args = ap.parse_args()
    model = numpy_model() if args.numpy else SCALAR
    x, rows, tail, cpu = simulate(args.duration, noise=not args.no_noise, seed=args.seed, beta1=args.beta1,
                                  model=model)
    # float(): the numpy path's entries are np.float64 (whose repr differs); a no-op on the scalar path
    out = {"duration_s": args.duration, "steps": round(args.duration / DT), "cpu_s": cpu,
           "q_final": [float(v) for v in x[:2]]}
    if args.duration >= 5.0:
        out["max_abs_q_last_5s"] = [float(v) for v in tail]
    if args.trajectory:
        with open(args.trajectory, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_s", "q_1_rad", "q_2_rad", "dq_1_rad_s", "dq_2_rad_s", "tau_1_n_m", "tau_2_n_m"])
            w.writerows([repr(float(v)) for v in r] for r in rows)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
