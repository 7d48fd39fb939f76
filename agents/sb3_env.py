"""An SB3 ``VecEnv`` over a native Gymnasium vector env of this project (a thin adapter).

Both training tasks run through it: the residual task's
:class:`~agents.residual_env.CableRobotResidualVectorEnv` and, for agents trained from
scratch, ``CableRobot-v0``'s own :class:`~cable_env.vector_env.CableRobotVectorEnv`.
The native env autoresets in the same step as an episode ends (SB3's convention); the
last observation of an episode is in ``infos[i]["terminal_observation"]`` and truncation
at the scenario's end is flagged by ``infos[i]["TimeLimit.truncated"]``, so SB3
bootstraps the value of a truncated episode instead of treating it as terminal.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

__all__ = ["NativeVecEnv"]


class NativeVecEnv(VecEnv):
    """SB3's ``VecEnv`` interface over ``venv``, a native vector env in ``SAME_STEP`` mode.

    ``venv`` must expose ``nominal_params`` and ``dt`` (the plant controllers are told
    about, and the control step), as this project's vector envs do.
    """

    def __init__(self, venv: VectorEnv) -> None:
        if venv.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
            raise ValueError("NativeVecEnv needs a vector env in same-step autoreset mode")
        self.venv = venv
        self.render_mode = None
        self.env_time = 0.0  # seconds in step_wait: simulation (and the base law, if any)
        self._actions = np.zeros((venv.num_envs, *venv.single_action_space.shape))
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, info = self.venv.reset(seed=seeds)
        self._reset_seeds()
        return self.observation(obs, info)

    def observation(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """What the agent sees of the native env's ``obs`` with its ``info`` (N rows): the
        observation itself; a subclass may add to it (:mod:`agents.privileged`)."""
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        t0 = time.perf_counter()
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        done = terminated | truncated
        obs = self.observation(obs, info)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        final = self.observation(info["final_obs"], info["final_info"]) if done.any() else None
        for i in np.flatnonzero(done):
            infos[i]["terminal_observation"] = final[i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        self.env_time += time.perf_counter() - t0
        return obs, np.asarray(rewards, dtype=np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        raise AttributeError(f"{type(self).__name__} has no per-env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)
