"""Condensing of a linear time-varying MPC problem onto its inputs (numba kernel).

The prediction x_{k+1} = A_k x_k + B_k u_k + c_k (k = 0..H−1, x_0 given) makes every
state an affine function of the inputs U = (u_0, …, u_{H−1}):

    x_k = Γ_k U + f_k,    Γ_{k+1} = A_k Γ_k + [0 … B_k … 0],    f_{k+1} = A_k f_k + c_k,

so the stage cost Σ_{k=1..H} ½ x_kᵀ Q x_k (Q diagonal) becomes ½ Uᵀ (Σ Γ_kᵀ Q Γ_k) U +
(Σ Γ_kᵀ Q f_k)ᵀ U + const. The Hessian is assembled block by block from the backward
recursion S_H = Q, S_k = Q + A_kᵀ S_{k+1} A_k (S_k = Σ_{i≥k} Φ(i, k)ᵀ Q Φ(i, k)):
block (j, l), j ≤ l, equals Γ_{l+1, j}ᵀ S_{l+1} B_l, and the gradient block l is
B_lᵀ λ_{l+1} with λ_H = Q f_H, λ_k = Q f_k + A_kᵀ λ_{k+1}. That is O(H² n_x n_u) work
instead of the O(H³) of the explicit product ΓᵀQΓ (Frison's backward condensing), and
one compiled call per batch instead of a Python loop over stages.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["condense", "condense_into"]


@njit(cache=True, fastmath=True)
def _condense_one(a, b, c, x0, q, hess, grad, free, gam, s, tmp, y, lam, lam2, mirror):
    h, nx, nu = b.shape
    # forward: f_k and Γ_k (only the first nu·k columns of Γ_k are nonzero)
    free[0] = x0
    gam[0] = 0.0
    for k in range(h):
        for r in range(nx):
            acc = c[k, r]
            for t in range(nx):
                acc += a[k, r, t] * free[k, t]
            free[k + 1, r] = acc
            row = gam[k + 1, r]
            row[:] = 0.0
            for t in range(nx):  # row r of A_k Γ_k, skipping A's structural zeros
                art = a[k, r, t]
                if art != 0.0:
                    src = gam[k, t]
                    for col in range(nu * k):
                        row[col] += art * src[col]
            for col in range(nu):
                row[nu * k + col] = b[k, r, col]
    # backward: S_{l+1}, λ_{l+1} → Hessian column blocks l and gradient block l
    s[:, :] = 0.0
    for r in range(nx):
        s[r, r] = q[r]
        lam[r] = q[r] * free[h, r]
    for l in range(h - 1, -1, -1):
        for r in range(nx):  # y = S_{l+1} B_l
            for col in range(nu):
                acc = 0.0
                for t in range(nx):
                    acc += s[r, t] * b[l, t, col]
                y[r, col] = acc
        for col in range(nu):  # gradient block l = B_lᵀ λ_{l+1}
            acc = 0.0
            for t in range(nx):
                acc += b[l, t, col] * lam[t]
            grad[nu * l + col] = acc
        for cl in range(nu):  # rows of column block l: (S_{l+1} B_l)ᵀ Γ_{l+1}, mirrored
            out = hess[nu * l + cl, : nu * (l + 1)]
            out[:] = 0.0
            for t in range(nx):
                ytc = y[t, cl]
                src = gam[l + 1, t]
                for col in range(nu * (l + 1)):
                    out[col] += ytc * src[col]
            if mirror:
                for col in range(nu * (l + 1)):
                    hess[col, nu * l + cl] = out[col]
        if l == 0:
            break
        # S_l = Q + A_lᵀ S_{l+1} A_l,  λ_l = Q f_l + A_lᵀ λ_{l+1}, over A's nonzeros
        tmp[:, :] = 0.0
        for t in range(nx):
            for col in range(nx):
                atc = a[l, t, col]
                if atc != 0.0:
                    for r in range(nx):
                        tmp[r, col] += s[r, t] * atc
        s[:, :] = 0.0
        for r in range(nx):
            s[r, r] = q[r]
            lam2[r] = q[r] * free[l, r]
        for t in range(nx):
            for r in range(nx):
                atr = a[l, t, r]
                if atr != 0.0:
                    lam2[r] += atr * lam[t]
                    for col in range(nx):
                        s[r, col] += atr * tmp[t, col]
        lam[:] = lam2


@njit(cache=True)
def condense_into(a, b, c, x0, q, hess, grad, free, mirror=True):
    """One robot's condensing into ``hess``, ``grad`` and ``free`` (compiled callers:
    :mod:`baselines.mpc` runs it per robot inside its parallel step kernel). Without
    ``mirror`` only the lower triangle of ``hess`` is written."""
    h, nx, nu = b.shape
    gam = np.empty((h + 1, nx, nu * h))
    s = np.empty((nx, nx))
    tmp = np.empty((nx, nx))
    y = np.empty((nx, nu))
    lam = np.empty(nx)
    lam2 = np.empty(nx)
    _condense_one(a, b, c, x0, q, hess, grad, free, gam, s, tmp, y, lam, lam2, mirror)


@njit(cache=True)
def _condense(a, b, c, x0, q, hess, grad, free):
    for i in range(b.shape[0]):
        condense_into(a[i], b[i], c[i], x0[i], q[i], hess[i], grad[i], free[i])


def condense(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, x0: np.ndarray, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hessian ΣΓ_kᵀQΓ_k, gradient ΣΓ_kᵀQf_k and free response f of a batch of LTV problems.

    Args:
        a: A_k, (N, H, n_x, n_x).
        b: B_k, (N, H, n_x, n_u).
        c: affine terms c_k, (N, H, n_x).
        x0: initial states, (N, n_x).
        q: diagonal of the state weight Q on x_1..x_H, (N, n_x).

    Returns:
        (hess (N, H n_u, H n_u), grad (N, H n_u), free (N, H + 1, n_x)); the cost is
        ½ Uᵀ hess U + gradᵀ U + const, and x_k = f_k when U = 0.
    """
    n, h, nx, nu = b.shape
    hess = np.empty((n, nu * h, nu * h))
    grad = np.empty((n, nu * h))
    free = np.empty((n, h + 1, nx))
    f64 = np.ascontiguousarray
    _condense(f64(a), f64(b), f64(c), f64(x0), f64(q), hess, grad, free)
    return hess, grad, free
