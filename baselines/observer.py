"""Nonlinear disturbance observer (Chen 2000; paper eqs. 10–11), batched over robots.

Model: M q̈ + G = τ + d with M = m I, G = m g e_z and τ = W(q) T the cable force from the
measured (applied) tensions. With L = c I and p(q̇) = c m q̇ (so ∂p/∂q̇ = L M):

    d̂ = z + c m q̇,    ż = −c z + c (G − τ − c m q̇),

which gives d̂̇ = c (d − d̂): a first-order lag of bandwidth c on the true disturbance.
A constant d is tracked to 95 % in 3/c seconds; a ramp of slope r lags by r/c. Measured
velocity noise reaches d̂ with gain c m.

Discrete time: z is advanced exactly for inputs held over dt (zero-order hold),
z⁺ = a z + (1 − a)(G − τ − c' m q̇) with a = e^(−c dt), and read out as d̂ = z + c' m q̇
with c' = (1 − a)/dt (→ c as dt → 0). With c' in place of c this is exactly
d̂⁺ = a d̂ + (1 − a)(G − τ + m Δq̇/dt): a first-order filter of the disturbance averaged
over the step, unbiased when the payload accelerates. (Holding p = c m q̇ over the step
instead leaves a bias of (c dt/(1 − a) − 1) m q̈, 7.7 % of the inertial force at
c = 15 rad/s and dt = 10 ms.)
"""

from __future__ import annotations

import math

import numpy as np

from cable_env.sim import geometry
from cable_env.sim.params import PlantParams

__all__ = ["DisturbanceObserver"]


class DisturbanceObserver:
    """d̂ for N robots from measured position, velocity and applied tensions."""

    def __init__(self, params: PlantParams, dt: float, bandwidth: float = 15.0) -> None:
        if not (math.isfinite(bandwidth) and bandwidth > 0):
            raise ValueError(f"observer bandwidth must be positive, got {bandwidth!r}")
        self.params = params
        self.bandwidth = bandwidth  # c, rad/s
        self.decay = math.exp(-bandwidth * dt)
        self.p_gain = (1.0 - self.decay) / dt  # c', 1/s: the discrete-time gain of p(q̇)
        self.gravity = np.array([0.0, 0.0, params.mass * params.gravity])
        self.z = np.zeros((0, 3))

    def reset(self, num_envs: int) -> None:
        self.z = np.zeros((num_envs, 3))

    def initial_estimate(
        self, position: np.ndarray, tensions: np.ndarray, ref_acceleration: np.ndarray
    ) -> np.ndarray:
        """d̂₀ = m q̈_d(0) + G − W(q₀) T₀, (N, 3) N: the disturbance at an episode start.

        An episode starts with the payload moving as the reference asks (q̈ = q̈_d(0)) under
        the measured tensions, so the model M q̈ + G = τ + d gives d at once; starting
        from d̂ = 0 instead makes the observer's first 3/c seconds a transient in which the
        controller ignores the wind it could already see in the tensions.
        """
        tau = self.cable_force(position, tensions)
        return self.params.mass * ref_acceleration + self.gravity - tau

    def restart(
        self, mask: np.ndarray, velocity: np.ndarray, estimate: np.ndarray | None = None
    ) -> None:
        """Start robots in ``mask`` from d̂ = ``estimate`` (N, 3), or from 0 if not given."""
        d0 = 0.0 if estimate is None else estimate[mask]
        self.z[mask] = d0 - self.p_gain * self.params.mass * velocity[mask]

    def estimate(self, velocity: np.ndarray) -> np.ndarray:
        """d̂ = z + c' m q̇ at the current step, (N, 3) N."""
        return self.z + self.p_gain * self.params.mass * velocity

    def cable_force(self, position: np.ndarray, tensions: np.ndarray) -> np.ndarray:
        """τ = W(q) T from measured position and tensions, (N, 3) N."""
        w = geometry.structure_matrix(position, self.params)
        return np.einsum("nij,nj->ni", w, tensions)

    def update(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        tensions: np.ndarray,
        cable_force: np.ndarray | None = None,
    ) -> None:
        """Advance z over one step with this step's measurements held (exact ZOH).
        ``cable_force``: τ = W(q) T when the caller has it already."""
        tau = self.cable_force(position, tensions) if cable_force is None else cable_force
        target = self.gravity - tau - self.p_gain * self.params.mass * velocity
        self.z = self.decay * self.z + (1.0 - self.decay) * target
