"""Residual reinforcement learning on top of MSMC (``DESIGN.md`` §11).

The agent acts in force space: with the MSMC desired cable force u_MSMC (after its
disturbance observer) and an agent action a ∈ [−1, 1]³, the force sent to the shared
tension allocator is

    u = u_MSMC + s a,    s = ``residual_scale`` (default 20 N per unit action).

The agent observes the environment's 22 observations, with the tracking error in cm and
its rate in 0.1 m/s (clipped to ±10) because under MSMC they are millimetres, plus
u_MSMC / 100 N and the observer's estimate d̂ / 100 N (28 in all). Its network's last
layer starts at zero, so an untrained agent outputs a = 0 and *is* MSMC, step for step.

:class:`ResidualCore` is that arithmetic, shared by the training environment
(:class:`ResidualVecEnv`, a Stable-Baselines3 ``VecEnv`` over the native vector env) and
the evaluation policy (:class:`ResidualPolicy`), so training and evaluation run the same
code path.
"""

from __future__ import annotations

import copy
import json
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from baselines import make_policy
from cable_env import layout as L
from cable_env.env import observation_space
from cable_env.params import PlantParams, TaskParams
from cable_env.vector_env import CableRobotVectorEnv

__all__ = [
    "FORCE_SCALE",
    "RESIDUAL_SCALE",
    "ResidualCore",
    "ResidualPolicy",
    "ResidualVecEnv",
    "load_residual_policy",
    "zero_last_layer",
]

RESIDUAL_SCALE = 20.0  # N of force per unit of residual action
FORCE_SCALE = 0.01  # 1/N: u_MSMC and d̂ enter the observation in units of 100 N
ERROR_GAIN = 100.0  # 1/m: the agent sees the tracking error in cm
RATE_GAIN = 10.0  # s/m: and its rate in units of 0.1 m/s
EXTRA_LIMIT = 10.0  # bound of the rescaled and the extra observation groups
AGENT_OBS_SIZE = L.OBS_SIZE + 6


def residual_observation_space() -> spaces.Box:
    high = observation_space().high.copy()
    high[L.OBS_ERR : L.OBS_ERR_RATE + 3] = EXTRA_LIMIT
    high = np.concatenate([high, np.full(6, EXTRA_LIMIT, dtype=np.float32)])
    return spaces.Box(-high, high, dtype=np.float32)


def residual_action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


class ResidualCore:
    """MSMC plus a learned force residual, for a batch of robots."""

    def __init__(self, params: PlantParams, dt: float, scale: float = RESIDUAL_SCALE) -> None:
        if not scale > 0:
            raise ValueError(f"residual scale must be positive, got {scale!r}")
        self.base = make_policy("msmc", params=params, dt=dt)
        self.scale = float(scale)
        self._force = np.zeros((0, 3))
        self._position = np.zeros((0, 3))

    def reset(self, num_envs: int) -> None:
        self.base.reset(num_envs)

    def observe(self, obs: np.ndarray, episode_start: np.ndarray | None = None) -> np.ndarray:
        """Advance MSMC on ``obs`` (N, 22) and return the agent's observation (N, 28)."""
        force, o = self.base.desired_force(obs, episode_start)
        self._force, self._position = force, o["position"]
        return self._augment(obs, force, self.base.last_estimate)

    def peek(self, obs: np.ndarray) -> np.ndarray:
        """The agent's observation of ``obs`` without advancing MSMC (terminal states)."""
        saved = copy.deepcopy(self.base.__dict__)
        try:
            force, _ = self.base.desired_force(obs)
            return self._augment(obs, force, self.base.last_estimate)
        finally:
            self.base.__dict__.update(saved)

    @staticmethod
    def _augment(obs: np.ndarray, force: np.ndarray, d_hat: np.ndarray) -> np.ndarray:
        aug = np.empty((len(obs), AGENT_OBS_SIZE), dtype=np.float32)
        aug[:, : L.OBS_SIZE] = obs
        # Under MSMC the tracking error is millimetres: magnify it so the network sees it.
        aug[:, L.OBS_ERR : L.OBS_ERR + 3] = np.clip(
            obs[:, L.OBS_ERR : L.OBS_ERR + 3] * ERROR_GAIN, -EXTRA_LIMIT, EXTRA_LIMIT
        )
        aug[:, L.OBS_ERR_RATE : L.OBS_ERR_RATE + 3] = np.clip(
            obs[:, L.OBS_ERR_RATE : L.OBS_ERR_RATE + 3] * RATE_GAIN, -EXTRA_LIMIT, EXTRA_LIMIT
        )
        aug[:, L.OBS_SIZE :] = np.clip(
            np.hstack([force, d_hat]) * FORCE_SCALE, -EXTRA_LIMIT, EXTRA_LIMIT
        )
        return aug

    def act(self, residual: np.ndarray) -> np.ndarray:
        """Tension actions (N, 4) for residuals (N, 3) on the last observed step."""
        a = np.clip(np.asarray(residual, dtype=float).reshape(-1, 3), -1.0, 1.0)
        return self.base.tension_action(self._position, self._force + self.scale * a)

    @property
    def last_feasible(self) -> np.ndarray:
        return self.base.last_feasible

    @property
    def base_force(self) -> np.ndarray:
        """u_MSMC of the last observed step, (N, 3) N."""
        return self._force


