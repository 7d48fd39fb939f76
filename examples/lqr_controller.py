"""A user's own controller for the benchmark: LQR feedback plus the disturbance observer.

    python evaluate.py --policy examples/lqr_controller.py:make_controller
    python evaluate.py --leaderboard --policies msmc examples/lqr_controller.py:LQRObserver

Per axis, the tracking error e = q_d − q of a point mass m under a cable force
u = m q̈_d + G − d̂ + v obeys m ë = −v − (F_w − d̂): a double integrator driven by the
feedback v and by what the observer has not yet cancelled. The feedback
v = K_p e + K_d ė is the LQR gain of that double integrator for the cost
∫ (e/e_max)² + (ė/v_max)² + (v/u_max)² dt (Bryson's rule: each term normalised by its
largest acceptable value), solved with :func:`scipy.linalg.solve_continuous_are`. The
shared tension allocator turns u into the four cable tensions.

Everything the evaluator needs is the policy protocol: the class is called with the
nominal plant and the control step, and the object it builds has ``reset`` and
``predict`` (inherited here from :class:`baselines.policy.ForceController`).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_continuous_are

from baselines.policy import ForceController
from cable_env.sim.params import PlantParams


def lqr_gains(mass: float, e_max: float, v_max: float, u_max: float) -> tuple[float, float]:
    """(K_p, K_d) in N/m and N·s/m of the LQR double integrator m ë = −v.

    Args:
        mass: payload mass, kg.
        e_max: acceptable position error, m.
        v_max: acceptable velocity error, m/s.
        u_max: acceptable feedback force, N.
    """
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [-1.0 / mass]])  # the feedback v decelerates the error
    q = np.diag([1.0 / e_max**2, 1.0 / v_max**2])
    r = np.array([[1.0 / u_max**2]])
    p = solve_continuous_are(a, b, q, r)
    k = -np.linalg.solve(r, b.T @ p)  # v = K z with z = (e, ė)
    return float(k[0, 0]), float(k[0, 1])


class LQRObserver(ForceController):
    """u = m q̈_d + G − d̂ + K_p e + K_d ė with LQR gains and the shared observer.

    Args:
        params: the nominal plant.
        dt: control step, s.
        e_max: acceptable position error of the LQR cost, m.
        v_max: acceptable velocity error, m/s.
        u_max: acceptable feedback force, N.
        observer_bandwidth: c of the disturbance observer, rad/s.
    """

    name = "lqr-dob"

    def __init__(
        self,
        params: PlantParams,
        dt: float,
        e_max: float = 0.01,
        v_max: float = 0.05,
        u_max: float = 4.0,
        observer_bandwidth: float = 15.0,
    ) -> None:
        super().__init__(params, dt, disturbance="observer", observer_bandwidth=observer_bandwidth)
        self.kp, self.kd = lqr_gains(params.mass, e_max, v_max, u_max)

    def force(self, o: dict[str, np.ndarray]) -> np.ndarray:
        return (
            self.mass * o["ref_acceleration"]
            + self.kp * o["error"]
            + self.kd * o["error_rate"]
            + self.gravity_force
        )


def make_controller(params: PlantParams, dt: float) -> LQRObserver:
    """The factory ``evaluate.py --policy examples/lqr_controller.py:make_controller`` calls."""
    return LQRObserver(params, dt)
