"""``CableRobot-v0``: a four-cable suspended robot tracking a trajectory in wind."""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cable_env.scenarios import DEFAULT_SCENARIO, Scenario, ScenarioLike
from cable_env.sim import layout as L
from cable_env.sim.params import PlantParams
from cable_env.simulation import ScenarioPool, Simulation, info_from_row, real_actions
from cable_env.task.observation import OBS_SIZE, observation_space, observation_table
from cable_env.task.reward import TaskParams

__all__ = ["CableRobotEnv", "action_space"]

TRAIL_LENGTH = 500  # control steps of payload path drawn by render()
_OBS_SHAPE = (1, OBS_SIZE)
_OUT_SHAPE = (1, L.O_SIZE)
_FLAGS = slice(L.O_REWARD, L.O_TRUNCATED + 1)  # reward, terminated, truncated


def action_space(action_mode: str) -> spaces.Box:
    dim = 4 if action_mode == "tension" else 3
    return spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)


class CableRobotEnv(gym.Env):
    """A point-mass payload hung from four cables in a 20 m × 12 m frame, pushed by wind.

    ## Description

    Four winches at the top corners of the frame, B1 = (0, 0, H), B2 = (a, 0, H),
    B3 = (a, b, H), B4 = (0, b, H) with a = 20 m, b = 12 m, H = 10 m, pull a 5 kg payload
    along a reference trajectory while the wind field of the scenario (basic + gust +
    ramp + random, optionally Dryden or Kaimal turbulence and the IEC extreme operating
    gust) pushes it off. The plant is integrated with RK4 at 1 ms under a 10 ms control
    step; the winch tensions follow their command through a first-order lag
    (τ_a = 0.05 s). Physics and parameters: ``docs/design.md`` §1–3 and :mod:`cable_env.sim.params`.

    ## Action space

    ``action_mode="tension"`` (default): ``Box(-1, 1, (4,), float32)``, mapped linearly
    onto the winch range, T_cmd,k = T_min + (a_k + 1)/2 (T_max − T_min), with
    [T_min, T_max] = [5, 250] N; a_k = −1 is slack-limited, +1 full tension.

    ``action_mode="wrench"``: ``Box(-1, 1, (3,), float32)``, a desired cable force on the
    payload f = m_nom g e_z + s a (s = ``TaskParams.wrench_scale`` = 200 N), turned into
    tensions inside the env by the closed-form allocator (:mod:`cable_env.sim.allocation`)
    at the last measured position with the nominal plant.

    Actions outside [−1, 1] are clipped, however large. A NaN or infinite action, or one
    that is not real numbers (complex, ``None`` entries), raises ``ValueError``
    and leaves the state unchanged.

    ## Observation space

    ``Box(-high, high, (22,), float32)``; "measured" quantities carry the scenario's
    sensor noise (none by default). :func:`cable_env.task.observation.decode_observation`
    returns the fields in SI units.

    {observation_table}

    Values are clipped into the bounds, which a payload inside the frame never reaches;
    non-finite entries (only after a numerical blow-up, which also terminates) read 0.

    ## Rewards

    r = −‖q − q_d‖ / e_s − w_tv Σ_k |T_cmd,k(t) − T_cmd,k(t − dt)| / (T_max − T_min),
    minus ``failure_penalty`` on the terminating step, with e_s = 0.1 m, w_tv = 0.1 and
    failure_penalty = 100 (:class:`~cable_env.task.reward.TaskParams`). The error uses the
    true position.

    ## Starting state

    q0 = q_d(0) + the scenario's ``initial_offset``, q̇0 = q̇_d(0), unless ``options``
    give ``q0`` / ``qd0``. The winches start at the tensions that balance gravity, the
    reference acceleration and the wind at t = 0. The random wind component draws
    R ~ U(−1, 1) and φ_n ~ U(0, 2π) and the turbulence starts from its stationary law,
    all from ``self.np_random``.

    ## Episode end

    Terminated when the payload leaves the frame (x, y outside the pulley rectangle or
    z at or above the pulleys), hits the ground (z ≤ 0), strays more than
    ``TaskParams.max_error`` = 2 m from the reference, or its state becomes non-finite
    (``info["failure"]`` = 1, 2, 3, 4 respectively; 0 otherwise). Truncated after the
    scenario's ``duration`` (2000 steps for the 20 s scenarios). The env truncates
    itself, so it is registered without ``max_episode_steps``.

    ## Info

    ``q``, ``qd`` (true state), ``q_ref``, ``qd_ref``, ``tensions``
    (applied, N), ``tensions_cmd`` (N), ``wind_velocity`` (m/s), ``wind_force`` (N),
    ``wind_speed`` (V(t), m/s), ``wrench_error`` (N), ``error_m`` (‖q − q_d‖),
    ``t`` (s), ``failure`` (code above), and, with no controller involved:

    - ``reference_margin_n`` (N): the capacity margin (:mod:`cable_env.sim.capacity`) of the
      force a payload exactly on the reference would need now, W T = m q̈_d + m g e_z −
      F_w(V_w, q̇_d) for the true plant and the true wind at t: its distance from the
      edge of the wrench set {W(q_d) T : T_min ≤ T ≤ T_max} inside it; outside it,
      minus a lower bound of its distance from the set.
    - ``feasible``: ``reference_margin_n ≥ 0``, i.e. some bounded tensions could hold
      the payload on the reference at this instant; physics only.

    and the controller's own clipping, never mixed into ``feasible``:

    - ``saturated``: tension mode, some action component was outside [−1, 1] and was
      clipped; wrench mode, the same, or the allocator could not meet the requested
      force within the bounds (``wrench_error`` then says by how much). False at
      reset.

    Arrays are fresh every step.

    ## Arguments

    - ``scenario``: a registered name (default ``"paper"``), a path to a ``.toml`` file,
      a :class:`~cable_env.scenarios.Scenario`, a generator such as ``"random-gusts"``,
      or a list of these (one is drawn per episode); ``None`` is the default. See
      ``cable_env.scenario_names()``.
    - ``action_mode``: ``"tension"`` or ``"wrench"``.
    - ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"`` (matplotlib).
    - ``task``: :class:`~cable_env.task.reward.TaskParams` (reward weights, failure bound,
      wrench scale).

    ``reset(seed=..., options={"q0": [x, y, z], "qd0": [...], "scenario": ...})``;
    a scenario given in ``options`` stays selected for later resets.

    ``self.params`` is the true plant of the current episode and ``self.nominal_params``
    the plant controllers are told about (they differ in mismatch scenarios).

    ## Version history

    - v0: initial release.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(
        self,
        scenario: str | Path | ScenarioLike | list = DEFAULT_SCENARIO,
        action_mode: str = "tension",
        render_mode: str | None = None,
        task: TaskParams | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or "
                f"None, got {render_mode!r}"
            )
        self._sim = Simulation(1, ScenarioPool(scenario), action_mode, task)
        self.action_mode = action_mode
        self.render_mode = render_mode
        self.action_space = action_space(action_mode)
        self.observation_space = observation_space()
        self._action_shape = self.action_space.shape
        self._out = np.zeros((1, L.O_SIZE))
        self._renderer = None
        self._trail: deque[np.ndarray] = deque(maxlen=TRAIL_LENGTH)
        self._ref_path: np.ndarray | None = None

    # -------------------------------------------------------------------- properties
    @property
    def params(self) -> PlantParams:
        """True plant of the current episode (before the first reset: of the first entry)."""
        enc = self._sim.encoded[0]
        return enc.scenario.plant if enc is not None else self._sim.pool.entries[0].plant

    @property
    def nominal_params(self) -> PlantParams:
        """The plant controllers are told about."""
        return self._sim.nominal

    @property
    def scenario(self) -> Scenario | None:
        """The concrete scenario of the current episode (None before the first reset)."""
        enc = self._sim.encoded[0]
        return None if enc is None else enc.scenario

    @property
    def dt(self) -> float:
        """Control step, s."""
        return self._sim.dt

    @property
    def task(self) -> TaskParams:
        """Reward weights, failure bound and wrench scale."""
        return self._sim.task

    # -------------------------------------------------------------------------- API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"q0", "qd0", "scenario"}
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {sorted(unknown)}; allowed: q0, qd0, scenario"
            )
        if options.get("scenario") is not None:
            self._sim.set_pool(ScenarioPool(options["scenario"]))
        q0 = self._vector_option(options, "q0")
        qd0 = self._vector_option(options, "qd0")
        if q0 is not None:
            self._sim.check_start(q0, "q0")
        self._sim.rngs[0] = self.np_random
        obs = np.empty((1, OBS_SIZE), dtype=np.float32)
        out = np.empty((1, L.O_SIZE))
        self._sim.reset_robots(np.zeros(1, dtype=np.int64), obs, out, q0, qd0)
        self._out = out
        self._trail.clear()
        self._trail.append(out[0, L.O_Q : L.O_Q + 3].copy())
        if self.render_mode is not None:
            scenario = self.scenario
            self._ref_path = scenario.trajectory(np.linspace(0.0, scenario.duration, 400))[0]
        if self.render_mode == "human":
            self.render()
        return obs[0], info_from_row(out[0])

    @staticmethod
    def _vector_option(options: dict, name: str) -> np.ndarray | None:
        value = options.get(name)
        if value is None:
            return None
        arr = np.asarray(value, dtype=float)
        if arr.shape != (3,) or not np.isfinite(arr).all():
            raise ValueError(f"options[{name!r}] must be three finite numbers, got {value!r}")
        return arr[None, :]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        # This method runs at every step of every single-env rollout: keep it lean.
        if self._sim.encoded[0] is None:
            raise RuntimeError("call reset() before step()")
        a = real_actions(action)
        if a.shape != self._action_shape:
            raise ValueError(f"action must have shape {self._action_shape}, got {a.shape}")
        obs = np.empty(_OBS_SHAPE, dtype=np.float32)
        out = np.empty(_OUT_SHAPE)
        self._sim.step(a[None], obs, out)
        self._out = out
        o = out[0]
        reward, terminated, truncated = o[_FLAGS].tolist()
        if self.render_mode is not None:
            self._trail.append(o[L.O_Q : L.O_Q + 3].copy())
            if self.render_mode == "human":
                self.render()
        return obs[0], reward, terminated > 0.5, truncated > 0.5, info_from_row(o)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode= to make()")
            return None
        from cable_env.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(
                self.params, self.render_mode, fps=self.metadata["render_fps"]
            )
        return self._renderer.draw(self._out[0:1], np.asarray(self._trail), self._ref_path)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderer"] = None  # figures are not picklable; a copy draws its own
        return state


# The observation table of the docstring is the declaration's (cable_env.task.observation).
CableRobotEnv.__doc__ = CableRobotEnv.__doc__.replace(
    "{observation_table}", observation_table().replace("\n", "\n    ")
)
