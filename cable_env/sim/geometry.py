"""Cable geometry of the four-cable point-mass robot, batched over robots.

Conventions (``docs/design.md`` §1, paper eq. 5): ``q`` is the payload position, shape (N, 3);
``pulleys`` are the cable exit points B_k, shape (4, 3). The unit vector of cable k points
from the payload to its pulley, u_k = (B_k − q)/‖B_k − q‖, and L_k = ‖B_k − q‖.
The structure matrix W = [u_1 u_2 u_3 u_4] (3 × 4) maps tensions to the cables' force on the
payload, W·T; the cable-length Jacobian is J = ∂L/∂q = −Wᵀ, so W·T = −JᵀT and L̇ = J q̇.

A single position of shape (3,) is treated as a batch of one; results keep the batch axis.
"""

from __future__ import annotations

import numpy as np

from cable_env.sim.params import PlantParams

__all__ = [
    "cable_length_rates",
    "cable_lengths",
    "cable_vectors",
    "jacobian",
    "null_vector",
    "pulleys_of",
    "structure_matrix",
    "unit_vectors",
]


def pulleys_of(pulleys: PlantParams | np.ndarray) -> np.ndarray:
    """The (4, 3) pulley array of a parameter set, or the array itself."""
    if isinstance(pulleys, PlantParams):
        return pulleys.pulleys
    out = np.asarray(pulleys, dtype=float)
    if out.shape != (4, 3):
        raise ValueError(f"pulleys must have shape (4, 3), got {out.shape}")
    return out


def _batch(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != 3:
        raise ValueError(f"positions must have shape (3,) or (N, 3), got {q.shape}")
    return q


def cable_vectors(q: np.ndarray, pulleys: PlantParams | np.ndarray) -> np.ndarray:
    """B_k − q, shape (N, 4, 3), m."""
    return pulleys_of(pulleys)[None, :, :] - _batch(q)[:, None, :]


def cable_lengths(q: np.ndarray, pulleys: PlantParams | np.ndarray) -> np.ndarray:
    """L_k = ‖B_k − q‖, shape (N, 4), m."""
    return np.linalg.norm(cable_vectors(q, pulleys), axis=-1)


def unit_vectors(q: np.ndarray, pulleys: PlantParams | np.ndarray) -> np.ndarray:
    """u_k, shape (N, 4, 3): unit vectors from the payload toward each pulley."""
    v = cable_vectors(q, pulleys)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def structure_matrix(q: np.ndarray, pulleys: PlantParams | np.ndarray) -> np.ndarray:
    """W = [u_1 … u_4], shape (N, 3, 4); the cable force on the payload is W @ T."""
    return np.swapaxes(unit_vectors(q, pulleys), -1, -2)


def jacobian(q: np.ndarray, pulleys: PlantParams | np.ndarray) -> np.ndarray:
    """J = ∂L/∂q = −Wᵀ, shape (N, 4, 3)."""
    return -unit_vectors(q, pulleys)


def cable_length_rates(
    q: np.ndarray, qd: np.ndarray, pulleys: PlantParams | np.ndarray
) -> np.ndarray:
    """L̇ = J q̇, shape (N, 4), m/s (positive: the cable pays out)."""
    return np.einsum("nkj,nj->nk", jacobian(q, pulleys), _batch(qd))


def null_vector(w: np.ndarray) -> np.ndarray:
    """Unit vector h with W h = 0 for each (3, 4) structure matrix, shape (N, 4).

    For a rank-3 W the null space is one-dimensional and h_k = (−1)^k det(W without
    column k) (the generalised cross product); the sign is fixed so that h_1 > 0 is not
    guaranteed, only ‖h‖ = 1.
    """
    w = np.asarray(w, dtype=float)
    if w.ndim == 2:
        w = w[None]
    cols = [np.delete(w, k, axis=2) for k in range(4)]
    h = np.stack([(-1) ** k * np.linalg.det(c) for k, c in enumerate(cols)], axis=-1)
    return h / np.linalg.norm(h, axis=-1, keepdims=True)
