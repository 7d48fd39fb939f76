"""Equation of motion and fixed-step integration of the payload (``docs/design.md`` §1).

    m q̈ = W(q) T + F_w − m g e_z + F_ext − c q̇,   F_w = ½ ρ C_d A ‖v_rel‖ v_rel,
    v_rel = V_w − q̇,

with the winch tensions following their command through a first-order lag,
Ṫ = (T_cmd − T)/τ_a. Over one control step the command is held, so the lag is solved in
closed form, T(s) = T_cmd + (T_0 − T_cmd) e^(−s/τ_a), and RK4 (h = 1 ms) integrates the
mechanics with the exact tension at every stage time; the applied tension therefore stays
inside [T_min, T_max] whenever the command and the initial tension do.

Robots are integrated in blocks of ``layout.LANES`` in structure-of-arrays form
(:func:`integrate_lanes`), which lets the compiler vectorise the RK4 across robots; a lone
robot runs the same operations in the loop's scalar remainder, so one robot and a batch
give bit-identical numbers. The functions without underscore at the bottom are the
NumPy-facing batched wrappers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

from cable_env.sim import layout as L
from cable_env.sim.params import PlantParams, plant_row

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
def accel(x, y, z, vx, vy, vz, t0, t1, t2, t3, wx, wy, wz, c):
    """q̈ of one payload, m/s², from scalars; ``c`` is the plant tuple of :func:`plant_tuple`."""
    fx, fy, fz = wind_force_one(vx, vy, vz, wx, wy, wz, c[12])
    fx += c[16] - c[15] * vx
    fy += c[17] - c[15] * vy
    fz += c[18] - c[15] * vz
    dx, dy, dz = c[0] - x, c[1] - y, c[2] - z
    s = t0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    fx, fy, fz = fx + s * dx, fy + s * dy, fz + s * dz
    dx, dy, dz = c[3] - x, c[4] - y, c[5] - z
    s = t1 / math.sqrt(dx * dx + dy * dy + dz * dz)
    fx, fy, fz = fx + s * dx, fy + s * dy, fz + s * dz
    dx, dy, dz = c[6] - x, c[7] - y, c[8] - z
    s = t2 / math.sqrt(dx * dx + dy * dy + dz * dz)
    fx, fy, fz = fx + s * dx, fy + s * dy, fz + s * dz
    dx, dy, dz = c[9] - x, c[10] - y, c[11] - z
    s = t3 / math.sqrt(dx * dx + dy * dy + dz * dz)
    fx, fy, fz = fx + s * dx, fy + s * dy, fz + s * dz
    return fx * c[13], fy * c[13], fz * c[13] - c[14]


@njit(cache=True, inline="always")
def plant_tuple(p):
    """(B_1 … B_4, ½ρC_dA, 1/m, g, damping, F_ext) of plant row ``p``."""
    b = L.P_PULLEYS
    return (
        p[b],
        p[b + 1],
        p[b + 2],
        p[b + 3],
        p[b + 4],
        p[b + 5],
        p[b + 6],
        p[b + 7],
        p[b + 8],
        p[b + 9],
        p[b + 10],
        p[b + 11],
        p[L.P_DRAG],
        1.0 / p[L.P_MASS],
        p[L.P_GRAVITY],
        p[L.P_DAMPING],
        p[L.P_FEXT],
        p[L.P_FEXT + 1],
        p[L.P_FEXT + 2],
    )


# ------------------------------------------------------------------ lane integrator
# A lane block is a flat array: row r, lane b at r * LANES + b (see layout.A_*). Indexing
# with unsigned integers spares numba's negative-index check, which would otherwise keep
# LLVM from vectorising the loop over lanes.
@njit(cache=True, inline="always", error_model="numpy")
def _ld(a, row, lane):
    return a[uint64(row * L.LANES) + lane]


@njit(cache=True, inline="always", error_model="numpy")
def _lane_plant(a, b):
    r = L.A_PULLEYS
    return (
        _ld(a, r, b),
        _ld(a, r + 1, b),
        _ld(a, r + 2, b),
        _ld(a, r + 3, b),
        _ld(a, r + 4, b),
        _ld(a, r + 5, b),
        _ld(a, r + 6, b),
        _ld(a, r + 7, b),
        _ld(a, r + 8, b),
        _ld(a, r + 9, b),
        _ld(a, r + 10, b),
        _ld(a, r + 11, b),
        _ld(a, L.A_DRAG, b),
        _ld(a, L.A_INV_MASS, b),
        _ld(a, L.A_GRAVITY, b),
        _ld(a, L.A_DAMPING, b),
        _ld(a, L.A_FEXT, b),
        _ld(a, L.A_FEXT + 1, b),
        _ld(a, L.A_FEXT + 2, b),
    )


@njit(cache=True, error_model="numpy")
def _rk4_substep(a, x0, out, h, wrow, lanes):
    """One RK4 step of ``h`` for the first ``lanes`` lanes from state block ``x0`` into ``out``.

    ``a`` is the input block (command, plant, wind). The state comes in and goes out
    through separate arrays, so the loop over lanes carries no memory dependence and
    vectorises; every lane runs the same IEEE operations as a lone robot would.
    """
    hh = 0.5 * h
    h6 = h / 6.0
    w1 = wrow + 3
    w2 = wrow + 6
    for lane in range(lanes):
        b = uint64(lane)
        c = _lane_plant(a, b)
        x, y, z = _ld(x0, L.A_Q, b), _ld(x0, L.A_Q + 1, b), _ld(x0, L.A_Q + 2, b)
        vx, vy, vz = _ld(x0, L.A_QD, b), _ld(x0, L.A_QD + 1, b), _ld(x0, L.A_QD + 2, b)
        t0, t1 = _ld(x0, L.A_T, b), _ld(x0, L.A_T + 1, b)
        t2, t3 = _ld(x0, L.A_T + 2, b), _ld(x0, L.A_T + 3, b)
        c0, c1 = _ld(a, L.A_CMD, b), _ld(a, L.A_CMD + 1, b)
        c2, c3 = _ld(a, L.A_CMD + 2, b), _ld(a, L.A_CMD + 3, b)
        # Exact winch lag at t + h/2 (m) and t + h (e).
        lh, lf = _ld(a, L.A_LAG_HALF, b), _ld(a, L.A_LAG_FULL, b)
        m0, m1, m2, m3 = (
            c0 + (t0 - c0) * lh,
            c1 + (t1 - c1) * lh,
            c2 + (t2 - c2) * lh,
            c3 + (t3 - c3) * lh,
        )
        e0, e1, e2, e3 = (
            c0 + (t0 - c0) * lf,
            c1 + (t1 - c1) * lf,
            c2 + (t2 - c2) * lf,
            c3 + (t3 - c3) * lf,
        )
        k1x, k1y, k1z = accel(
            x,
            y,
            z,
            vx,
            vy,
            vz,
            t0,
            t1,
            t2,
            t3,
            _ld(a, wrow, b),
            _ld(a, wrow + 1, b),
            _ld(a, wrow + 2, b),
            c,
        )
        s2x, s2y, s2z = vx + hh * k1x, vy + hh * k1y, vz + hh * k1z
        k2x, k2y, k2z = accel(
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
            _ld(a, w1, b),
            _ld(a, w1 + 1, b),
            _ld(a, w1 + 2, b),
            c,
        )
        s3x, s3y, s3z = vx + hh * k2x, vy + hh * k2y, vz + hh * k2z
        k3x, k3y, k3z = accel(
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
            _ld(a, w1, b),
            _ld(a, w1 + 1, b),
            _ld(a, w1 + 2, b),
            c,
        )
        s4x, s4y, s4z = vx + h * k3x, vy + h * k3y, vz + h * k3z
        k4x, k4y, k4z = accel(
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
            _ld(a, w2, b),
            _ld(a, w2 + 1, b),
            _ld(a, w2 + 2, b),
            c,
        )
        out[uint64(L.A_Q * L.LANES) + b] = x + h6 * (vx + 2.0 * s2x + 2.0 * s3x + s4x)
        out[uint64((L.A_Q + 1) * L.LANES) + b] = y + h6 * (vy + 2.0 * s2y + 2.0 * s3y + s4y)
        out[uint64((L.A_Q + 2) * L.LANES) + b] = z + h6 * (vz + 2.0 * s2z + 2.0 * s3z + s4z)
        out[uint64(L.A_QD * L.LANES) + b] = vx + h6 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        out[uint64((L.A_QD + 1) * L.LANES) + b] = vy + h6 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        out[uint64((L.A_QD + 2) * L.LANES) + b] = vz + h6 * (k1z + 2.0 * k2z + 2.0 * k3z + k4z)
        out[uint64(L.A_T * L.LANES) + b] = e0
        out[uint64((L.A_T + 1) * L.LANES) + b] = e1
        out[uint64((L.A_T + 2) * L.LANES) + b] = e2
        out[uint64((L.A_T + 3) * L.LANES) + b] = e3


@njit(cache=True)
def integrate_lanes(a, x0, x1, h, nsub, lanes):
    """Advance the first ``lanes`` lanes over ``nsub`` RK4 steps; the result is in ``x0``.

    ``a`` is the input block (command, plant, the 2 nsub + 1 wind samples at t0 + i h/2);
    ``x0`` holds the state and ``x1`` is the second state block the steps alternate with.
    """
    for j in range(nsub):
        if j % 2 == 0:
            _rk4_substep(a, x0, x1, h, L.A_WIND + 6 * j, lanes)
        else:
            _rk4_substep(a, x1, x0, h, L.A_WIND + 6 * j, lanes)
    if nsub % 2 == 1:
        for r in range(L.A_STATE):
            for lane in range(lanes):
                x0[r * L.LANES + lane] = x1[r * L.LANES + lane]


@njit(cache=True, inline="always")
def load_lane(a, x0, lane, s, cmd, p):
    """Put robot state row ``s`` into state block ``x0``, its command and plant into ``a``."""
    w = L.LANES
    lag_full = p[L.P_LAG_FULL]
    for j in range(3):
        x0[(L.A_Q + j) * w + lane] = s[L.S_Q + j]
        x0[(L.A_QD + j) * w + lane] = s[L.S_QD + j]
        a[(L.A_FEXT + j) * w + lane] = p[L.P_FEXT + j]
    for k in range(4):
        a[(L.A_CMD + k) * w + lane] = cmd[k]
        # Without a lag the command applies from the first stage on.
        x0[(L.A_T + k) * w + lane] = cmd[k] if lag_full == 0.0 else s[L.S_T + k]
    for k in range(12):
        a[(L.A_PULLEYS + k) * w + lane] = p[L.P_PULLEYS + k]
    a[L.A_DRAG * w + lane] = p[L.P_DRAG]
    a[L.A_INV_MASS * w + lane] = 1.0 / p[L.P_MASS]
    a[L.A_GRAVITY * w + lane] = p[L.P_GRAVITY]
    a[L.A_DAMPING * w + lane] = p[L.P_DAMPING]
    a[L.A_LAG_HALF * w + lane] = p[L.P_LAG_HALF]
    a[L.A_LAG_FULL * w + lane] = lag_full


@njit(cache=True, inline="always")
def store_lane(x0, lane, s):
    """Copy the integrated state of ``lane`` in block ``x0`` back into state row ``s``."""
    w = L.LANES
    for j in range(3):
        s[L.S_Q + j] = x0[(L.A_Q + j) * w + lane]
        s[L.S_QD + j] = x0[(L.A_QD + j) * w + lane]
    for k in range(4):
        s[L.S_T + k] = x0[(L.A_T + k) * w + lane]


@njit(cache=True, inline="always")
def split_block(block, nsub):
    """(input block, state block, second state block) views of one lane scratch array."""
    size = (L.A_WIND + 3 * (2 * nsub + 1)) * L.LANES
    state = L.A_STATE * L.LANES
    return block[:size], block[size : size + state], block[size + state : size + 2 * state]


def lane_block_size(substeps: int) -> int:
    """Floats of scratch one lane block needs: the input block and two state blocks."""
    return (L.A_WIND + 3 * (2 * substeps + 1) + 2 * L.A_STATE) * L.LANES


@njit(cache=True)
def _accelerations(q, qd, tensions, wind, p, out):
    c = plant_tuple(p)
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = accel(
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
            c,
        )


@njit(cache=True)
def _integrate(state, cmd, p, wind, h, nsub, block):
    """Batch driver of the lane integrator for :func:`integrate_control_step`."""
    n = state.shape[0]
    a, x0, x1 = split_block(block, nsub)
    nw = 3 * (2 * nsub + 1)
    for first in range(0, n, L.LANES):
        lanes = min(L.LANES, n - first)
        for lane in range(lanes):
            i = first + lane
            load_lane(a, x0, lane, state[i], cmd[i], p)
            for r in range(nw):
                a[(L.A_WIND + r) * L.LANES + lane] = wind[i, r]
        integrate_lanes(a, x0, x1, h, nsub, lanes)
        for lane in range(lanes):
            store_lane(x0, lane, state[first + lane])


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
    block = np.empty(lane_block_size(params.substeps))
    _integrate(state, cmd, plant_row(params), wind.reshape(n, -1), params.h, params.substeps, block)
    return (
        state[:, L.S_Q : L.S_Q + 3].copy(),
        state[:, L.S_QD : L.S_QD + 3].copy(),
        state[:, L.S_T : L.S_T + 4].copy(),
    )
