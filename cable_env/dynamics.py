"""Equation of motion and fixed-step integration of the payload (``DESIGN.md`` §1).

    m q̈ = W(q) T + F_w − m g e_z + F_ext − c q̇,   F_w = ½ ρ C_d A ‖v_rel‖ v_rel,
    v_rel = V_w − q̇,

with the winch tensions following their command through a first-order lag,
Ṫ = (T_cmd − T)/τ_a. Over one control step the command is held, so the lag is solved in
closed form, T(s) = T_cmd + (T_0 − T_cmd) e^(−s/τ_a), and RK4 (h = 1 ms) integrates the
mechanics with the exact tension at every stage time; the applied tension therefore stays
inside [T_min, T_max] whenever the command and the initial tension do.

The ``*_one`` functions are the compiled per-robot primitives the environment kernel is
built from; the functions without suffix are their batched NumPy-facing wrappers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cable_env import layout as L
from cable_env.params import PlantParams, plant_row

__all__ = [
    "accelerations",
    "integrate_control_step",
    "wind_force",
]


@njit(cache=True, inline="always")
def wind_force_one(vx, vy, vz, wx, wy, wz, drag_gain):
    """F_w = drag_gain ‖v_rel‖ v_rel with v_rel = V_w − q̇ (N)."""
    rx = wx - vx
    ry = wy - vy
    rz = wz - vz
    s = drag_gain * math.sqrt(rx * rx + ry * ry + rz * rz)
    return s * rx, s * ry, s * rz


@njit(cache=True, inline="always")
def accel_one(x, y, z, vx, vy, vz, t0, t1, t2, t3, wx, wy, wz, p):
    """q̈ of one payload, m/s²; ``p`` is a plant row, ``t0..t3`` the applied tensions."""
    fx, fy, fz = wind_force_one(vx, vy, vz, wx, wy, wz, p[L.P_DRAG])
    c = p[L.P_DAMPING]
    fx += p[L.P_FEXT] - c * vx
    fy += p[L.P_FEXT + 1] - c * vy
    fz += p[L.P_FEXT + 2] - c * vz
    for k in range(4):
        tk = t0 if k == 0 else (t1 if k == 1 else (t2 if k == 2 else t3))
        dx = p[L.P_PULLEYS + 3 * k] - x
        dy = p[L.P_PULLEYS + 3 * k + 1] - y
        dz = p[L.P_PULLEYS + 3 * k + 2] - z
        s = tk / math.sqrt(dx * dx + dy * dy + dz * dz)
        fx += s * dx
        fy += s * dy
        fz += s * dz
    inv_m = 1.0 / p[L.P_MASS]
    return fx * inv_m, fy * inv_m, fz * inv_m - p[L.P_GRAVITY]


@njit(cache=True)
def rk4_one(s, cmd, p, wind, h, nsub):
    """Advance one robot's state row ``s`` by ``nsub`` RK4 steps of ``h`` seconds.

    ``cmd`` (4,) is the held tension command; ``wind`` (2 nsub + 1, ≥3) holds the wind
    velocity at t0, t0 + h/2, t0 + h, …, t0 + nsub h. Updates q, q̇ and T in ``s``.
    """
    x, y, z = s[L.S_Q], s[L.S_Q + 1], s[L.S_Q + 2]
    vx, vy, vz = s[L.S_QD], s[L.S_QD + 1], s[L.S_QD + 2]
    a_half = p[L.P_LAG_HALF]
    a_full = p[L.P_LAG_FULL]
    c0, c1, c2, c3 = cmd[0], cmd[1], cmd[2], cmd[3]
    t0, t1, t2, t3 = s[L.S_T], s[L.S_T + 1], s[L.S_T + 2], s[L.S_T + 3]
    if a_full == 0.0:  # no lag: the command applies from the first stage on
        t0, t1, t2, t3 = c0, c1, c2, c3
    hh = 0.5 * h
    h6 = h / 6.0
    for j in range(nsub):
        # Exact winch lag at the stage times t_j + h/2 and t_j + h.
        m0 = c0 + (t0 - c0) * a_half
        m1 = c1 + (t1 - c1) * a_half
        m2 = c2 + (t2 - c2) * a_half
        m3 = c3 + (t3 - c3) * a_half
        e0 = c0 + (t0 - c0) * a_full
        e1 = c1 + (t1 - c1) * a_full
        e2 = c2 + (t2 - c2) * a_full
        e3 = c3 + (t3 - c3) * a_full
        w0 = 2 * j
        w1 = w0 + 1
        w2 = w0 + 2
        # Stage k: velocity (skx, sky, skz) and acceleration (kkx, kky, kkz).
        k1x, k1y, k1z = accel_one(
            x, y, z, vx, vy, vz, t0, t1, t2, t3, wind[w0, 0], wind[w0, 1], wind[w0, 2], p
        )
        s2x, s2y, s2z = vx + hh * k1x, vy + hh * k1y, vz + hh * k1z
        k2x, k2y, k2z = accel_one(
            x + hh * vx,
            y + hh * vy,
            z + hh * vz,
            s2x,
            s2y,
            s2z,
            m0,
            m1,
            m2,
            m3,
            wind[w1, 0],
            wind[w1, 1],
            wind[w1, 2],
            p,
        )
        s3x, s3y, s3z = vx + hh * k2x, vy + hh * k2y, vz + hh * k2z
        k3x, k3y, k3z = accel_one(
            x + hh * s2x,
            y + hh * s2y,
            z + hh * s2z,
            s3x,
            s3y,
            s3z,
            m0,
            m1,
            m2,
            m3,
            wind[w1, 0],
            wind[w1, 1],
            wind[w1, 2],
            p,
        )
        s4x, s4y, s4z = vx + h * k3x, vy + h * k3y, vz + h * k3z
        k4x, k4y, k4z = accel_one(
            x + h * s3x,
            y + h * s3y,
            z + h * s3z,
            s4x,
            s4y,
            s4z,
            e0,
            e1,
            e2,
            e3,
            wind[w2, 0],
            wind[w2, 1],
            wind[w2, 2],
            p,
        )
        x += h6 * (vx + 2.0 * s2x + 2.0 * s3x + s4x)
        y += h6 * (vy + 2.0 * s2y + 2.0 * s3y + s4y)
        z += h6 * (vz + 2.0 * s2z + 2.0 * s3z + s4z)
        vx += h6 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        vy += h6 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        vz += h6 * (k1z + 2.0 * k2z + 2.0 * k3z + k4z)
        t0, t1, t2, t3 = e0, e1, e2, e3
    s[L.S_Q], s[L.S_Q + 1], s[L.S_Q + 2] = x, y, z
    s[L.S_QD], s[L.S_QD + 1], s[L.S_QD + 2] = vx, vy, vz
    s[L.S_T], s[L.S_T + 1], s[L.S_T + 2], s[L.S_T + 3] = t0, t1, t2, t3


@njit(cache=True)
def _accelerations(q, qd, tensions, wind, p, out):
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = accel_one(
            q[i, 0],
            q[i, 1],
            q[i, 2],
            qd[i, 0],
            qd[i, 1],
            qd[i, 2],
            tensions[i, 0],
            tensions[i, 1],
            tensions[i, 2],
            tensions[i, 3],
            wind[i, 0],
            wind[i, 1],
            wind[i, 2],
            p,
        )


@njit(cache=True)
def _integrate(state, cmd, p, wind, h, nsub):
    for i in range(state.shape[0]):
        rk4_one(state[i], cmd[i], p, wind[i], h, nsub)


def _rows(x: np.ndarray, width: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != width:
        raise ValueError(f"{name} must have shape ({width},) or (N, {width}), got {x.shape}")
    return np.ascontiguousarray(x)


def accelerations(
    q: np.ndarray,
    qd: np.ndarray,
    tensions: np.ndarray,
    wind_velocity: np.ndarray,
    params: PlantParams,
) -> np.ndarray:
    """q̈ for a batch of payloads, shape (N, 3), m/s².

    Args:
        q: positions (N, 3), m.
        qd: velocities (N, 3), m/s.
        tensions: applied cable tensions (N, 4), N.
        wind_velocity: wind velocity at the payload (N, 3), m/s.
        params: the plant.
    """
    q, qd = _rows(q, 3, "q"), _rows(qd, 3, "qd")
    tensions, wind = _rows(tensions, 4, "tensions"), _rows(wind_velocity, 3, "wind_velocity")
    n = max(len(q), len(qd), len(tensions), len(wind))
    q, qd, tensions, wind = (
        np.ascontiguousarray(np.broadcast_to(a, (n, a.shape[1]))) for a in (q, qd, tensions, wind)
    )
    out = np.empty((n, 3))
    _accelerations(q, qd, tensions, wind, plant_row(params), out)
    return out


def wind_force(qd: np.ndarray, wind_velocity: np.ndarray, params: PlantParams) -> np.ndarray:
    """Aerodynamic force on the payload, ½ ρ C_d A ‖V_w − q̇‖ (V_w − q̇), shape (N, 3), N."""
    v_rel = _rows(wind_velocity, 3, "wind_velocity") - _rows(qd, 3, "qd")
    return params.drag_gain * np.linalg.norm(v_rel, axis=1, keepdims=True) * v_rel


def integrate_control_step(
    q: np.ndarray,
    qd: np.ndarray,
    tensions: np.ndarray,
    tension_cmd: np.ndarray,
    wind_samples: np.ndarray,
    params: PlantParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance a batch over one control step ``params.dt`` with the command held.

    Args:
        q, qd: positions and velocities (N, 3).
        tensions: applied tensions at the start of the step (N, 4), N.
        tension_cmd: the held command (N, 4), N; not clipped here.
        wind_samples: wind velocity (N, 2 S + 1, 3) at t0 + i h/2, i = 0 … 2 S, where
            S = ``params.substeps``.
        params: the plant.

    Returns:
        (q, qd, tensions) at the end of the step.
    """
    q, qd = _rows(q, 3, "q"), _rows(qd, 3, "qd")
    n = len(q)
    tensions = np.broadcast_to(_rows(tensions, 4, "tensions"), (n, 4))
    cmd = np.ascontiguousarray(np.broadcast_to(_rows(tension_cmd, 4, "tension_cmd"), (n, 4)))
    wind = np.asarray(wind_samples, dtype=float)
    if wind.ndim == 2:
        wind = wind[None]
    expected = (2 * params.substeps + 1, 3)
    if wind.shape[1:] != expected:
        raise ValueError(f"wind_samples must have shape (N, {expected[0]}, 3), got {wind.shape}")
    wind = np.ascontiguousarray(np.broadcast_to(wind, (n, *expected)))
    state = np.zeros((n, L.S_SIZE))
    state[:, L.S_Q : L.S_Q + 3] = q
    state[:, L.S_QD : L.S_QD + 3] = qd
    state[:, L.S_T : L.S_T + 4] = tensions
    _integrate(state, cmd, plant_row(params), wind, params.h, params.substeps)
    return (
        state[:, L.S_Q : L.S_Q + 3].copy(),
        state[:, L.S_QD : L.S_QD + 3].copy(),
        state[:, L.S_T : L.S_T + 4].copy(),
    )
