"""Tension distribution for four cables and three translational DOF (``docs/design.md`` §4).

Given a desired force f at position q, find T with W T = f and T_min ≤ T ≤ T_max.
Every solution is T = T_p + λ h with T_p = W⁺ f and h the unit null vector of W. Each
bound gives an interval for λ; the problem is feasible iff their intersection is
non-empty, and then λ is Pott's closed-form choice (the solution nearest to
T_mid = (T_min + T_max)/2, λ* = hᵀ(T_mid 1 − T_p)) clipped into the interval.

When no bounded T reproduces f (the force is outside the wrench-feasible set, or the
payload sits in the pulley plane), the allocator returns the bounded tensions that
minimise ‖W T − f‖: the box-constrained least-squares optimum, found exactly by
enumerating which cables sit at a bound (3⁴ = 81 cases, each a ≤3-variable least-squares
solve), and flags the result infeasible with its wrench error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from cable_env.sim import layout as L
from cable_env.sim.params import PlantParams, plant_row

__all__ = ["Allocation", "distribute_tensions", "static_tensions"]

WORK_SIZE = L.ALLOC_WORK  # scratch floats per robot
_EPS = 1e-12
_TOL = 1e-9  # N, slack on the bounds when testing candidate solutions


@njit(cache=True, inline="always")
def _det3(a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """Determinant of the 3 × 3 matrix with columns a, b, c."""
    return a0 * (b1 * c2 - b2 * c1) - b0 * (a1 * c2 - a2 * c1) + c0 * (a1 * b2 - a2 * b1)


@njit(cache=True)
def _residual(u, t, fx, fy, fz):
    rx, ry, rz = -fx, -fy, -fz
    for k in range(4):
        rx += u[3 * k] * t[k]
        ry += u[3 * k + 1] * t[k]
        rz += u[3 * k + 2] * t[k]
    return math.sqrt(rx * rx + ry * ry + rz * rz)


@njit(cache=True)
def _bounded_least_squares(u, fx, fy, fz, tmin, tmax, out, work):
    """min ‖W T − f‖ over the box, by enumerating the active bounds; returns the error."""
    cand = work[0:4]
    g = work[4:13]  # normal matrix, row-major 3 × 3
    b = work[13:16]
    x = work[16:19]
    free = np.zeros(4, dtype=np.int64)
    best = np.inf
    for code in range(81):
        c = code
        nf = 0
        for k in range(4):
            d = c % 3
            c //= 3
            if d == 0:
                free[nf] = k
                nf += 1
            else:
                cand[k] = tmin if d == 1 else tmax
        if nf == 4:
            continue  # all free: zero residual is only possible in the feasible case
        # Right-hand side r = f − Σ_fixed T_k u_k, then the normal equations on the free set.
        rx, ry, rz = fx, fy, fz
        for k in range(4):
            is_free = False
            for m in range(nf):
                if free[m] == k:
                    is_free = True
            if not is_free:
                rx -= u[3 * k] * cand[k]
                ry -= u[3 * k + 1] * cand[k]
                rz -= u[3 * k + 2] * cand[k]
        for i in range(nf):
            ki = free[i]
            b[i] = u[3 * ki] * rx + u[3 * ki + 1] * ry + u[3 * ki + 2] * rz
            for j in range(nf):
                kj = free[j]
                g[3 * i + j] = (
                    u[3 * ki] * u[3 * kj]
                    + u[3 * ki + 1] * u[3 * kj + 1]
                    + u[3 * ki + 2] * u[3 * kj + 2]
                )
        ok = True
        if nf == 1:
            if g[0] < _EPS:
                ok = False
            else:
                x[0] = b[0] / g[0]
        elif nf == 2:
            det = g[0] * g[4] - g[1] * g[3]
            if abs(det) < _EPS:
                ok = False
            else:
                x[0] = (g[4] * b[0] - g[1] * b[1]) / det
                x[1] = (g[0] * b[1] - g[3] * b[0]) / det
        elif nf == 3:
            det = _det3(g[0], g[3], g[6], g[1], g[4], g[7], g[2], g[5], g[8])
            if abs(det) < _EPS:
                ok = False
            else:
                x[0] = _det3(b[0], b[1], b[2], g[1], g[4], g[7], g[2], g[5], g[8]) / det
                x[1] = _det3(g[0], g[3], g[6], b[0], b[1], b[2], g[2], g[5], g[8]) / det
                x[2] = _det3(g[0], g[3], g[6], g[1], g[4], g[7], b[0], b[1], b[2]) / det
        if not ok:
            continue
        for m in range(nf):
            if x[m] < tmin - _TOL or x[m] > tmax + _TOL:
                ok = False
            cand[free[m]] = min(max(x[m], tmin), tmax)
        if not ok:
            continue
        err = _residual(u, cand, fx, fy, fz)
        if err < best - 1e-12:
            best = err
            for k in range(4):
                out[k] = cand[k]
    return best


@njit(cache=True)
def allocate_one(p, x, y, z, fx, fy, fz, tmin, tmax, out, work):
    """Tensions for force (fx, fy, fz) at (x, y, z) with the pulleys of plant row ``p``.

    Writes T into ``out`` (4,) and returns (feasible, ‖W T − f‖). ``work`` is scratch of
    at least ``WORK_SIZE`` floats.
    """
    u = work[20:32]  # columns of W
    for k in range(4):
        dx = p[L.P_PULLEYS + 3 * k] - x
        dy = p[L.P_PULLEYS + 3 * k + 1] - y
        dz = p[L.P_PULLEYS + 3 * k + 2] - z
        inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
        u[3 * k], u[3 * k + 1], u[3 * k + 2] = dx * inv, dy * inv, dz * inv
    # T_p = Wᵀ (W Wᵀ)⁻¹ f, the minimum-norm solution.
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    for k in range(4):
        ux, uy, uz = u[3 * k], u[3 * k + 1], u[3 * k + 2]
        a00 += ux * ux
        a01 += ux * uy
        a02 += ux * uz
        a11 += uy * uy
        a12 += uy * uz
        a22 += uz * uz
    det = _det3(a00, a01, a02, a01, a11, a12, a02, a12, a22)
    # Null vector by the generalised cross product: h_k = (−1)^k det(W without column k).
    h = work[32:36]
    h[0] = _det3(u[3], u[4], u[5], u[6], u[7], u[8], u[9], u[10], u[11])
    h[1] = -_det3(u[0], u[1], u[2], u[6], u[7], u[8], u[9], u[10], u[11])
    h[2] = _det3(u[0], u[1], u[2], u[3], u[4], u[5], u[9], u[10], u[11])
    h[3] = -_det3(u[0], u[1], u[2], u[3], u[4], u[5], u[6], u[7], u[8])
    hn = math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2] + h[3] * h[3])
    if abs(det) > _EPS and hn > _EPS:
        yx = _det3(fx, fy, fz, a01, a11, a12, a02, a12, a22) / det
        yy = _det3(a00, a01, a02, fx, fy, fz, a02, a12, a22) / det
        yz = _det3(a00, a01, a02, a01, a11, a12, fx, fy, fz) / det
        tp = work[36:40]
        lo = -np.inf
        hi = np.inf
        feasible = True
        for k in range(4):
            h[k] /= hn
            tp[k] = u[3 * k] * yx + u[3 * k + 1] * yy + u[3 * k + 2] * yz
            if h[k] > _EPS:
                lo = max(lo, (tmin - tp[k]) / h[k])
                hi = min(hi, (tmax - tp[k]) / h[k])
            elif h[k] < -_EPS:
                lo = max(lo, (tmax - tp[k]) / h[k])
                hi = min(hi, (tmin - tp[k]) / h[k])
            elif tp[k] < tmin - _TOL or tp[k] > tmax + _TOL:
                feasible = False
        if feasible and lo <= hi:
            tmid = 0.5 * (tmin + tmax)
            lam = 0.0
            for k in range(4):
                lam += h[k] * (tmid - tp[k])
            lam = min(max(lam, lo), hi)
            for k in range(4):
                out[k] = min(max(tp[k] + lam * h[k], tmin), tmax)
            return True, _residual(u, out, fx, fy, fz)
    return False, _bounded_least_squares(u, fx, fy, fz, tmin, tmax, out, work)


@njit(cache=True)
def _distribute_serial(q, f, p, tmin, tmax, out, feasible, error):
    work = np.empty(WORK_SIZE)
    for i in range(q.shape[0]):
        feasible[i], error[i] = allocate_one(
            p, q[i, 0], q[i, 1], q[i, 2], f[i, 0], f[i, 1], f[i, 2], tmin, tmax, out[i], work
        )


@njit(cache=True, parallel=True)
def _distribute_parallel(q, f, p, tmin, tmax, out, feasible, error):
    work = np.empty((q.shape[0], WORK_SIZE))
    for i in prange(q.shape[0]):
        feasible[i], error[i] = allocate_one(
            p, q[i, 0], q[i, 1], q[i, 2], f[i, 0], f[i, 1], f[i, 2], tmin, tmax, out[i], work[i]
        )


PARALLEL_MIN_BATCH = 256  # below this, thread start-up costs more than it saves


@dataclass(frozen=True)
class Allocation:
    """Result of :func:`distribute_tensions` for N robots."""

    tensions: np.ndarray  # (N, 4), N, always within the bounds
    feasible: np.ndarray  # (N,) bool: W T = f was achievable within the bounds
    wrench_error: np.ndarray  # (N,) ‖W T − f‖, N (≈0 when feasible)


def distribute_tensions(
    q: np.ndarray,
    force: np.ndarray,
    params: PlantParams,
    tension_min: float | None = None,
    tension_max: float | None = None,
) -> Allocation:
    """Allocate desired forces to the four cables, batched over robots.

    Args:
        q: payload positions (N, 3) or (3,), m.
        force: desired cable force on the payload W T, (N, 3) or (3,), N.
        params: plant whose pulleys and (default) tension bounds are used.
        tension_min, tension_max: bounds overriding ``params``, N.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    force = np.atleast_2d(np.asarray(force, dtype=float))
    if q.shape[-1] != 3 or force.shape[-1] != 3:
        raise ValueError(f"q and force must have 3 columns, got {q.shape} and {force.shape}")
    n = max(len(q), len(force))
    # C and writable, whatever the caller's layout: one compiled kernel for every caller
    q = np.require(np.broadcast_to(q, (n, 3)), requirements=("C", "W"))
    force = np.require(np.broadcast_to(force, (n, 3)), requirements=("C", "W"))
    if not (np.isfinite(q).all() and np.isfinite(force).all()):
        raise ValueError("distribute_tensions: q and force must be finite")
    tmin = params.tension_min if tension_min is None else float(tension_min)
    tmax = params.tension_max if tension_max is None else float(tension_max)
    if not 0 < tmin < tmax:
        raise ValueError(f"tension bounds must satisfy 0 < min < max, got {tmin}, {tmax}")
    out = np.empty((n, 4))
    feasible = np.empty(n, dtype=np.bool_)
    error = np.empty(n)
    kernel = _distribute_parallel if n >= PARALLEL_MIN_BATCH else _distribute_serial
    kernel(q, force, plant_row(params), tmin, tmax, out, feasible, error)
    return Allocation(out, feasible, error)


def static_tensions(q: np.ndarray, params: PlantParams) -> Allocation:
    """Tensions that hold the payload still at ``q`` without wind: W T = m g e_z."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    weight = np.zeros((len(q), 3))
    weight[:, 2] = params.weight
    return distribute_tensions(q, weight, params)
