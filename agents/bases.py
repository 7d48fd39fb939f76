"""A base law that commands tensions (``mpc``) seen as a force law, for the residual.

The residual adds a force to its base law's desired force u and hands the sum to the
base's allocator (:meth:`baselines.policy.ForceLaw.tension_action`). ``mpc`` has no
force law: it optimises the tension commands T directly. :class:`TensionCommandBase`
gives it one. Its desired force is the cable force of MPC's command at the measured
position, u = W(q) T_mpc, and a residual force Δu = s r is spread over the cables by
the minimum-norm tension change, T = clip(T_mpc + Wᵀ(W Wᵀ)⁻¹ Δu, T_min, T_max). A zero
residual leaves MPC's command exactly as it was, so an untrained residual on ``mpc`` is
``mpc``, step for step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.policy import decode_batch
from cable_env.sim.geometry import pulleys_of, structure_matrix
from cable_env.sim.params import PlantParams

__all__ = ["TensionCommandBase"]


class TensionCommandBase:
    """``policy`` (whose ``predict`` leaves its tension command in ``last_command``, N)
    as a force law of the residual (``desired_force``, ``tension_action``)."""

    def __init__(self, policy: Any, params: PlantParams) -> None:
        self.policy = policy
        self.params = params
        self.name = policy.name
        self._pulleys = pulleys_of(params)
        self.reset(0)

    def reset(self, num_envs: int | None = None) -> None:
        self.policy.reset(num_envs)
        n = 0 if num_envs is None else int(num_envs)
        self._force = np.zeros((n, 3))
        self._command = np.zeros((n, 4))
        self._w = np.zeros((n, 3, 4))
        self._feasible = np.ones(n, dtype=bool)

    def hold(self, ended: np.ndarray) -> None:
        """The robots whose episode has ended (their actions are discarded): ``policy``
        skips their work if it can (``mpc`` skips their QPs)."""
        hold = getattr(self.policy, "hold", None)
        if callable(hold):
            hold(ended)

    def desired_force(
        self, obs: np.ndarray, episode_start: np.ndarray | None = None, info: Any = None
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """W(q) T_mpc at the measured position; advances MPC by one step."""
        _, _, o = decode_batch(self.name, obs)
        self.policy.predict(obs, True, episode_start)
        self._command = np.array(self.policy.last_command, dtype=float)
        self._w = structure_matrix(o["position"], self._pulleys)
        self._force = np.einsum("nij,nj->ni", self._w, self._command)
        return self._force, o

    def peek_force(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The last step's u and d̂, for the final observation of an episode (MPC is not
        run on a state that will never be acted on)."""
        return self._force, self.last_estimate

    def tension_action(self, position: np.ndarray, force: np.ndarray) -> np.ndarray:
        """MPC's command plus the minimum-norm tensions of ``force − u``, as actions."""
        p = self.params
        delta = np.asarray(force, dtype=float) - self._force
        if np.any(delta):
            w = self._w
            gram = np.einsum("nij,nkj->nik", w, w)
            change = np.einsum("nji,nj->ni", w, np.linalg.solve(gram, delta[..., None])[..., 0])
            raw = self._command + change
            tensions = np.clip(raw, p.tension_min, p.tension_max)
            self._feasible = (raw == tensions).all(axis=1)
        else:
            tensions = self._command
            self._feasible = np.ones(len(tensions), dtype=bool)
        span = p.tension_max - p.tension_min
        return (2.0 * (tensions - p.tension_min) / span - 1.0).astype(np.float32)

    @property
    def last_estimate(self) -> np.ndarray:
        return self.policy.last_estimate

    @property
    def last_feasible(self) -> np.ndarray:
        return np.asarray(self.policy.last_feasible, dtype=bool) & self._feasible
