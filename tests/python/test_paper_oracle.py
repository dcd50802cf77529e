"""An independent oracle for the paper run: the binary's Table 1 figures against a reference
integrator and DL-ASMC law written here from the equations alone, sharing nothing with the Rust
code but the maths.

What the reference does (docs/controller.md has the same equations):

* Plant, on the horizontal plane. The state is the pose (north x, east y, heading psi) and the
  body velocities (surge u, sway v, yaw rate r). The pose moves with the body velocities turned
  by the heading. The velocities obey  M nu_dot = tau + tau_E - C(nu) nu - D(nu) nu  with the
  paper vehicle's M = diag(215, 265, 80), Fossen's skew Coriolis matrix built from m11 u and
  m22 v, and damping linear plus quadratic in each velocity (70 + 100|u|, 100 + 200|v|,
  50 + 100|r|). The disturbance tau_E is 150 sin(0.13 t) on all three body axes between 200 s
  and 400 s. Each step is one classical Runge-Kutta 4 step with the wrench held and tau_E taken
  at the stage times.
* Reference: the 100 m circle x = 100 sin(0.01 t), y = 100 cos(0.01 t), heading -0.01 t, and
  their exact derivatives. The vehicle starts at (0, 110), heading 0, at rest.
* Law, per earth axis: the tracking error e (heading wrapped to a half turn either side) and its
  rate, the sliding variable s = e_dot + 2 e, the virtual control -(k + 0.5) sat(s) (boundary
  layer 1), and the wrench: the virtual control turned into the body frame and scaled by M.
  The gain k adapts in two layers: a low-pass estimate u_eq of the virtual control (time
  constant 0.5 s) gives the gain error k - |u_eq| / 0.99 - 5; k moves against the sign of that
  error at the rate 0.35 + r_c, and r_c grows by 400 |error| per second while the error
  exceeds 0.7. All three controller states start at 0 and advance by forward Euler from the
  values at the start of each step.
* Figures: errors at every control step from 30 s on; per axis the mean and largest |e| and
  the norm sqrt(sum e^2).

To stay fast (about 10 s of Python) the reference runs the full 600 s at 2 ms instead of 1 ms.
Means and maxima do not depend on the step at this size; the norm is a sum over samples, so it is
compared after scaling by sqrt(2): sqrt(sum e^2) grows with 1 / sqrt(dt). Tolerances: 1 % on the
means and norms, 1.5 % on the maxima (the coarser step shifts the peaks slightly). Measured: means
and norms within 0.2 %, maxima within 0.7 % (x 0.4 %, y 0.5 %, psi 0.7 %); both sides are
deterministic.
"""

import json
import math
import subprocess

import numpy as np

from conftest import BIN, SCENARIO

DT_S = 0.002
DURATION_S = 600.0
METRIC_START_S = 30.0

M = (215.0, 265.0, 80.0)
LAMBDA, EPS, DELTA0, ALPHA, R0, GAMMA, TAU_F, BETA, PHI = (
    2.0, 5.0, 0.7, 0.99, 0.35, 400.0, 0.5, 0.5, 1.0)


def disturbance(t):
    return 150.0 * math.sin(0.13 * t) if 200.0 <= t <= 400.0 else 0.0


def derivative(state, tau, t):
    """d/dt of (x, y, psi, u, v, r) under the body wrench tau."""
    _, _, psi, u, v, r = state
    c, s = math.cos(psi), math.sin(psi)
    m11, m22, m33 = M
    d = disturbance(t)
    coriolis = (-m22 * v * r, m11 * u * r, (m22 - m11) * u * v)
    damping = ((70 + 100 * abs(u)) * u, (100 + 200 * abs(v)) * v, (50 + 100 * abs(r)) * r)
    return (
        c * u - s * v,
        s * u + c * v,
        r,
        (tau[0] + d - coriolis[0] - damping[0]) / m11,
        (tau[1] + d - coriolis[1] - damping[1]) / m22,
        (tau[2] + d - coriolis[2] - damping[2]) / m33,
    )


