"""``CableRobotResidual-v0``: MSMC inside, the action is a learned force residual.

The agent acts in force space. With the MSMC desired cable force u_MSMC (after its
disturbance observer) and the agent's action a_t ∈ [−1, 1]³, the force sent to the
shared tension allocator is

    u_t = u_MSMC,t + s r_t,

where s = ``ResidualConfig.scale`` (N per unit action) and r_t is the *applied*
residual: a_t itself by default, or a_t shaped by two optional stages, both reset to
zero with the episode (so a zero action is MSMC exactly):

- a first-order low-pass, r_t = β r_{t−1} + (1 − β) a_t with β = e^(−dt/τ),
  τ = ``filter_tau`` (s). It keeps the residual's bandwidth below the winches' so a
  slow winch cannot turn a fast residual into an oscillation;
- a rate limit, |r_t − r_{t−1}| ≤ ``rate_limit`` · dt per axis (action units per s).

The reward, :meth:`ResidualCore.residual_reward`, is the plant's (``CableRobot-v0``'s,
computed by :mod:`cable_env.task.reward`: −‖e‖/e_s − w_tv · tension variation) minus
``rate_weight`` · Σ_k |r_t,k − r_{t−1,k}|, a penalty on the residual's own rate, and,
with ``log_error`` = e0 > 0, minus log(1 + ‖e‖/e0) (true error): a relative error term,
because MSMC's error spans sub-millimetre (steady wind) to centimetres (reaching) and
the residual is scored by ratios to MSMC.

The observation (``ResidualConfig.observation_size`` entries, float32) is the list of
named terms :data:`OBSERVATION_TERMS`; each is present when its ``ResidualConfig``
switch is on (``history`` repeats its term that many times). The indices are those of
:data:`DEFAULT_CONFIG`, the env's default; an absent term (—) shifts the ones after it.

{observation_table}

Under MSMC the error is millimetres, hence the magnification. The previous residual is
part of the state once the residual is filtered or rate-limited (without it the agent
could not know what its action will do). History entries before the episode start
repeat the first step's values.

:class:`ResidualCore` is this arithmetic for a batch of robots; the Gymnasium env, its
native vector env, the SB3 training adapter and the evaluation policy all use it, so
every library trains and evaluates exactly the same task.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from baselines import make_policy
from cable_env.env import CableRobotEnv
from cable_env.scenarios import ScenarioLike, scenario_names
from cable_env.sim.params import PlantParams
from cable_env.task import observation as O
from cable_env.task.reward import TaskParams
from cable_env.vector_env import CableRobotVectorEnv

__all__ = [
    "DEFAULT_CONFIG",
    "DEFAULT_TASK",
    "LEGACY_CONFIG",
    "OBSERVATION_TERMS",
    "RESIDUAL_SCALE",
    "CableRobotResidualEnv",
    "CableRobotResidualVectorEnv",
    "ObservationInputs",
    "ObservationTerm",
    "ResidualConfig",
    "ResidualCore",
    "make_base",
    "observation_table",
    "residual_action_space",
]

FORCE_SCALE = 0.01  # 1/N: u_MSMC and d̂ enter the observation in units of 100 N
ERROR_GAIN = 100.0  # 1/m: the agent sees the tracking error in cm
RATE_GAIN = 10.0  # s/m: and its rate in units of 0.1 m/s
EXTRA_LIMIT = 10.0  # bound of the rescaled and the extra observation groups
FINE_ERROR_GAIN = 1000.0  # 1/m: the fine error group is in mm (MSMC tracks to < 1 mm)
FINE_RATE_GAIN = 100.0  # s/m: and its rate in cm/s
RESIDUAL_SCALE = 20.0  # N per unit of residual action: the default, and legacy models'
DEFAULT_BASE = "msmc"  # the base law of the residual: the default, and legacy models'


@dataclass(frozen=True)
class ResidualConfig:
    """How the residual is shaped, penalised and observed."""

    scale: float = RESIDUAL_SCALE  # N of force per unit of residual action
    filter_tau: float = 0.0  # s; time constant of the residual low-pass (0: none)
    rate_limit: float = 0.0  # 1/s; bound on |Δr|/dt per axis, action units (0: none)
    rate_weight: float = 0.0  # reward weight of Σ_k |r_t,k − r_{t−1,k}|
    previous_residual: bool = False  # observe r_{t−1}
    fine_error: bool = False  # also observe e in mm and ė in cm/s (clipped at ±10)
    command_lag: bool = False  # observe T_cmd(t−1) − T̃(t): the winch lag's signature
    log_error: float = 0.0  # m; e0 of the reward term −log(1 + ‖e‖/e0) (0: none)
    history: int = 0  # past (error, d̂) pairs in the observation
    history_stride: int = 1  # control steps between history entries
    # The registered policy the residual corrects: a non-privileged force law (its
    # desired force u and estimate d̂ are in the observation; the residual adds to u).
    base: str = DEFAULT_BASE

    def __post_init__(self) -> None:
        for name in ("scale", "filter_tau", "rate_limit", "rate_weight", "log_error"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"residual {name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"residual {name} must be finite and >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        if not self.scale > 0:
            raise ValueError(f"residual scale must be positive, got {self.scale!r}")
        for name in ("previous_residual", "fine_error", "command_lag"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if not isinstance(self.base, str) or not self.base:
            raise ValueError(f"residual base must be a policy name, got {self.base!r}")
        for name, low in (("history", 0), ("history_stride", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"residual {name} must be an integer >= {low}, got {value!r}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None, base: ResidualConfig | None = None):
        """A config from a mapping (YAML, env kwargs); unknown keys are errors.

        Fields not in ``values`` come from ``base``, by default :data:`DEFAULT_CONFIG`
        (as ``CableRobotResidual-v0`` reads its ``config`` keyword).
        """
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(
                f"unknown residual setting(s) {sorted(unknown)}; known: {sorted(known)}"
            )
        return cls(**{**asdict(base or DEFAULT_CONFIG), **values})

    def observation_terms(self) -> tuple[ObservationTerm, ...]:
        """The terms of :data:`OBSERVATION_TERMS` this config observes, in order."""
        return tuple(t for t in OBSERVATION_TERMS if t.width_in(self))

    @property
    def observation_size(self) -> int:
        return sum(t.width_in(self) for t in self.observation_terms())

    def observation_space(self) -> spaces.Box:
        high = np.concatenate(
            [np.full(t.width_in(self), t.bound) for t in self.observation_terms()]
        ).astype(np.float32)
        return spaces.Box(-high, high, dtype=np.float32)


# ---------------------------------------------------------------------- observation
@dataclass(frozen=True, eq=False)
class ObservationInputs:
    """What the observation terms are built from, for N robots at one control step."""

    obs: np.ndarray  # plant observations (N, 22), CableRobot-v0's layout
    force: np.ndarray  # u_MSMC (N, 3), N
    estimate: np.ndarray  # observer estimate d̂ (N, 3), N
    start: np.ndarray  # (N,) bool: the first step of an episode
    command: np.ndarray  # T_cmd of the last act() (N, 4), N; NaN before the first
    residual: np.ndarray  # r_{t−1} (N, 3), action units
    past: np.ndarray  # ring of history entries (depth, N, 6), newest last
    config: ResidualConfig


@dataclass(frozen=True, eq=False)
class ObservationTerm:
    """``width`` observation entries of ``quantity`` in ``unit``, bounded by ± ``bound``.

    ``switch`` names the :class:`ResidualConfig` field that adds the term ("" for an
    always-present term); a boolean adds it once, an integer (``history``) that many
    times. ``build`` makes its (N, width × copies) values from :class:`ObservationInputs`.
    """

    name: str
    width: int
    quantity: str
    unit: str
    bound: float
    build: Callable[[ObservationInputs], np.ndarray]
    switch: str = ""

    def copies(self, config: ResidualConfig) -> int:
        return 1 if not self.switch else int(getattr(config, self.switch))

    def width_in(self, config: ResidualConfig) -> int:
        return self.width * self.copies(config)


def _limited(x: np.ndarray) -> np.ndarray:
    return np.clip(x, -EXTRA_LIMIT, EXTRA_LIMIT)


def _plant_field(name: str) -> Callable[[ObservationInputs], np.ndarray]:
    first, width, _ = O.OBS_FIELDS[name]
    return lambda x: x.obs[:, first : first + width]


def _plant_error(x: ObservationInputs) -> np.ndarray:
    return x.obs[:, O.OBS_ERROR : O.OBS_ERROR + 3]


def _plant_error_rate(x: ObservationInputs) -> np.ndarray:
    return x.obs[:, O.OBS_ERROR_RATE : O.OBS_ERROR_RATE + 3]


def _error(x: ObservationInputs) -> np.ndarray:
    return _limited(_plant_error(x) * ERROR_GAIN)


def _estimate(x: ObservationInputs) -> np.ndarray:
    return _limited(x.estimate * FORCE_SCALE)


def _command_lag(x: ObservationInputs) -> np.ndarray:
    # A first-order winch gives T_cmd − T = τ_a Ṫ: with the tension history the agent
    # can tell a slow winch from a fast one. Before the first command: 0.
    tensions = x.obs[:, O.OBS_TENSIONS : O.OBS_TENSIONS + 4] / O.TENSION_SCALE
    command = np.where(x.start[:, None] | np.isnan(x.command), tensions, x.command)
    return _limited(command - tensions)


def history_ring(x: ObservationInputs) -> tuple[np.ndarray, np.ndarray]:
    """The history ring as the observation reads it, and this step's entry (N, 6).

    Robots at their first step have the ring filled with this step's entry: before the
    start, the history repeats the first values.
    """
    now = np.hstack([_error(x), _estimate(x)])
    past = x.past.copy()
    if x.start.any():
        past[:, x.start] = now[x.start]
    return past, now


def _history(x: ObservationInputs) -> np.ndarray:
    past, _ = history_ring(x)
    count, stride = x.config.history, x.config.history_stride
    # Entry k (k = 1 … history) is k·stride steps old; the ring's newest is 1 old.
    picks = past[-stride::-stride][:count]
    return picks.transpose(1, 0, 2).reshape(len(x.obs), -1)


def _plant_term(field: O.ObsField) -> ObservationTerm:
    unit = field.unit if field.scale == 1.0 else f"{1.0 / field.scale:g} {field.unit}"
    return ObservationTerm(
        field.name, field.width, field.quantity, unit, field.bound, _plant_field(field.name)
    )


# The residual observation, in order; sizes, bounds, the builder and the table follow.
OBSERVATION_TERMS: tuple[ObservationTerm, ...] = (
    ObservationTerm("error", 3, "tracking error e", "cm", EXTRA_LIMIT, _error),
    ObservationTerm(
        "error_rate",
        3,
        "error rate ė",
        "0.1 m/s",
        EXTRA_LIMIT,
        lambda x: _limited(_plant_error_rate(x) * RATE_GAIN),
    ),
    *(_plant_term(f) for f in O.OBSERVATION if f.name not in ("error", "error_rate")),
    ObservationTerm(
        "base_force",
        3,
        "MSMC's desired force u_MSMC",
        "100 N",
        EXTRA_LIMIT,
        lambda x: _limited(x.force * FORCE_SCALE),
    ),
    ObservationTerm("estimate", 3, "observer estimate d̂", "100 N", EXTRA_LIMIT, _estimate),
    ObservationTerm(
        "fine_error",
        3,
        "tracking error e",
        "mm",
        EXTRA_LIMIT,
        lambda x: _limited(_plant_error(x) * FINE_ERROR_GAIN),
        "fine_error",
    ),
    ObservationTerm(
        "fine_error_rate",
        3,
        "error rate ė",
        "cm/s",
        EXTRA_LIMIT,
        lambda x: _limited(_plant_error_rate(x) * FINE_RATE_GAIN),
        "fine_error",
    ),
    ObservationTerm(
        "command_lag",
        4,
        "last tension command − measured tension",
        "N",
        EXTRA_LIMIT,
        _command_lag,
        "command_lag",
    ),
    ObservationTerm(
        "previous_residual",
        3,
        "previous applied residual r_{t−1}",
        "action units",
        1.0,
        lambda x: x.residual,
        "previous_residual",
    ),
    ObservationTerm(
        "history",
        6,
        "(`error`, `estimate`) ``history_stride`` × k steps ago, k = 1 … ``history``",
        "cm, 100 N",
        EXTRA_LIMIT,
        _history,
        "history",
    ),
)


def observation_table(config: ResidualConfig | None = None) -> str:
    """The residual observation as a Markdown table, indices those of ``config``.

    ``config`` defaults to :data:`DEFAULT_CONFIG`; every term is listed, one absent in
    ``config`` with index —.
    """
    config = DEFAULT_CONFIG if config is None else config
    rows = [
        "| index | term | width | quantity | unit | bound (±) | present if |",
        "|-------|------|-------|----------|------|-----------|------------|",
    ]
    first = 0
    for t in OBSERVATION_TERMS:
        size = t.width_in(config)
        index = f"{first}–{first + size - 1}" if size else "—"
        first += size
        width = f"{t.width} × ``{t.switch}``" if t.switch == "history" else str(t.width)
        when = f"``{t.switch}``" if t.switch else "always"
        rows.append(
            f"| {index} | `{t.name}` | {width} | {t.quantity} | {t.unit} | {t.bound:g} | {when} |"
        )
    return "\n".join(rows)


# What models saved before the residual could be shaped were trained on.
LEGACY_CONFIG = ResidualConfig()

# The task ``CableRobotResidual-v0`` poses by default: the one agents/configs/ppo.yaml
# trains (see its comments for why each setting).
DEFAULT_CONFIG = ResidualConfig(
    scale=5.0,
    filter_tau=0.03,
    previous_residual=True,
    history=2,
    history_stride=5,
    fine_error=True,
    log_error=0.0002,
)
# The relative error term carries the tracking objective, so the plant's linear one is
# made negligible (1 m) and its tension-variation weight raised to matter next to it.
DEFAULT_TASK = TaskParams(error_scale=1.0, tv_weight=100.0, failure_penalty=100.0)


def residual_action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


def make_base(name: str, params: PlantParams, dt: float) -> Any:
    """The residual's base law ``name``: a registered, non-privileged force law.

    Raises:
        ValueError: an unknown name, a privileged policy (it reads the true wind, which
            a deployed residual cannot), or a policy without a force law to add to.
            ``mpc``, which optimises the tensions directly, is wrapped in
            :class:`agents.bases.TensionCommandBase`.
    """
    try:
        base = make_policy(name, params=params, dt=dt)
    except (KeyError, ValueError) as exc:
        raise ValueError(f"residual base {name!r}: {exc}") from None
    if getattr(base, "privileged", False):
        raise ValueError(
            f"residual base {name!r} is privileged (it reads the true wind or plant); a "
            "deployed residual reads observations only"
        )
    if not hasattr(base, "desired_force") and hasattr(base, "last_command"):
        from agents.bases import TensionCommandBase

        return TensionCommandBase(base, params)  # mpc: its command's force is u
    needed = ("desired_force", "tension_action", "last_estimate", "last_feasible")
    if not all(hasattr(base, attr) for attr in needed):
        raise ValueError(
            f"residual base {name!r} has no force law (desired_force, tension_action) for "
            "the residual to add to; bases: the force laws msmc, smc-dob, pd-dob, pid-dob, "
            "msmc-nodob, smc, pd, pid, ctc, and mpc"
        )
    return base


class ResidualCore:
    """MSMC plus a shaped force residual, for a batch of robots.

    Call :meth:`observe` with each new plant observation (it advances MSMC and returns
    the agent's observation), then :meth:`act` with the agent's action (it returns the
    tension action for the plant).
    """

    def __init__(self, params: PlantParams, dt: float, config: ResidualConfig) -> None:
        self.config = config
        self.scale = config.scale
        self.dt = float(dt)
        self.base = make_base(config.base, params, dt)
        self.beta = math.exp(-dt / config.filter_tau) if config.filter_tau > 0 else 0.0
        self.step_limit = config.rate_limit * dt if config.rate_limit > 0 else math.inf
        self.terms = config.observation_terms()
        self.observation_space = config.observation_space()
        self.reset(0)

    def reset(self, num_envs: int) -> None:
        self.base.reset(num_envs)
        self.num_envs = num_envs
        self.residual = np.zeros((num_envs, 3))  # r_{t−1}, action units
        self.penalty = np.zeros(num_envs)  # rate penalty of the last act()
        self._force = np.zeros((num_envs, 3))
        self._position = np.zeros((num_envs, 3))
        self._command = np.full((num_envs, 4), np.nan)  # T_cmd of the last act(), N
        depth = self.config.history * self.config.history_stride
        self._past = np.zeros((depth, num_envs, 6))  # ring of (e × 100, d̂ × 0.01), newest last

    # ------------------------------------------------------------------ observation
    def observe(self, obs: np.ndarray, episode_start: np.ndarray | None = None) -> np.ndarray:
        """Advance MSMC on ``obs`` (N, 22); the agent's observation (N, size)."""
        obs = np.asarray(obs)
        if len(obs) != self.num_envs:
            self.reset(len(obs))
            episode_start = np.ones(len(obs), dtype=bool)
        start = (
            np.zeros(len(obs), dtype=bool)
            if episode_start is None
            else np.asarray(episode_start, dtype=bool).reshape(len(obs))
        )
        force, o = self.base.desired_force(obs, start)
        self._force, self._position = force, o["position"]
        if start.any():
            self.residual[start] = 0.0
        return self._augment(obs, force, self.base.last_estimate, start, advance=True)

    def peek(self, obs: np.ndarray) -> np.ndarray:
        """The agent's observation of ``obs`` without advancing anything (final states)."""
        if hasattr(self.base, "peek_force"):  # a base too costly to copy (mpc)
            force, d_hat = self.base.peek_force(obs)
            none = np.zeros(len(obs), dtype=bool)
            return self._augment(obs, force, d_hat, none, advance=False)
        saved = copy.deepcopy(self.base.__dict__)
        try:
            force, _ = self.base.desired_force(obs)
            none = np.zeros(len(obs), dtype=bool)
            return self._augment(obs, force, self.base.last_estimate, none, advance=False)
        finally:
            self.base.__dict__.update(saved)

    def _augment(
        self,
        obs: np.ndarray,
        force: np.ndarray,
        d_hat: np.ndarray,
        start: np.ndarray,
        advance: bool,
    ) -> np.ndarray:
        """The agent's observation: :attr:`terms`, each built and written in turn."""
        x = ObservationInputs(
            obs, force, d_hat, start, self._command, self.residual, self._past, self.config
        )
        aug = np.empty((len(obs), self.observation_space.shape[0]), dtype=np.float32)
        col = 0
        for term in self.terms:
            width = term.width_in(self.config)
            aug[:, col : col + width] = term.build(x)
            col += width
        if advance and self.config.history:
            past, now = history_ring(x)
            self._past = np.concatenate([past[1:], now[None]], axis=0)
        return aug

    # ----------------------------------------------------------------------- action
    def reward_terms(self, error_m: np.ndarray) -> np.ndarray:
        """What the residual task subtracts from the plant's reward, (N,).

        The rate penalty of the last :meth:`act`, and −log(1 + ‖e‖/e0) when ``log_error``
        is set: equal *relative* error reductions then earn equal reward whether MSMC
        tracks to 0.3 mm or to 3 cm, as the geometric-mean ratio scores them.
        """
        terms = self.penalty
        if self.config.log_error > 0:
            terms = terms + np.log1p(np.asarray(error_m, dtype=float) / self.config.log_error)
        return terms

    def residual_reward(
        self,
        plant_reward: np.ndarray,
        error_m: np.ndarray,
        restarting: np.ndarray | None = None,
    ) -> np.ndarray:
        """The residual task's reward (N,) from the plant's (:mod:`cable_env.task.reward`).

        The plant's reward minus :meth:`reward_terms` of the true error ``error_m`` (m);
        robots ``restarting`` (an autoreset step, their action unused) keep the plant's.
        """
        terms = self.reward_terms(error_m)
        if restarting is not None:
            terms = np.where(restarting, 0.0, terms)
        return plant_reward - terms

    def act(self, action: np.ndarray) -> np.ndarray:
        """Tension actions (N, 4) for agent actions (N, 3) on the last observed step.

        Updates the applied residual and :attr:`penalty` (the rate term of the reward).
        """
        a = np.clip(np.asarray(action, dtype=float).reshape(-1, 3), -1.0, 1.0)
        previous = self.residual
        r = self.beta * previous + (1.0 - self.beta) * a if self.beta > 0 else a
        if math.isfinite(self.step_limit):
            r = previous + np.clip(r - previous, -self.step_limit, self.step_limit)
        self.penalty = self.config.rate_weight * np.abs(r - previous).sum(axis=1)
        self.residual = r
        action = self.base.tension_action(self._position, self._force + self.scale * r)
        p = self.base.params
        self._command = p.tension_min + 0.5 * (action + 1.0) * (p.tension_max - p.tension_min)
        return action

    @property
    def last_feasible(self) -> np.ndarray:
        return self.base.last_feasible

    @property
    def base_force(self) -> np.ndarray:
        """u_MSMC of the last observed step, (N, 3) N."""
        return self._force


def _config(config: ResidualConfig | Mapping[str, Any] | None) -> ResidualConfig:
    if config is None:
        return DEFAULT_CONFIG
    if isinstance(config, ResidualConfig):
        return config
    return ResidualConfig.from_mapping(config, DEFAULT_CONFIG)


def _task(task: TaskParams | Mapping[str, Any] | None) -> TaskParams | None:
    if task is None:
        return DEFAULT_TASK
    if isinstance(task, TaskParams):
        return task
    return TaskParams(**dict(task))


def _scenario(scenario: Any) -> Any:
    return scenario_names("train") if scenario == "train" else scenario


class CableRobotResidualEnv(gym.Env):
    """``CableRobot-v0`` with MSMC inside: the agent's action is a force residual.

    ## Description

    The plant, wind, scenarios, termination and truncation are ``CableRobot-v0``'s
    (tension mode). At every control step MSMC with its disturbance observer computes
    u_MSMC from the plant observation; the agent's action a adds s · r (r = a, or a
    low-passed and rate-limited, see :mod:`agents.residual_env`) and the sum goes to
    the closed-form tension allocator at the measured position.

    ## Action space

    ``Box(-1, 1, (3,), float32)``: the residual force in units of s = ``scale`` N per
    axis (x, y, z). Actions outside [−1, 1] are clipped.

    ## Observation space

    ``Box(-high, high, (config.observation_size,), float32)``, the terms of
    ``config.observation_terms()`` (:data:`OBSERVATION_TERMS`; the table is in the module
    docstring): the plant observation with the error magnified, u_MSMC, d̂, optionally
    the error in finer units, the winch lag, the previous applied residual and a short
    history of error and d̂.

    ## Rewards

    The plant's reward (−‖e‖/e_s − w_tv Σ_k |ΔT_cmd,k|/(T_max − T_min), minus the
    failure penalty) minus ``rate_weight`` Σ_k |r_t,k − r_{t−1,k}| and, with
    ``log_error`` = e0 > 0, minus log(1 + ‖e‖/e0).

    ## Starting state

    The plant's; MSMC, its observer, the residual filter and the history restart.

    ## Episode end

    The plant's: terminated on failure (``info["failure"]`` > 0), truncated at the
    scenario's end.

    ## Info

    The plant's keys plus ``base_force`` (u_MSMC, N) and ``residual_force`` (s r, N).

    ## Arguments

    - ``scenario``: as ``CableRobot-v0``, or ``"train"`` (default: the train split,
      one scenario drawn per episode).
    - ``config``: :class:`ResidualConfig`, or a mapping of fields that override
      :data:`DEFAULT_CONFIG` (the task agents/configs/ppo.yaml trains).
    - ``task``: :class:`~cable_env.sim.params.TaskParams` or a mapping of its fields
      (default :data:`DEFAULT_TASK`).

    ## Version history

    - v0: initial release.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(
        self,
        scenario: str | Path | ScenarioLike | list = "train",
        config: ResidualConfig | Mapping[str, Any] | None = None,
        task: TaskParams | Mapping[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.config = _config(config)
        self.plant = CableRobotEnv(_scenario(scenario), render_mode=render_mode, task=_task(task))
        self.render_mode = render_mode
        self.core = ResidualCore(self.plant.nominal_params, self.plant.dt, self.config)
        self.action_space = residual_action_space()
        self.observation_space = self.core.observation_space

    @property
    def nominal_params(self) -> PlantParams:
        return self.plant.nominal_params

    @property
    def dt(self) -> float:
        return self.plant.dt

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        obs, info = self.plant.reset(seed=seed, options=options)
        self.core.reset(1)
        aug = self.core.observe(obs[None], np.ones(1, dtype=bool))
        return aug[0], self._info(info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError("action contains NaN or inf; actions must be finite")
        tension = self.core.act(a[None])
        obs, reward, terminated, truncated, info = self.plant.step(tension[0])
        reward = float(
            self.core.residual_reward(np.array([reward]), np.array([info["error_m"]]))[0]
        )
        residual = self.core.residual[0] * self.core.scale
        aug = self.core.observe(obs[None])
        return aug[0], reward, terminated, truncated, self._info(info, residual)

    def _info(self, info: dict, residual: np.ndarray | None = None) -> dict:
        info["base_force"] = self.core.base_force[0].copy()
        info["residual_force"] = np.zeros(3) if residual is None else residual
        return info

    def render(self) -> np.ndarray | None:
        return self.plant.render()

    def close(self) -> None:
        self.plant.close()


class CableRobotResidualVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`CableRobotResidualEnv` in one native vector env.

    Robot i behaves exactly like a single env seeded with ``seed + i``. Autoreset as
    :class:`~cable_env.vector_env.CableRobotVectorEnv`: ``NEXT_STEP`` (default) or
    ``SAME_STEP`` (the final observation, already in the agent's layout, is in
    ``info["final_obs"]``). Info values are arrays with a leading robot axis.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 100,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | Path | ScenarioLike | list = "train",
        config: ResidualConfig | Mapping[str, Any] | None = None,
        task: TaskParams | Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ) -> None:
        mode = AutoresetMode(autoreset_mode)
        if mode == AutoresetMode.DISABLED:
            raise ValueError("the residual vector env autoresets: use next-step or same-step")
        self.config = _config(config)
        self.plant = CableRobotVectorEnv(
            num_envs,
            scenario=_scenario(scenario),
            task=_task(task),
            render_mode=render_mode,
            autoreset_mode=mode,
        )
        self.num_envs = self.plant.num_envs
        self.render_mode = render_mode
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.core = ResidualCore(self.plant.nominal_params, self.plant.dt, self.config)
        self.single_action_space = residual_action_space()
        self.single_observation_space = self.core.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._done = np.zeros(self.num_envs, dtype=bool)

    @property
    def nominal_params(self) -> PlantParams:
        return self.plant.nominal_params

    @property
    def dt(self) -> float:
        return self.plant.dt

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        if options and "reset_mask" in options:
            raise ValueError("reset_mask is not supported: the residual vector env autoresets")
        obs, info = self.plant.reset(seed=seed, options=options)
        self.core.reset(self.num_envs)
        self._done[:] = False
        aug = self.core.observe(obs, np.ones(self.num_envs, dtype=bool))
        return aug, self._info(info, np.zeros((self.num_envs, 3)))

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError("action contains NaN or inf; actions must be finite")
        restarting = self._done  # NEXT_STEP: these robots reset now, their action unused
        tension = self.core.act(a)
        obs, rewards, terminated, truncated, info = self.plant.step(tension)
        done = terminated | truncated
        error = info["error_m"]
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            error = np.where(done, info["final_info"]["error_m"], error)  # the ending state
        rewards = self.core.residual_reward(rewards, error, restarting)
        residual = np.where(restarting[:, None], 0.0, self.core.residual * self.core.scale)
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            if done.any():
                info["final_obs"] = self.core.peek(info["final_obs"])
            start = done
        else:
            start = restarting
            self._done = done
        aug = self.core.observe(obs, start)
        return aug, rewards, terminated, truncated, self._info(info, residual)

    def _info(self, info: dict, residual: np.ndarray) -> dict:
        info["base_force"] = self.core.base_force.copy()
        info["residual_force"] = residual
        return info

    def render(self) -> np.ndarray | None:
        return self.plant.render()

    def close_extras(self, **kwargs: Any) -> None:
        self.plant.close()


__doc__ = __doc__.replace("{observation_table}", observation_table())
