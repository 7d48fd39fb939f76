"""The unconstrained minimiser of the MPC's QP by the Riccati recursion (numba kernel).

:class:`baselines.mpc.MPC` sends a QP to its solver only where this minimiser leaves the
box (inside it, it is the QP's solution): on most steps it is all the MPC computes. The
recursion costs O(H) against the O(H²) condensing and O(H³) Cholesky factorisation of the
condensed Hessian it replaces, and the state and input sizes are compile-time constants,
so its short loops unroll; ``python scripts/benchmark.py --mpc-only`` prints the effect.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["NU", "NX", "lq_minimiser"]

NX, NU = 10, 4  # the MPC model's state (q, q̇, T) and input (T_cmd) sizes


@njit(cache=True, fastmath=True)
def lq_minimiser(a, b, c, x0, q, t_ref, prev, w_rate, w_ref, u):
    """U = (u_0, …, u_{H−1}) minimising the MPC cost of :mod:`baselines.mpc` without its
    bounds, by the Riccati recursion; False (``u`` untouched) unless every stage's input
    Hessian is positive definite.

    The condensed problem's minimiser (:mod:`baselines.condensing`), without condensing
    it. The problem, in deviations: x_{k+1} =
    A_k x_k + B_k u_k + c_k from ``x0``, cost Σ_{k=1..H} ½ x_kᵀ diag(q) x_k + Σ_{k<H}
    w_T ‖u_k‖² + w_Δ ‖u_k − p_k‖², where p_k = u_{k−1} + T_ref,k−1 − T_ref,k is the
    previous command relative to this stage's reference tensions (p_0 = ``prev`` −
    T_ref,0). p joins the state, s = (x, p): s_{k+1} = (A_k x_k + B_k u_k + c_k, u_k +
    T_ref,k − T_ref,k+1), and the backward pass over V_k(s) = ½ sᵀ P_k s + p_kᵀ s gives
    u_k = K_k s_k + k_k, then a forward pass gives U.
    """
    h, nx, nu = b.shape[0], NX, NU
    ns = nx + nu
    w2, ru = 2.0 * w_rate, 2.0 * (w_rate + w_ref)
    p_mat = np.zeros((ns, ns))
    apa = np.empty((nx, nx))  # Aᵀ P_xx A, lower triangle
    pv = np.zeros(ns)
    y = np.empty((nu, ns))
    quu = np.empty((nu, nu))
    low = np.empty((nu, nu))
    inv = np.empty(nu)  # 1 / diag(L)
    rhs = np.empty((nu, ns + 1))  # [Q_us | q_u], kept for the update of P
    e = np.empty(ns)
    pa = np.empty((nx, nx))
    gain = np.empty((h, nu, ns + 1))  # −Q_uu⁻¹ [Q_us | q_u]: K_k and k_k
    for r in range(nx):
        p_mat[r, r] = q[r]
    for k in range(h - 1, -1, -1):
        am, bm = a[k], b[k]
        for j in range(nu):  # Y = B̃ᵀ P, B̃ = [B; I], over B's nonzeros
            for col in range(ns):
                y[j, col] = p_mat[nx + j, col]
        for t in range(nx):
            for j in range(nu):
                btj = bm[t, j]
                if btj != 0.0:
                    for col in range(ns):
                        y[j, col] += btj * p_mat[t, col]
        for j in range(nu):  # Q_uu = (2 w_Δ + 2 w_T) I + Y B̃
            for l in range(nu):
                acc = y[j, nx + l] + (ru if j == l else 0.0)
                for t in range(nx):
                    acc += y[j, t] * bm[t, l]
                quu[j, l] = acc
        # Q_us = [Y_x A, −2 w_Δ I] (Ã = diag(A, 0), rate cross term), over A's nonzeros
        rhs[:, :] = 0.0
        for t in range(nx):
            for col in range(nx):
                atc = am[t, col]
                if atc != 0.0:
                    for j in range(nu):
                        rhs[j, col] += y[j, t] * atc
        for j in range(nu):
            rhs[j, nx + j] = -w2
        for r in range(ns):  # e = P c̃ + p, c̃ = (c_k, T_ref,k − T_ref,k+1)
            acc = pv[r]
            for t in range(nx):
                acc += p_mat[r, t] * c[k, t]
            if k < h - 1:
                for l in range(nu):
                    acc += p_mat[r, nx + l] * (t_ref[k, l] - t_ref[k + 1, l])
            e[r] = acc
        for j in range(nu):  # q_u = B̃ᵀ e
            acc = e[nx + j]
            for t in range(nx):
                acc += bm[t, j] * e[t]
            rhs[j, ns] = acc
        for j in range(nu):  # Q_uu = L Lᵀ
            d = quu[j, j]
            for l in range(j):
                d -= low[j, l] * low[j, l]
            if not d > 0.0:
                return False
            d = np.sqrt(d)
            low[j, j] = d
            for i in range(j + 1, nu):
                acc = quu[i, j]
                for l in range(j):
                    acc -= low[i, l] * low[j, l]
                low[i, j] = acc / d
        for j in range(nu):
            inv[j] = 1.0 / low[j, j]
        for col in range(ns + 1):  # gain = −Q_uu⁻¹ rhs, keeping Q_us in rhs for P
            for j in range(nu):
                acc = rhs[j, col]
                for l in range(j):
                    acc -= low[j, l] * gain[k, l, col]
                gain[k, j, col] = acc * inv[j]
            for j in range(nu - 1, -1, -1):
                acc = gain[k, j, col]
                for l in range(j + 1, nu):
                    acc -= low[l, j] * gain[k, l, col]
                gain[k, j, col] = acc * inv[j]
            for j in range(nu):
                gain[k, j, col] = -gain[k, j, col]
        if k == 0:
            break
        # P_k = diag(Q + Aᵀ P_xx A, 2 w_Δ I) + Q_usᵀ K,  p_k = (Aᵀ e_x, 0) + Q_usᵀ k.
        # A is sparse (identity and lag blocks, W's columns) and P symmetric: the
        # products run over A's nonzeros and P's lower triangle, mirrored.
        pa[:, :] = 0.0  # P_xx A
        for t in range(nx):
            for col in range(nx):
                atc = am[t, col]
                if atc != 0.0:
                    for r in range(nx):
                        pa[r, col] += p_mat[r, t] * atc
        apa[:, :] = 0.0
        for t in range(nx):
            for r in range(nx):
                atr = am[t, r]
                if atr != 0.0:
                    for col in range(r + 1):
                        apa[r, col] += atr * pa[t, col]
        for r in range(ns):
            for col in range(r + 1):
                acc = apa[r, col] if r < nx else 0.0
                if r == col:
                    acc += q[r] if r < nx else w2
                for j in range(nu):
                    acc += rhs[j, r] * gain[k, j, col]
                p_mat[r, col] = acc
                p_mat[col, r] = acc
            acc = 0.0
            if r < nx:
                for t in range(nx):
                    acc += am[t, r] * e[t]
            for j in range(nu):
                acc += rhs[j, r] * gain[k, j, ns]
            pv[r] = acc
    s = np.empty(ns)
    s_next = np.empty(ns)
    for r in range(nx):
        s[r] = x0[r]
    for l in range(nu):
        s[nx + l] = prev[l] - t_ref[0, l]
    for k in range(h):
        for j in range(nu):
            acc = gain[k, j, ns]
            for col in range(ns):
                acc += gain[k, j, col] * s[col]
            u[nu * k + j] = acc
        if k == h - 1:
            break
        for r in range(nx):
            acc = c[k, r]
            for t in range(nx):
                acc += a[k, r, t] * s[t]
            for j in range(nu):
                acc += b[k, r, j] * u[nu * k + j]
            s_next[r] = acc
        for l in range(nu):
            s_next[nx + l] = u[nu * k + l] + t_ref[k, l] - t_ref[k + 1, l]
        s[:] = s_next
    return True
