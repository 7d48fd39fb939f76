"""Capacity margin: how far a wrench is from the edge of what the cables can produce.

The wrench set of the four-cable point-mass robot at position q is

    Z(q) = {W(q) T : T_min ≤ T ≤ T_max},

the image of the tension box under the structure matrix W = [u_1 … u_4]: a zonotope with
centre c = W 1 (T_min + T_max)/2 and generators r u_k, r = (T_max − T_min)/2 (Bouchard,
Gosselin & Moore 2010). In 3-D every facet of a zonotope is spanned by two of its
generators, so the facet normals are n_ij = u_i × u_j for the six cable pairs, each giving
the pair of facets ±n̂ at support offsets

    h(±n̂) = ±n̂·c + r Σ_k |n̂·u_k|.

The capacity margin of a force f is

    margin(f) = min over the six pairs of  r Σ_k |n̂·u_k| − |n̂·(f − c)|     (N).

- f inside Z: the margin is positive and is exactly the Euclidean distance from f to the
  boundary of Z (for a convex polytope the distance from an interior point to its
  boundary is the smallest distance to a facet plane). Any ball of that radius about f
  lies in Z, so a perfect controller could absorb an extra force of that size in any
  direction.
- f on the boundary: 0.
- f outside Z: negative, the signed offset of the most violated facet plane. Its
  magnitude is a lower bound of the distance from f to Z (the distance is the maximum
  violation over *all* directions, the facet normals are six of them), so
  −dist(f, Z) ≤ margin < 0: the sign is exact, the size is conservative.

Two parallel cables (u_i × u_j = 0, only on a line through two pulleys) span no facet:
that pair is skipped, the other pairs still bound Z. If every pair is degenerate, Z is
a segment without interior, and the margin is minus the distance from f to the segment.

The numba scalar :func:`capacity_margin_one` is what the step kernel calls;
:func:`capacity_margin` is the batched NumPy form of the same formula, written apart so
that each checks the other.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cable_env.sim import layout as L
from cable_env.sim.geometry import unit_vectors
from cable_env.sim.params import PlantParams

__all__ = ["PAIRS", "capacity_margin", "capacity_margin_one", "facet_normals"]

PAIRS = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))  # cable pairs spanning the facets
PARALLEL_EPS = 1e-9  # ‖u_i × u_j‖ below this: the two cables are parallel, no facet


@njit(cache=True, inline="always")
def _facet_slack(a, b, c, d, r, g):
    """r Σ_k |n̂·u_k| − |n̂·g| for the facet normal n = a × b of cables a, b (3-tuples),
    the other two cables being c and d; +inf when a ∥ b (no facet)."""
    nx = a[1] * b[2] - a[2] * b[1]
    ny = a[2] * b[0] - a[0] * b[2]
    nz = a[0] * b[1] - a[1] * b[0]
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if nn < PARALLEL_EPS:
        return math.inf
    # n·a = n·b = 0: only the other two cables reach along n.
    reach = abs(nx * c[0] + ny * c[1] + nz * c[2]) + abs(nx * d[0] + ny * d[1] + nz * d[2])
    return (r * reach - abs(nx * g[0] + ny * g[1] + nz * g[2])) / nn


@njit(cache=True, inline="always")
def _unit(p, k, x, y, z):
    """u_k = (B_k − q)/‖B_k − q‖ with the pulleys of plant row ``p``, as a 3-tuple."""
    dx = p[L.P_PULLEYS + 3 * k] - x
    dy = p[L.P_PULLEYS + 3 * k + 1] - y
    dz = p[L.P_PULLEYS + 3 * k + 2] - z
    inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    return dx * inv, dy * inv, dz * inv


@njit(cache=True, inline="always")
def capacity_margin_one(p, x, y, z, fx, fy, fz):
    """Capacity margin (N) of force (fx, fy, fz) at (x, y, z) for the plant row ``p``.

    Pulleys and tension bounds come from ``p`` (columns in :mod:`cable_env.sim.layout`).
    Positive inside the wrench set (the exact distance to its boundary), negative outside
    (the most violated facet's offset); see the module docstring. Scalars and tuples
    only, so the step kernel calls it without allocating.
    """
    tmin, tmax = p[L.P_TMIN], p[L.P_TMAX]
    tmid = 0.5 * (tmin + tmax)
    r = 0.5 * (tmax - tmin)
    u1, u2 = _unit(p, 0, x, y, z), _unit(p, 1, x, y, z)
    u3, u4 = _unit(p, 2, x, y, z), _unit(p, 3, x, y, z)
    # g = f − c with c = T_mid Σ u_k, the centre of the zonotope.
    g = (
        fx - tmid * (u1[0] + u2[0] + u3[0] + u4[0]),
        fy - tmid * (u1[1] + u2[1] + u3[1] + u4[1]),
        fz - tmid * (u1[2] + u2[2] + u3[2] + u4[2]),
    )
    margin = min(
        _facet_slack(u1, u2, u3, u4, r, g),
        _facet_slack(u1, u3, u2, u4, r, g),
        _facet_slack(u1, u4, u2, u3, r, g),
        _facet_slack(u2, u3, u1, u4, r, g),
        _facet_slack(u2, u4, u1, u3, r, g),
        _facet_slack(u3, u4, u1, u2, r, g),
    )
    if margin == math.inf:
        # All cables parallel: Z is the segment c + s u_1, |s| ≤ r Σ_k |u_1·u_k|.
        half = 0.0
        for v in (u1, u2, u3, u4):
            half += abs(u1[0] * v[0] + u1[1] * v[1] + u1[2] * v[2])
        s = u1[0] * g[0] + u1[1] * g[1] + u1[2] * g[2]
        s = min(max(s, -r * half), r * half)
        ex, ey, ez = g[0] - s * u1[0], g[1] - s * u1[1], g[2] - s * u1[2]
        margin = -math.sqrt(ex * ex + ey * ey + ez * ez)
    return margin


def _batch3(a: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"capacity_margin: {name} must have shape (3,) or (N, 3), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"capacity_margin: {name} must be finite")
    return a


def facet_normals(position: np.ndarray, params: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """Unit facet normals n̂_ij = u_i × u_j / ‖u_i × u_j‖ of Z(q), in :data:`PAIRS` order.

    Returns (normals (N, 6, 3), valid (N, 6) bool); a pair of parallel cables is invalid
    and its normal is zero.
    """
    u = unit_vectors(_batch3(position, "position"), params)  # (N, 4, 3)
    n = np.stack([np.cross(u[:, i], u[:, j]) for i, j in PAIRS], axis=1)
    norm = np.linalg.norm(n, axis=-1)
    valid = norm >= PARALLEL_EPS
    unit = np.where(valid[..., None], n / np.where(valid, norm, 1.0)[..., None], 0.0)
    return unit, valid


def capacity_margin(position: np.ndarray, force: np.ndarray, params: PlantParams) -> np.ndarray:
    """Capacity margin (N) of forces ``force`` at positions ``position``, batched.

    Args:
        position: payload positions, (N, 3) or (3,), m.
        force: cable forces W T the payload needs, (N, 3) or (3,), N (broadcast to N).
        params: the plant whose pulleys and tension bounds define the wrench set.

    Returns:
        (N,) margins: the distance to the boundary of Z(q) inside it, the most violated
        facet's (negative) offset outside it.
    """
    q = _batch3(position, "position")
    f = _batch3(force, "force")
    n = max(len(q), len(f))
    if len(q) not in (1, n) or len(f) not in (1, n):
        raise ValueError(
            f"capacity_margin: position and force batches differ ({len(q)} and {len(f)})"
        )
    q = np.broadcast_to(q, (n, 3))
    f = np.broadcast_to(f, (n, 3))
    u = unit_vectors(q, params)  # (N, 4, 3)
    r = 0.5 * (params.tension_max - params.tension_min)
    centre = 0.5 * (params.tension_min + params.tension_max) * u.sum(axis=1)
    normals, valid = facet_normals(q, params)  # (N, 6, 3)
    reach = r * np.abs(np.einsum("npj,nkj->npk", normals, u)).sum(axis=-1)  # (N, 6)
    offset = np.abs(np.einsum("npj,nj->np", normals, f - centre))
    slack = np.where(valid, reach - offset, np.inf)
    margin = slack.min(axis=1)
    flat = ~valid.any(axis=1)
    if flat.any():  # every cable parallel: distance to the segment, negated
        u0 = u[flat, 0]
        g = (f - centre)[flat]
        half = r * np.abs(np.einsum("nj,nkj->nk", u0, u[flat])).sum(axis=-1)
        s = np.clip(np.einsum("nj,nj->n", u0, g), -half, half)
        margin[flat] = -np.linalg.norm(g - s[:, None] * u0, axis=-1)
    return margin
