"""Kalman filter of the payload's position and velocity, batched over robots.

Per axis the state is s = (q, q̇) and the input the acceleration a_k of the tension
model (nominal mass, measured tensions, the observer's disturbance estimate d̂):

    a_k = (W(q̂_k) T̃_k + d̂_k − G)/m,    s_{k+1} = F s_k + g a_k + g w_k,
    F = [[1, dt], [0, 1]],  g = (dt²/2, dt),  w_k ~ N(0, σ_a²),

with σ_a the model's acceleration error (the observer's lag on d, the tension noise).
The measurements are y_k = s_k + n_k, n_k ~ N(0, diag(r_q, r_v)), and the filter is the
textbook one (predict P⁻ = F P Fᵀ + σ_a² g gᵀ; gain K = P⁻ (P⁻ + R)⁻¹; update
ŝ = s⁻ + K (y − s⁻), P = (I − K) P⁻), one 2 × 2 covariance per robot shared by the
three axes (the noise is isotropic).

**Measurement noise estimated online.** The controller is not told the sensors' noise,
and filtering clean measurements would only add lag, so R is estimated from the data by
a difference-based estimator (Rice 1984): the second difference of the position minus
the model's acceleration, q̃_k − 2 q̃_{k−1} + q̃_{k−2} − dt² (a_{k−1} + a_{k−2})/2, and the
difference of the velocity's one-step model residuals, (ṽ_k − ṽ_{k−1} − dt a_{k−1}) −
(ṽ_{k−1} − ṽ_{k−2} − dt a_{k−2}), each have variance 6 r for white noise of variance r,
while the model's own error enters them only through its change over a step (dt² Δa,
dt (Δa_k − Δa_{k−1}): µm and µm/s). Their squares are averaged over the axes and over
time (exponential forgetting with weight α per step, bias-corrected as Adam's moments),
so R̂ = mean / 6. Without sensor noise R̂ is tiny, K → I and the filter passes the
measurements through; with noise it settles to the steady-state gain of the true R.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["KalmanFilter"]

_R_FLOOR = 1e-14  # m², (m/s)²: R̂'s floor, keeps S = P⁻ + R invertible


class KalmanFilter:
    """(q̂, q̇̂) of N robots from measured position and velocity and a model acceleration.

    Args:
        dt: control step, s.
        accel_std: σ_a, the model's acceleration error, m/s².
        forgetting: α, the weight of the newest sample in the noise estimate (1/α steps
            is its memory).
        measurement_var: fixed (r_q, r_v) in m², (m/s)² instead of the online estimate
            (for tests and for sensors of known noise).
    """

    def __init__(
        self,
        dt: float,
        accel_std: float = 1.25,
        forgetting: float = 0.02,
        measurement_var: tuple[float, float] | None = None,
    ) -> None:
        if not (math.isfinite(accel_std) and accel_std > 0):
            raise ValueError(f"Kalman filter accel_std must be positive, got {accel_std!r}")
        if not 0 < forgetting <= 1:
            raise ValueError(f"Kalman filter forgetting must be in (0, 1], got {forgetting!r}")
        self.dt = float(dt)
        g = np.array([0.5 * dt * dt, dt])  # the input's and the process noise's gain
        self.q_proc = accel_std**2 * np.outer(g, g)
        self.forgetting = float(forgetting)
        self.fixed_r = None if measurement_var is None else np.asarray(measurement_var, float)
        self.reset(0)

    def reset(self, num_envs: int) -> None:
        n = num_envs
        self.s = np.zeros((n, 3, 2))  # ŝ per axis: (q, q̇)
        self.p = np.zeros((n, 2, 2))
        self.accel = np.zeros((n, 3))  # a of the step just predicted over
        self.prior = np.zeros((n, 3, 2))
        self.p_prior = np.zeros((n, 2, 2))
        self.hist_y = np.zeros((n, 2, 3, 2))  # y_{k−1}, y_{k−2}
        self.hist_a = np.zeros((n, 3))  # a_{k−2}
        self.count = np.zeros(n, dtype=np.int64)  # measurements since the restart
        self.moment = np.zeros((n, 2))  # EMA of the squared differences, (q, v)
        self.weight = np.zeros(n)  # EMA normaliser (bias correction)

    def restart(self, mask: np.ndarray) -> None:
        """Robots in ``mask`` start again: the next measurement is taken as it is."""
        self.count[mask] = 0
        self.moment[mask] = 0.0
        self.weight[mask] = 0.0
        self.accel[mask] = 0.0

    def noise(self) -> np.ndarray:
        """R̂ = (r_q, r_v) per robot, (N, 2)."""
        if self.fixed_r is not None:
            return np.broadcast_to(self.fixed_r, (len(self.s), 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            r = self.moment / (6.0 * self.weight[:, None])
        return np.where(self.weight[:, None] > 0, np.maximum(r, _R_FLOOR), _R_FLOOR)

    def correct(self, position: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fuse this step's measurements; returns (q̂, q̇̂), each (N, 3)."""
        y = np.stack([position, velocity], axis=-1)  # (N, 3, 2)
        fixed = self.fixed_r is not None
        r_fixed = self.fixed_r if fixed else np.zeros(2)
        _correct(
            y, self.prior, self.p_prior, self.hist_y, self.accel, self.hist_a, self.count,
            self.moment, self.weight, r_fixed, fixed, self.forgetting, self.dt, self.s, self.p,
        )  # fmt: skip
        return self.s[..., 0].copy(), self.s[..., 1].copy()

    def predict(self, accel: np.ndarray) -> None:
        """Propagate over the step to come with the model acceleration ``accel`` (N, 3)."""
        accel = np.ascontiguousarray(np.broadcast_to(accel, self.accel.shape), dtype=float)
        _predict(accel, self.dt, self.q_proc, self.s,
                 self.p, self.accel, self.hist_a, self.prior, self.p_prior)  # fmt: skip


