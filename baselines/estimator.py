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
        self.f = np.array([[1.0, dt], [0.0, 1.0]])
        g = np.array([0.5 * dt * dt, dt])
        self.q_proc = accel_std**2 * np.outer(g, g)
        self.g = g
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
        self._estimate_noise(y)
        r = self.noise()
        first = self.count == 0
        # S = P⁻ + R, K = P⁻ S⁻¹ (2 × 2, shared by the axes)
        s_mat = self.p_prior + r[:, :, None] * np.eye(2)
        k = self.p_prior @ np.linalg.inv(s_mat)
        est = self.prior + np.einsum("nij,naj->nai", k, y - self.prior)
        p = self.p_prior - k @ self.p_prior
        est[first] = y[first]
        p[first] = r[first][:, :, None] * np.eye(2)
        self.s, self.p = est, 0.5 * (p + p.transpose(0, 2, 1))
        self.hist_y[:, 1] = self.hist_y[:, 0]
        self.hist_y[:, 0] = y
        self.count += 1
        return est[..., 0], est[..., 1]

    def predict(self, accel: np.ndarray) -> None:
        """Propagate over the step to come with the model acceleration ``accel`` (N, 3)."""
        self.hist_a = self.accel
        self.accel = np.asarray(accel, dtype=float).copy()
        self.prior = np.einsum("ij,naj->nai", self.f, self.s) + self.g * self.accel[..., None]
        self.p_prior = self.f @ self.p @ self.f.T + self.q_proc

    def _estimate_noise(self, y: np.ndarray) -> None:
        ready = self.count >= 2
        if self.fixed_r is not None or not ready.any():
            return
        dt = self.dt
        y1, y2 = self.hist_y[:, 0], self.hist_y[:, 1]
        a1, a2 = self.accel, self.hist_a
        d_q = y[..., 0] - 2 * y1[..., 0] + y2[..., 0] - 0.5 * dt * dt * (a1 + a2)
        d_v = (y[..., 1] - y1[..., 1] - dt * a1) - (y1[..., 1] - y2[..., 1] - dt * a2)
        sample = np.stack([np.mean(d_q**2, axis=1), np.mean(d_v**2, axis=1)], axis=1)
        alpha = self.forgetting
        self.moment[ready] = (1 - alpha) * self.moment[ready] + alpha * sample[ready]
        self.weight[ready] = (1 - alpha) * self.weight[ready] + alpha