def rk4(state, tau, t, dt):
    def moved(base, slope, h):
        return tuple(b + h * k for b, k in zip(base, slope))

    k1 = derivative(state, tau, t)
    k2 = derivative(moved(state, k1, dt / 2), tau, t + dt / 2)
    k3 = derivative(moved(state, k2, dt / 2), tau, t + dt / 2)
    k4 = derivative(moved(state, k3, dt), tau, t + dt)
    return tuple(x + dt / 6 * (a + 2 * b + 2 * c + d)
                 for x, a, b, c, d in zip(state, k1, k2, k3, k4))


def reference(t):
    w = 0.01
    pose = (100 * math.sin(w * t), 100 * math.cos(w * t), -w * t)
    rate = (100 * w * math.cos(w * t), -100 * w * math.sin(w * t), -w)
    return pose, rate


def wrap(angle):
    return (angle + math.pi) % (2 * math.pi) - math.pi


def fly():
    """The paper run; returns the (N, 3) errors from METRIC_START_S on."""
    state = (0.0, 110.0, 0.0, 0.0, 0.0, 0.0)
    k, r_c, u_eq = [0.0] * 3, [0.0] * 3, [0.0] * 3
    steps = round(DURATION_S / DT_S)
    errors = np.empty((steps, 3))
    for n in range(steps):
        t = n * DT_S
        x, y, psi, u, v, r = state
        c, s = math.cos(psi), math.sin(psi)
        (xd, yd, psid), rate = reference(t)
        e = (x - xd, y - yd, wrap(psi - psid))
        e_dot = (c * u - s * v - rate[0], s * u + c * v - rate[1], r - rate[2])
        errors[n] = e
        u_c = [0.0] * 3
        for i in range(3):
            surface = e_dot[i] + LAMBDA * e[i]
            u_c[i] = -(k[i] + BETA) * max(-1.0, min(1.0, surface / PHI))
            delta = k[i] - abs(u_eq[i]) / ALPHA - EPS
            rho = R0 + r_c[i]
            k[i] -= DT_S * rho * math.copysign(1.0, delta) if delta != 0 else 0.0
            if abs(delta) > DELTA0:
                r_c[i] += DT_S * GAMMA * abs(delta)
            u_eq[i] += DT_S / TAU_F * (u_c[i] - u_eq[i])
        # tau = M J(psi)^T u_c: the earth-frame virtual control in the body frame, scaled.
        tau = (M[0] * (c * u_c[0] + s * u_c[1]),
               M[1] * (-s * u_c[0] + c * u_c[1]),
               M[2] * u_c[2])
        state = rk4(state, tau, t, DT_S)
    start = math.ceil(METRIC_START_S / DT_S - 1e-9)
    return errors[start:]


def test_the_binary_s_table_1_figures_match_an_independent_reference(tmp_path):
    out = subprocess.run(
        [str(BIN), "sitl", str(SCENARIO), "--json",
         "--no-figures", "--out", str(tmp_path)],
        check=True, capture_output=True, text=True)
    report = json.loads(out.stdout)
    assert report["dt_s"] == 0.001 and report["duration_s"] == DURATION_S, report["dt_s"]
    errors = fly()
    assert np.isfinite(errors).all()
    scale = math.sqrt(report["dt_s"] / DT_S)
    for axis, column in zip(("x", "y", "psi"), errors.T):
        ours = {"mean": np.abs(column).mean(), "max": np.abs(column).max(),
                "norm": math.sqrt(float(column @ column)) / scale}
        theirs = report["metrics"][axis]
        print(axis, {key: (round(ours[key], 5), round(theirs[key], 5)) for key in ours})
        for key, tolerance in (("mean", 0.01), ("max", 0.015), ("norm", 0.01)):
            assert abs(ours[key] - theirs[key]) <= tolerance * theirs[key], (
                axis, key, ours[key], theirs[key])
