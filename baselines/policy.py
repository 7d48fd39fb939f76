"""The policy protocol shared by classical controllers and learned agents.

Every policy is batched over N robots and deterministic when asked:

- ``reset(num_envs=None)`` clears internal state (observer, integrators, modes);
- ``predict(obs, deterministic=True, episode_start=None, info=None)`` maps observations
  (N, 22) or (22,) to tension actions (N, 4) or (4,) of ``CableRobot-v0`` in tension mode.
  ``episode_start`` (N,) bool marks robots whose observation is the first of an episode,
  so stateful controllers restart them (as for SB3's recurrent policies).
  ``info`` is read only by policies with ``privileged = True`` (``oracle``,
  ``mpc-oracle``); every other policy sees the observation alone, never the true wind
  or state.
- optionally ``prepare(scenario, seeds, plants)``: called by the evaluator after the
  environment's reset and before the first step, with the scenario (one for every robot,
  or a list of one per robot when the evaluator batches scenarios), each robot's seed and
  each robot's true plant (a tuple of :class:`~cable_env.sim.params.PlantParams`). Only
  privileged references use it (the true plant, the wind preview); the observation-only
  policies do not define it.
- optionally ``hold(ended)``: called by the evaluator before each ``predict`` with the
  robots (N,) bool whose episode has ended. Their actions are discarded, so a policy
  may skip their work until their next episode start (``mpc`` skips their QPs).

Robots are independent: a robot's action depends on its own observations only, since
the evaluator runs many scenarios in one batch (and feeds a robot whose episode has
ended its last observation until the batch ends).

Observer policies start each episode from d̂₀ = m q̈_d(0) + G − W(q₀) T₀ (nominal model,
measured tensions), not from zero: an episode starts with the payload in the motion the
reference asks for under measured tensions, so the disturbance is known at once.

:class:`ForceController` is the shared machinery of the classical controllers: each
subclass computes a desired cable force u (the force W T the cables should exert on the
payload), optionally minus a disturbance estimate, and the closed-form tension
distribution of :mod:`cable_env.sim.allocation` turns u into tensions.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from baselines.observer import DisturbanceObserver
from cable_env.sim.allocation import distribute_tensions
from cable_env.sim.params import PlantParams
from cable_env.task.observation import decode_observation

__all__ = ["DISTURBANCE_MODES", "ForceController", "Policy"]


@runtime_checkable
class Policy(Protocol):
    """What the evaluator needs of any policy."""

    name: str
    privileged: bool

    def reset(self, num_envs: int | None = None) -> None: ...

    def predict(
        self,
        obs: np.ndarray,
        deterministic: bool = True,
        episode_start: np.ndarray | None = None,
        info: dict[str, Any] | None = None,
    ) -> np.ndarray: ...


DISTURBANCE_MODES = ("none", "observer", "true")


def as_gain(value: float | np.ndarray, name: str) -> np.ndarray:
    """A gain as an array broadcastable against (N, 3): scalar, or one value per robot."""
    arr = np.asarray(value, dtype=float)
    if not np.isfinite(arr).all():
        raise ValueError(f"gain {name} must be finite, got {value!r}")
    return arr if arr.ndim == 0 else arr.reshape(-1, 1)


def decode_batch(name: str, obs: np.ndarray) -> tuple[np.ndarray, bool, dict[str, np.ndarray]]:
    """One observation (22,) or a batch (N, 22) as (batch, was_single, decoded fields).

    The decoder checks shape and finiteness; its error is prefixed with the policy's name.
    """
    obs = np.asarray(obs)
    single = obs.ndim == 1
    batch = obs[None] if single else obs
    try:
        return batch, single, decode_observation(batch)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None


def require_info(name: str, info: dict[str, Any] | None, keys: Sequence[str]) -> None:
    """Refuse a privileged ``predict`` that was not handed the env's info (or lacks keys)."""
    if info is None or any(k not in info for k in keys):
        raise ValueError(f"{name} is privileged: pass the env's info to predict()")


def privileged_wind_force(name: str, info: dict[str, Any] | None, n: int) -> np.ndarray:
    """The true wind force of ``info``, (N, 3), N (the ``"true"`` disturbance mode)."""
    require_info(name, info, ("wind_force",))
    return np.asarray(info["wind_force"], dtype=float).reshape(n, 3)


