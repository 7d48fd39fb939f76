"""Classical control laws for the cable robot, each a desired cable force u (N).

Notation (``docs/design.md`` §6): e = q_d − q, ė = q̇_d − q̇ from the observation, m the
nominal mass, G = m g e_z. The paper's plant terms ``c1 q̇ + k1 q`` become G here.
Gains given as arrays of length N act per robot (used to tune many candidates at once).
"""

from __future__ import annotations

import numpy as np

from baselines.policy import ForceController, as_gain

__all__ = ["CTC", "MSMC", "PD", "PID", "SMC"]


class PD(ForceController):
    """PD with gravity compensation and acceleration feedforward:
    u = m q̈_d + K_p e + K_d ė + G."""

    name = "pd"

    def __init__(self, params, dt, kp=200.0, kd=60.0, **kwargs) -> None:
        super().__init__(params, dt, **kwargs)
        self.kp, self.kd = as_gain(kp, "kp"), as_gain(kd, "kd")  # N/m, N·s/m

    def force(self, o):
        return (
            self.mass * o["ref_acceleration"]
            + self.kp * o["error"]
            + self.kd * o["error_rate"]
            + self.gravity_force
        )


class PID(ForceController):
    """PD + integral action with a clamped integrator (anti-windup):
    u = m q̈_d + K_p e + K_i ∫e + K_d ė + G, |K_i ∫e| ≤ ``integral_limit`` per axis."""

    name = "pid"

    def __init__(self, params, dt, kp=200.0, kd=60.0, ki=100.0, integral_limit=60.0, **kwargs):
        super().__init__(params, dt, **kwargs)
        self.kp, self.kd = as_gain(kp, "kp"), as_gain(kd, "kd")  # N/m, N·s/m
        self.ki = as_gain(ki, "ki")  # N/(m·s)
        self.integral_limit = as_gain(integral_limit, "integral_limit")  # N
        self.integral = np.zeros((0, 3))

    def init_state(self, num_envs):
        self.integral = np.zeros((num_envs, 3))

    def restart(self, mask, o):
        self.integral[mask] = 0.0

    def force(self, o):
        action = self.ki * (self.integral + self.dt * o["error"])
        action = np.clip(action, -self.integral_limit, self.integral_limit)
        # Store the clamped integral, so saturation does not wind it up.
        with np.errstate(divide="ignore", invalid="ignore"):
            self.integral = np.where(self.ki != 0, action / self.ki, 0.0)
        pd = self.mass * o["ref_acceleration"] + self.kp * o["error"] + self.kd * o["error_rate"]
        return pd + self.gravity_force + action


class CTC(ForceController):
    """Computed torque on the nominal model, including still-air drag:
    u = m (q̈_d + K_p e + K_d ė) + G + ½ρC_dA ‖q̇‖ q̇."""

    name = "ctc"

    def __init__(self, params, dt, kp=40.0, kd=12.0, **kwargs) -> None:
        super().__init__(params, dt, **kwargs)
        self.kp, self.kd = as_gain(kp, "kp"), as_gain(kd, "kd")  # 1/s², 1/s
        self.drag_gain = params.drag_gain

    def force(self, o):
        v = o["velocity"]
        drag = self.drag_gain * np.linalg.norm(v, axis=1, keepdims=True) * v
        acc = o["ref_acceleration"] + self.kp * o["error"] + self.kd * o["error_rate"]
        return self.mass * acc + self.gravity_force + drag


class SMC(ForceController):
    """Classical sliding mode control (paper eq. 18), per axis:
    s = c e + ė,  u = m (q̈_d + c ė + n sign(s) + p s) + G."""

    name = "smc"

    def __init__(self, params, dt, c=2.0, n=10.0, p=5.0, **kwargs) -> None:
        super().__init__(params, dt, **kwargs)
        self.c = as_gain(c, "c")  # 1/s
        self.n = as_gain(n, "n")  # m/s², switching gain
        self.p = as_gain(p, "p")  # 1/s

    def force(self, o):
        e, de = o["error"], o["error_rate"]
        s = self.c * e + de
        acc = o["ref_acceleration"] + self.c * de + self.n * np.sign(s) + self.p * s
        return self.mass * acc + self.gravity_force