@njit(cache=True)
def _predict(accel, dt, q_proc, s, p, accel_out, hist_a, prior, p_prior):
    """One prediction per robot, in place: ŝ⁻ = F ŝ + g a, P⁻ = F P Fᵀ + Q (F = [[1, dt],
    [0, 1]], g = (dt²/2, dt))."""
    half = 0.5 * dt * dt
    for i in range(s.shape[0]):
        for ax in range(3):
            hist_a[i, ax] = accel_out[i, ax]
            accel_out[i, ax] = accel[i, ax]
            prior[i, ax, 0] = s[i, ax, 0] + dt * s[i, ax, 1] + half * accel[i, ax]
            prior[i, ax, 1] = s[i, ax, 1] + dt * accel[i, ax]
        a00 = p[i, 0, 0] + dt * p[i, 1, 0]  # F P, then (F P) Fᵀ
        a01 = p[i, 0, 1] + dt * p[i, 1, 1]
        p_prior[i, 0, 0] = a00 + a01 * dt + q_proc[0, 0]
        p_prior[i, 0, 1] = a01 + q_proc[0, 1]
        p_prior[i, 1, 0] = p[i, 1, 0] + p[i, 1, 1] * dt + q_proc[1, 0]
        p_prior[i, 1, 1] = p[i, 1, 1] + q_proc[1, 1]


@njit(cache=True)
def _correct(y, prior, p_prior, hist_y, accel, hist_a, count, moment, weight, r_fixed, fixed,
             alpha, dt, s_out, p_out):  # fmt: skip
    """One correction per robot, in place: noise estimate, gain, update, history."""
    for i in range(y.shape[0]):
        # R̂ from the differences (module docstring), once two earlier samples exist
        if not fixed and count[i] >= 2:
            sq, sv = 0.0, 0.0
            for ax in range(3):
                a1, a2 = accel[i, ax], hist_a[i, ax]
                y1, y2 = hist_y[i, 0, ax], hist_y[i, 1, ax]
                d_q = y[i, ax, 0] - 2.0 * y1[0] + y2[0] - 0.5 * dt * dt * (a1 + a2)
                d_v = (y[i, ax, 1] - y1[1] - dt * a1) - (y1[1] - y2[1] - dt * a2)
                sq += d_q * d_q / 3.0
                sv += d_v * d_v / 3.0
            moment[i, 0] = (1.0 - alpha) * moment[i, 0] + alpha * sq
            moment[i, 1] = (1.0 - alpha) * moment[i, 1] + alpha * sv
            weight[i] = (1.0 - alpha) * weight[i] + alpha
        if fixed:
            r0, r1 = r_fixed[0], r_fixed[1]
        elif weight[i] > 0:
            r0 = max(moment[i, 0] / (6.0 * weight[i]), _R_FLOOR)
            r1 = max(moment[i, 1] / (6.0 * weight[i]), _R_FLOOR)
        else:
            r0 = r1 = _R_FLOOR
        if count[i] == 0:  # the first measurement is taken as it is
            for ax in range(3):
                s_out[i, ax, 0], s_out[i, ax, 1] = y[i, ax, 0], y[i, ax, 1]
            p_out[i, 0, 0], p_out[i, 0, 1], p_out[i, 1, 0], p_out[i, 1, 1] = r0, 0.0, 0.0, r1
        else:
            # K = P⁻ (P⁻ + R)⁻¹, 2 × 2 in closed form; ŝ = s⁻ + K ν; P = (I − K) P⁻
            p00, p01, p11 = (
                p_prior[i, 0, 0],
                0.5 * (p_prior[i, 0, 1] + p_prior[i, 1, 0]),
                p_prior[i, 1, 1],
            )
            s00, s11 = p00 + r0, p11 + r1
            det = s00 * s11 - p01 * p01
            i00, i01, i11 = s11 / det, -p01 / det, s00 / det
            k00, k01 = p00 * i00 + p01 * i01, p00 * i01 + p01 * i11
            k10, k11 = p01 * i00 + p11 * i01, p01 * i01 + p11 * i11
            for ax in range(3):
                n0, n1 = y[i, ax, 0] - prior[i, ax, 0], y[i, ax, 1] - prior[i, ax, 1]
                s_out[i, ax, 0] = prior[i, ax, 0] + k00 * n0 + k01 * n1
                s_out[i, ax, 1] = prior[i, ax, 1] + k10 * n0 + k11 * n1
            q00 = p00 - (k00 * p00 + k01 * p01)
            q01 = p01 - (k00 * p01 + k01 * p11)
            q10 = p01 - (k10 * p00 + k11 * p01)
            q11 = p11 - (k10 * p01 + k11 * p11)
            p_out[i, 0, 0], p_out[i, 1, 1] = q00, q11
            p_out[i, 0, 1] = p_out[i, 1, 0] = 0.5 * (q01 + q10)
        for ax in range(3):
            for j in range(2):
                hist_y[i, 1, ax, j] = hist_y[i, 0, ax, j]
                hist_y[i, 0, ax, j] = y[i, ax, j]
        count[i] += 1
