"""The privileged ``oracle``: computed torque on the true plant with the true wind.

It exists to be an upper bound, so every physical term of the plant (``docs/design.md`` §1)
is taken from the truth and counted once:

    u = m (q̈_d + K_p e + K_d ė) + m g e_z + c_v q̇ − F_ext − F_w,

with m, the damping c_v, F_ext, the pulleys and the tension bounds of the episode's true
plant, e and ė from the true state, and F_w = ½ρC_dA ‖V_w − q̇‖ (V_w − q̇) the true wind
force of ``info["wind_force"]``. That force is taken on the relative airspeed, so it
already holds the payload's own drag: no separate still-air drag term is added (adding
½ρC_dA ‖q̇‖ q̇ as ``ctc`` does would count it twice). u is allocated to tensions T_des
on the true pulleys and bounds, and the winch lag is inverted: with the exact first-order
lag over a held command, T⁺ = a T + (1 − a) T_cmd, a = e^(−dt/τ_a), the command that makes
the applied tension reach T_des at the next step is

    T_cmd = (T_des − a T) / (1 − a)        (continuous form: T_cmd = T + τ_a Ṫ),

from the applied tensions T of ``info["tensions"]``, clipped to the bounds.

The true plant comes from ``true_params`` at construction (the evaluator passes the
scenario's ``plant``) and, per robot, from :meth:`Oracle.prepare` (the evaluator's
``rollout`` passes every robot's plant, which differs per episode in the randomised
training scenarios).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from baselines.policy import ForceController, as_gain, decode_batch, require_info
from cable_env.sim.allocation import distribute_tensions
from cable_env.sim.params import PlantParams, plant_row

__all__ = [
    "INFO_KEYS",
    "Oracle",
    "PlantArrays",
    "invert_lag",
    "non_cable_force",
]

# What a privileged policy reads of the env's info.
INFO_KEYS = ("q", "qd", "q_ref", "qd_ref", "tensions", "wind_velocity", "wind_force")


def invert_lag(
    desired: np.ndarray,
    applied: np.ndarray,
    tau: float | np.ndarray,
    dt: float,
    tension_min: float | np.ndarray,
    tension_max: float | np.ndarray,
) -> np.ndarray:
    """The held command that brings the lagged tension from ``applied`` to ``desired``.

    Exact for T⁺ = a T + (1 − a) T_cmd, a = e^(−dt/τ): T_cmd = (T_des − a T)/(1 − a),
    clipped to [T_min, T_max]; τ = 0 (no lag) gives T_cmd = T_des. ``tau`` and the bounds
    may be one value per robot, shape (N, 1).
    """
    tau = np.asarray(tau, dtype=float)
    with np.errstate(divide="ignore", over="ignore"):
        a = np.where(tau > 0, np.exp(-dt / np.where(tau > 0, tau, 1.0)), 0.0)
    cmd = (desired - a * applied) / (1.0 - a)
    return np.clip(cmd, tension_min, tension_max)


class PlantArrays:
    """Per-robot arrays of a plant's terms (the true plants, or the nominal one repeated)."""

    def __init__(self, plants: Sequence[PlantParams]) -> None:
        self.plants = tuple(plants)
        col = lambda f: np.array([[f(p)] for p in self.plants])  # noqa: E731
        self.mass = col(lambda p: p.mass)  # kg, (N, 1)
        self.weight = np.hstack([np.zeros((len(self.plants), 2)), col(lambda p: p.weight)])
        self.damping = col(lambda p: p.damping)  # N·s/m
        self.extra_force = np.array([p.extra_force for p in self.plants])  # N, (N, 3)
        self.drag_gain = col(lambda p: p.drag_gain)  # kg/m
        self.tau = col(lambda p: p.actuator_tau)  # s
        self.tension_min = col(lambda p: p.tension_min)  # N
        self.tension_max = col(lambda p: p.tension_max)  # N
        self.rows = np.stack([plant_row(p) for p in self.plants])  # the kernels' plant rows
        # Robots that share pulleys and bounds are allocated in one batched call.
        groups: dict[tuple, list[int]] = {}
        for i, p in enumerate(self.plants):
            key = (p.pulleys.tobytes(), p.tension_min, p.tension_max)
            groups.setdefault(key, []).append(i)
        self.groups = [np.array(g) for g in groups.values()]

    def __len__(self) -> int:
        return len(self.plants)

    def allocate(self, position: np.ndarray, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tensions (N, 4) and feasibility (N,) of ``force`` on each robot's true pulleys."""
        if len(self.groups) == 1:
            alloc = distribute_tensions(position, force, self.plants[0])
            return alloc.tensions, alloc.feasible
        tensions = np.zeros((len(position), 4))
        feasible = np.zeros(len(position), dtype=bool)
        for g in self.groups:
            alloc = distribute_tensions(position[g], force[g], self.plants[g[0]])
            tensions[g], feasible[g] = alloc.tensions, alloc.feasible
        return tensions, feasible

    def to_action(self, tensions: np.ndarray) -> np.ndarray:
        """Tension commands → actions in [−1, 1] of the env's tension mode (true bounds)."""
        span = self.tension_max - self.tension_min
        return (2.0 * (tensions - self.tension_min) / span - 1.0).astype(np.float32)


def non_cable_force(wind_force: np.ndarray, velocity: np.ndarray, plant: PlantArrays) -> np.ndarray:
    """d̂ in the observer's convention (u = … − d̂): every non-cable force but gravity.

    F_w + F_ext − c q̇, N, (N, 3): what a perfect disturbance observer would estimate.
    """
    return wind_force + plant.extra_force - plant.damping * velocity


def read_info(name: str, info: dict[str, Any] | None, n: int) -> dict[str, np.ndarray]:
    """The privileged part of ``info`` as float arrays with a leading robot axis."""
    require_info(name, info, INFO_KEYS)
    out = {}
    for k in INFO_KEYS:
        arr = np.asarray(info[k], dtype=float)
        out[k] = arr.reshape(n, arr.shape[-1])
    return out


class Oracle(ForceController):
    """Computed torque on the true plant minus the true wind force, winch lag inverted.

    Args:
        params: the nominal plant (used only when no true plant is known).
        dt: control step, s.
        kp: position gain K_p, 1/s² (mass-normalised, as for ``ctc``).
        kd: velocity gain K_d, 1/s.
        true_params: the episode's true plant; default ``params``. :meth:`prepare`
            overrides it per robot.
        invert_winch_lag: invert the winch lag (default) or command T_des directly.
    """

    name = "oracle"

    def __init__(
        self,
        params: PlantParams,
        dt: float,
        kp: float | np.ndarray = 40.0,
        kd: float | np.ndarray = 12.0,
        true_params: PlantParams | None = None,
        invert_winch_lag: bool = True,
        **kwargs: Any,
    ) -> None:
        kwargs.pop("disturbance", None)
        super().__init__(params, dt, disturbance="true", **kwargs)
        self.kp, self.kd = as_gain(kp, "kp"), as_gain(kd, "kd")  # 1/s², 1/s
        self.true_params = true_params if true_params is not None else params
        self.invert_winch_lag = bool(invert_winch_lag)
        self.truth: PlantArrays | None = None
        self.last_desired = np.zeros((0, 4))  # T_des of the last call, N

    def prepare(
        self, scenario: Any, seeds: Sequence[int], plants: Sequence[PlantParams] | None = None
    ) -> None:
        """Take each robot's true plant for the coming episodes."""
        self.truth = PlantArrays(plants) if plants is not None else None

    def reset(self, num_envs: int | None = None) -> None:
        super().reset(num_envs)
        self.truth = None  # per-robot plants belong to the episodes prepared after reset

    def _truth(self, n: int) -> PlantArrays:
        if self.truth is None or len(self.truth) != n:
            self.truth = PlantArrays([self.true_params] * n)
        return self.truth

    def predict(
        self,
        obs: np.ndarray,
        deterministic: bool = True,
        episode_start: np.ndarray | None = None,
        info: dict[str, Any] | None = None,
    ) -> np.ndarray:
        batch, single, o = decode_batch(self.name, obs)
        n = len(batch)
        if n != self.num_envs:
            self.reset(n)
        x = read_info(self.name, info, n)
        tp = self._truth(n)
        q, v = x["q"], x["qd"]
        acc = o["ref_acceleration"] + self.kp * (x["q_ref"] - q) + self.kd * (x["qd_ref"] - v)
        force = tp.mass * acc + tp.weight + tp.damping * v - tp.extra_force - x["wind_force"]
        desired, feasible = tp.allocate(q, force)
        cmd = desired
        if self.invert_winch_lag:
            cmd = invert_lag(
                desired, x["tensions"], tp.tau, self.dt, tp.tension_min, tp.tension_max
            )
        self.last_force, self.last_feasible, self.last_desired = force, feasible, desired
        self.last_estimate = non_cable_force(x["wind_force"], v, tp)
        action = tp.to_action(cmd)
        return action[0] if single else action
