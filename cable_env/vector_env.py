"""Native vector environment: N robots stepped by one compiled call per control step."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from cable_env.env import action_space
from cable_env.scenarios import DEFAULT_SCENARIO, Scenario, ScenarioLike
from cable_env.sim import layout as L
from cable_env.sim.params import PlantParams
from cable_env.simulation import ScenarioPool, Simulation, info_from_rows, real_actions
from cable_env.task.observation import OBS_SIZE, observation_space
from cable_env.task.reward import TaskParams

__all__ = ["CableRobotVectorEnv"]


class CableRobotVectorEnv(VectorEnv):
    """``num_envs`` independent copies of :class:`~cable_env.env.CableRobotEnv`.

    Same spaces (batched), reward, termination and info keys as the single env (info
    values are arrays with a leading robot axis, without ``_key`` masks: every robot
    reports every key). Robot i behaves exactly like a single env seeded with
    ``seed + i`` (or ``seed[i]`` for a list), step by step.

    Info: the single env's keys (its docstring's Info section), each batched:
    ``reference_margin_n`` (N,) float, N, the capacity margin of the force the reference
    needs in the true wind; ``feasible`` (N,) bool, that margin ≥ 0 (physics only);
    ``saturated`` (N,) bool, the robot's action was clipped (or, in wrench mode, its
    force could not be allocated within the bounds).

    Autoreset (``autoreset_mode``):

    - ``NEXT_STEP`` (default, as Gymnasium's own vector envs): the step after a robot's
      episode ends resets it, ignores its action and returns its first observation with
      reward 0 and both flags False.
    - ``SAME_STEP``: the ending step resets the robot at once and returns the new first
      observation; the last one is in ``info["final_obs"]`` (N, 22) and its info in
      ``info["final_info"]``, with masks ``info["_final_obs"]``, ``info["_final_info"]``.
    - ``DISABLED``: nothing resets by itself; ``reset(options={"reset_mask": mask})``
      resets the masked robots.

    Scenarios: ``scenario`` is one scenario (or generator) for every robot, or a list of
    them from which each robot draws one per episode with its own generator. With
    ``per_robot_scenarios=True`` the list holds ``num_envs`` scenarios and robot i always
    runs the i-th: nothing is drawn for the pick, so robot i equals a single env of
    scenario i seeded alike (the evaluator runs many scenarios in one env this way). The
    scenarios of one env share the nominal plant, the control step and the substeps.

    Reset options: ``q0`` / ``qd0`` as (3,) or (N, 3), checked against the frame of each
    robot's scenario; ``scenario`` (stays selected; in a per-robot env again a list of
    ``num_envs``, robot i the i-th); ``reset_mask`` (N,) bool.

    Args:
        num_envs: number of robots N.
        scenario: a name, ``.toml`` path, scenario or generator, or a list of these.
        action_mode: ``"tension"`` or ``"wrench"`` (as the single env).
        render_mode: ``"rgb_array"`` (robot 0) or None.
        task: reward weights, failure bound and wrench scale.
        autoreset_mode: see Autoreset above.
        per_robot_scenarios: with a list of ``num_envs`` scenarios, robot i always runs
            the i-th; a list of any other length is refused.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 100,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | Path | ScenarioLike | list = DEFAULT_SCENARIO,
        action_mode: str = "tension",
        render_mode: str | None = None,
        task: TaskParams | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        per_robot_scenarios: bool = False,
    ) -> None:
        pool = ScenarioPool(scenario, per_robot=per_robot_scenarios)
        self._sim = Simulation(num_envs, pool, action_mode, task)
        self.num_envs = self._sim.n
        self.action_mode = action_mode
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.single_action_space = action_space(action_mode)
        self.single_observation_space = observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._action_shape = (self.num_envs, self.single_action_space.shape[0])
        self._obs = np.zeros((self.num_envs, OBS_SIZE), dtype=np.float32)
        self._out = np.zeros((self.num_envs, L.O_SIZE))
        self._done = np.zeros(self.num_envs, dtype=bool)
        self._renderer = None

    # -------------------------------------------------------------------- properties
    @property
    def params(self) -> tuple[PlantParams, ...]:
        """True plant of each robot's current episode."""
        pool = self._sim.pool
        return tuple(
            pool.entry(i).plant if e is None else e.scenario.plant
            for i, e in enumerate(self._sim.encoded)
        )

    @property
    def nominal_params(self) -> PlantParams:
        """The plant controllers are told about (shared by all robots)."""
        return self._sim.nominal

    @property
    def scenarios(self) -> tuple[Scenario | None, ...]:
        """The concrete scenario of each robot's current episode."""
        return tuple(None if e is None else e.scenario for e in self._sim.encoded)

    @property
    def dt(self) -> float:
        """Control step, s."""
        return self._sim.dt

    @property
    def task(self) -> TaskParams:
        """Reward weights, failure bound and wrench scale."""
        return self._sim.task

    # -------------------------------------------------------------------------- API
    def _rows_option(self, options: dict, name: str, idx: np.ndarray) -> np.ndarray | None:
        value = options.get(name)
        if value is None:
            return None
        arr = np.asarray(value, dtype=float)
        if arr.shape == (3,):
            arr = np.broadcast_to(arr, (self.num_envs, 3))
        if arr.shape != (self.num_envs, 3) or not np.isfinite(arr).all():
            raise ValueError(
                f"options[{name!r}] must be finite with shape (3,) or ({self.num_envs}, 3), "
                f"got shape {arr.shape}"
            )
        return np.ascontiguousarray(arr[idx])

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        options = dict(options or {})
        unknown = set(options) - {"q0", "qd0", "scenario", "reset_mask"}
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {sorted(unknown)}; allowed: q0, qd0, scenario, reset_mask"
            )
        n = self.num_envs
        mask = options.get("reset_mask")
        if mask is None:
            mask = np.ones(n, dtype=bool)
        mask = np.asarray(mask)
        if mask.shape != (n,) or mask.dtype != np.bool_:
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},)")
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed list must have {n} entries, got {len(seeds)}")
        idx = np.flatnonzero(mask)
        q0 = self._rows_option(options, "q0", idx)
        qd0 = self._rows_option(options, "qd0", idx)
        pool = None
        if options.get("scenario") is not None:
            pool = ScenarioPool(options["scenario"], per_robot=self._sim.pool.per_robot)
            pool.check_robots(n)
        if q0 is not None:  # against the frames of the scenarios the episodes will run
            self._sim.check_start(q0, "q0", idx, pool)
        if pool is not None:
            self._sim.set_pool(pool)
        for i in idx:
            if seeds[i] is not None or self._sim.rngs[i] is None:
                self._sim.rngs[i], _ = seeding.np_random(seeds[i])
        obs, out = self._obs.copy(), self._out.copy()
        self._sim.reset_robots(idx, obs, out, q0, qd0)
        self._obs, self._out = obs, out
        self._done[idx] = False
        return obs, info_from_rows(out)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        if self._sim.encoded[0] is None:
            raise RuntimeError("call reset() before step()")
        a = real_actions(actions)
        if a.shape != self._action_shape:
            raise ValueError(f"actions must have shape {self._action_shape}, got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError("action contains NaN or inf; actions must be finite")
        obs = np.empty((self.num_envs, OBS_SIZE), dtype=np.float32)
        out = np.empty((self.num_envs, L.O_SIZE))
        sim = self._sim
        restarting = None
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and self._done.any():
            restarting = np.flatnonzero(self._done)
            sim.reset_robots(restarting, obs, out)
            sim.ints[restarting, L.I_ACTIVE] = 0
        try:
            sim.step(a, obs, out)
        finally:
            if restarting is not None:
                sim.ints[restarting, L.I_ACTIVE] = 1
        terminated = out[:, L.O_TERMINATED] > 0.5
        truncated = out[:, L.O_TRUNCATED] > 0.5
        rewards = out[:, L.O_REWARD].copy()
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            final = {
                "final_obs": obs.copy(),
                "_final_obs": done.copy(),
                "final_info": info_from_rows(out.copy()),
                "_final_info": done.copy(),
            }
            sim.reset_robots(np.flatnonzero(done), obs, out)
            info = {**info_from_rows(out), **final}
            done = np.zeros_like(done)
        else:
            info = info_from_rows(out)
        self._obs, self._out, self._done = obs, out, done
        return obs, rewards, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        from cable_env.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.params[0], "rgb_array")
        return self._renderer.draw(self._out, self._out[:1, L.O_Q : L.O_Q + 3], None)

    def close_extras(self, **kwargs: Any) -> None:
        self._renderer = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state