class MSMC(ForceController):
    """Multi-mode sliding mode control (paper eqs. 13–17), the mode chosen per robot.

    Far from the reference (‖e‖ above the band) the reaching law
    s1 = ė + μ e,  u1 = m (q̈_d + μ ė) + G + d1 sign(s1) + d2 s1;
    near it the integral surface with a smoothed switching term
    s2 = ė + μ1 e + μ2 ∫e,  u2 = m (q̈_d + μ1 ė + μ2 e) + G + d3 s2/(|s2| + δ) + d4 s2.

    The mode enters "near" when ‖e‖ ≤ ``eps_in`` and leaves it when ‖e‖ > ``eps_out``
    (hysteresis, eps_out ≥ eps_in). On entry ∫e is set so that s2 = s1, which keeps the
    surface continuous (bumpless transfer); a robot starts in the mode its first error
    selects. The force at a switch changes by at most
    m μ2 ‖e‖ + √3 (d1 + d3) + |d2 − d4| ‖s‖ + m |μ − μ1| ‖ė‖ beyond its normal evolution.
    """

    name = "msmc"

    def __init__(
        self,
        params,
        dt,
        mu=2.0,
        mu1=2.0,
        mu2=1.0,
        d1=5.0,
        d2=20.0,
        d3=5.0,
        d4=20.0,
        delta=0.05,
        eps_in=0.05,
        eps_out=0.1,
        **kwargs,
    ) -> None:
        super().__init__(params, dt, **kwargs)
        self.mu, self.mu1, self.mu2 = as_gain(mu, "mu"), as_gain(mu1, "mu1"), as_gain(mu2, "mu2")
        self.d1, self.d2 = as_gain(d1, "d1"), as_gain(d2, "d2")  # N, N·s/m
        self.d3, self.d4 = as_gain(d3, "d3"), as_gain(d4, "d4")  # N, N·s/m
        self.delta = as_gain(delta, "delta")  # m/s, width of the smoothed sign
        self.eps_in = np.asarray(eps_in, dtype=float).reshape(-1)  # m
        self.eps_out = np.asarray(eps_out, dtype=float).reshape(-1)  # m
        if (self.eps_out < self.eps_in).any() or (self.eps_in <= 0).any():
            raise ValueError("MSMC needs 0 < eps_in <= eps_out")
        if (np.asarray(mu2) <= 0).any():
            raise ValueError("MSMC needs mu2 > 0 for its integral surface")
        self.integral = np.zeros((0, 3))
        self.near = np.zeros(0, dtype=bool)
        self.switched = np.zeros(0, dtype=bool)  # robots whose mode changed this step

    def init_state(self, num_envs):
        self.integral = np.zeros((num_envs, 3))
        self.near = np.zeros(num_envs, dtype=bool)
        self.switched = np.zeros(num_envs, dtype=bool)

    def restart(self, mask, o):
        self.near[mask] = False
        self.integral[mask] = 0.0

    def force(self, o):
        e, de = o["error"], o["error_rate"]
        norm = np.linalg.norm(e, axis=1)
        enter = ~self.near & (norm <= self.eps_in)
        leave = self.near & (norm > self.eps_out)
        stay = self.near & ~leave
        self.switched = enter | leave
        self.near = stay | enter
        mu, mu1, mu2 = (np.broadcast_to(g, (len(e), 1)) for g in (self.mu, self.mu1, self.mu2))
        self.integral[stay] += self.dt * e[stay]
        # Bumpless entry: ∫e such that s2 = s1 now, i.e. μ1 e + μ2 ∫e = μ e.
        self.integral[enter] = ((mu[enter] - mu1[enter]) * e[enter]) / mu2[enter]
        ff = self.mass * o["ref_acceleration"] + self.gravity_force
        s1 = de + mu * e
        u1 = ff + self.mass * mu * de + self.d1 * np.sign(s1) + self.d2 * s1
        s2 = de + mu1 * e + mu2 * self.integral
        u2 = (
            ff
            + self.mass * (mu1 * de + mu2 * e)
            + self.d3 * s2 / (np.abs(s2) + self.delta)
            + self.d4 * s2
        )
        return np.where(self.near[:, None], u2, u1)