class ResidualVecEnv(VecEnv):
    """Stable-Baselines3 vector env of the residual task over ``CableRobotVectorEnv``.

    Robots reset in the same step as their episode ends (SB3's convention); the last
    observation of an episode is in ``infos[i]["terminal_observation"]`` and truncation
    at the scenario's end is flagged by ``infos[i]["TimeLimit.truncated"]``.
    """

    def __init__(
        self,
        num_envs: int,
        scenario: str | Sequence[str] = "train",
        residual_scale: float = RESIDUAL_SCALE,
        task: TaskParams | None = None,
    ) -> None:
        from cable_env.scenarios import scenario_names

        spec = scenario_names("train") if scenario == "train" else scenario
        self.venv = CableRobotVectorEnv(
            num_envs, scenario=spec, task=task, autoreset_mode=AutoresetMode.SAME_STEP
        )
        self.core = ResidualCore(self.venv.nominal_params, self.venv.dt, residual_scale)
        self.render_mode = None
        self.env_time = 0.0  # seconds in step_wait: simulation, MSMC and allocation
        self._actions = np.zeros((num_envs, 3))
        super().__init__(num_envs, residual_observation_space(), residual_action_space())

    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, _ = self.venv.reset(seed=seeds)
        self._reset_seeds()
        self.core.reset(self.num_envs)
        return self.core.observe(obs, np.ones(self.num_envs, dtype=bool))

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        t0 = time.perf_counter()
        tension = self.core.act(self._actions)
        obs, rewards, terminated, truncated, info = self.venv.step(tension)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            final = np.where(done[:, None], info["final_obs"], obs)
            terminal = self.core.peek(final)
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = terminal[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        aug = self.core.observe(obs, episode_start=done)
        self.env_time += time.perf_counter() - t0
        return aug, rewards.astype(np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        raise AttributeError(f"ResidualVecEnv has no per-env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


def zero_last_layer(model: Any, log_std: float = -1.5) -> None:
    """Make an SB3 SAC/TD3/PPO policy output exactly zero: the agent starts as MSMC.

    SAC's log-std head gets zero weights and bias ``log_std`` (exploration std e^-1.5 ≈
    0.22 of the action range) instead of SB3's default of about 1.
    """
    import torch
    from stable_baselines3 import PPO, SAC, TD3

    with torch.no_grad():
        if isinstance(model, SAC):
            for layer in (model.actor.mu, model.actor.log_std):
                layer.weight.zero_()
                layer.bias.zero_()
            model.actor.log_std.bias.fill_(log_std)
        elif isinstance(model, TD3):
            for actor in (model.actor, model.actor_target):
                last = [m for m in actor.mu if isinstance(m, torch.nn.Linear)][-1]
                last.weight.zero_()
                last.bias.zero_()
        elif isinstance(model, PPO):
            model.policy.action_net.weight.zero_()
            model.policy.action_net.bias.zero_()
        else:
            raise TypeError(f"unsupported model type {type(model).__name__}")


class ResidualPolicy:
    """Evaluation policy of a trained residual agent (the shared policy protocol)."""

    privileged = False

    def __init__(
        self, model: Any, params: PlantParams, dt: float, scale: float, name: str = "residual"
    ) -> None:
        self.model = model
        self.core = ResidualCore(params, dt, scale)
        self.name = name
        self.num_envs = 0

    def reset(self, num_envs: int | None = None) -> None:
        if num_envs is not None:
            self.num_envs = int(num_envs)
        self.core.reset(self.num_envs)

    @property
    def last_feasible(self) -> np.ndarray:
        return self.core.last_feasible

    def predict(self, obs, deterministic=True, episode_start=None, info=None) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if len(batch) != self.num_envs:
            self.reset(len(batch))
        aug = self.core.observe(batch, episode_start)
        residual, _ = self.model.predict(aug, deterministic=deterministic)
        action = self.core.act(residual)
        return action[0] if single else action


ALGORITHMS = ("sac", "td3", "ppo")


def algorithm_class(algo: str):
    from stable_baselines3 import PPO, SAC, TD3

    classes = {"sac": SAC, "td3": TD3, "ppo": PPO}
    if algo not in classes:
        raise ValueError(f"unknown algorithm {algo!r}; use one of {', '.join(ALGORITHMS)}")
    return classes[algo]


def model_algorithm(path: str | Path) -> str:
    """Which SB3 algorithm saved the model zip at ``path`` (read from its ``data`` entry)."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a Stable-Baselines3 model file ({exc})") from None
    module = data.get("policy_class", {}).get("__module__", "")
    for algo in ALGORITHMS:
        if f".{algo}." in module or module.endswith(f".{algo}"):
            return algo
    if "ActorCritic" in str(data.get("policy_class", {})):
        return "ppo"
    raise ValueError(f"{path}: cannot tell which algorithm saved this model")


def load_residual_policy(
    path: str | Path, params: PlantParams, dt: float, scale: float | None = None
) -> ResidualPolicy:
    """Load a residual agent saved by ``train.py``; its residual scale is stored with it."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"model file not found: {path}")
    algo = model_algorithm(path)
    model = algorithm_class(algo).load(path, device="cpu")
    config = getattr(model, "residual_config", {}) or {}
    scale = float(scale if scale is not None else config.get("residual_scale", RESIDUAL_SCALE))
    return ResidualPolicy(model, params, dt, scale)