class ForceController:
    """Base of the classical controllers: decode, estimate, allocate, map to actions.

    Args:
        params: the nominal plant (``env.unwrapped.nominal_params``).
        dt: control step, s.
        disturbance: ``"none"``, ``"observer"`` (subtract the NDOB estimate d̂) or
            ``"true"`` (subtract the true wind force from ``info``: privileged).
        observer_bandwidth: c of the observer, rad/s.
    """

    name = "force-controller"

    def __init__(
        self,
        params: PlantParams,
        dt: float,
        disturbance: str = "none",
        observer_bandwidth: float = 15.0,
    ) -> None:
        if disturbance not in DISTURBANCE_MODES:
            raise ValueError(f"disturbance must be one of {DISTURBANCE_MODES}")
        self.params = params
        self.dt = dt
        self.disturbance = disturbance
        self.privileged = disturbance == "true"
        self.mass = params.mass
        self.gravity_force = np.array([0.0, 0.0, params.mass * params.gravity])
        self.observer = (
            DisturbanceObserver(params, dt, observer_bandwidth)
            if disturbance == "observer"
            else None
        )
        self.num_envs = 0
        self.last_force = np.zeros((0, 3))  # u of the last call (after −d̂), N
        self.last_estimate = np.zeros((0, 3))  # d̂ of the last call, N
        self.last_feasible = np.zeros(0, dtype=bool)
        self._fresh = np.zeros(0, dtype=bool)

    # -------------------------------------------------------------- per-law hooks
    def init_state(self, num_envs: int) -> None:
        """Allocate the law's per-robot state (integrators, modes)."""

    def restart(self, mask: np.ndarray, o: dict[str, np.ndarray]) -> None:
        """Restart the law's state of robots in ``mask`` at observation ``o``."""

    def force(self, o: dict[str, np.ndarray]) -> np.ndarray:
        """Desired cable force u (N, 3), N, before the disturbance estimate is removed."""
        raise NotImplementedError

    # ----------------------------------------------------------------- protocol
    def reset(self, num_envs: int | None = None) -> None:
        if num_envs is not None:
            self.num_envs = int(num_envs)
        n = self.num_envs
        self.init_state(n)
        if self.observer is not None:
            self.observer.reset(n)
        self._fresh = np.ones(n, dtype=bool)

    def desired_force(
        self,
        obs: np.ndarray,
        episode_start: np.ndarray | None = None,
        info: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """u − d̂ for a batch (N, 22) of observations, and the decoded observation.

        Advances the controller's state (observer, integrators, modes) by one step.
        """
        obs, _, o = decode_batch(self.name, obs)
        n = len(obs)
        if n != self.num_envs:
            self.reset(n)
        start = self._fresh.copy()
        if episode_start is not None:
            start |= np.asarray(episode_start, dtype=bool).reshape(n)
        if start.any():
            self.restart(start, o)
            if self.observer is not None:
                d0 = self.observer.initial_estimate(
                    o["position"], o["tensions"], o["ref_acceleration"]
                )
                self.observer.restart(start, o["velocity"], d0)
            self._fresh[start] = False
        u = self.force(o)
        if self.observer is not None:
            d_hat = self.observer.estimate(o["velocity"])
            self.observer.update(o["position"], o["velocity"], o["tensions"])
        elif self.privileged:
            d_hat = privileged_wind_force(self.name, info, n)
        else:
            d_hat = np.zeros((n, 3))
        self.last_estimate = d_hat
        return u - d_hat, o

    def tension_action(self, position: np.ndarray, force: np.ndarray) -> np.ndarray:
        """Allocate ``force`` at ``position`` and map the tensions to actions in [−1, 1]."""
        alloc = distribute_tensions(position, force, self.params)
        self.last_force, self.last_feasible = force, alloc.feasible
        p = self.params
        action = 2.0 * (alloc.tensions - p.tension_min) / (p.tension_max - p.tension_min) - 1.0
        return action.astype(np.float32)

    def predict(
        self,
        obs: np.ndarray,
        deterministic: bool = True,
        episode_start: np.ndarray | None = None,
        info: dict[str, Any] | None = None,
    ) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.ndim == 1
        force, o = self.desired_force(obs[None] if single else obs, episode_start, info)
        action = self.tension_action(o["position"], force)
        return action[0] if single else action
