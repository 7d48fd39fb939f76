"""Agents trained from scratch: SB3 PPO, SAC or TD3 on ``CableRobot-v0`` itself.

The rows that show what the residual structure buys (``docs/design.md`` §11). The agent
reads the plant's observation (22 entries, :mod:`cable_env.task.observation`) and acts
on the env's own tension action space, Box(−1, 1, (4,)) mapped onto [T_min, T_max];
there is no base law, no observer and no privileged input. It trains on the native
vector env (:class:`~cable_env.vector_env.CableRobotVectorEnv`) through the same SB3
adapter as the residual task (:class:`~agents.sb3_env.NativeVecEnv`), with the env's own
reward (the config's ``task`` block, :class:`~cable_env.task.reward.TaskParams`).

With ``start_at_hover`` (the shipped configs) the untrained policy's mean action is
:func:`hover_action`, the tensions that hold the payload still at the frame's centre
(31 N per cable; action −0.79), instead of the middle of the range (127.5 N per cable,
which pulls the 5 kg payload into the pulleys within half a second): only the output
layer's bias is set, no structure is added. Measured: from the middle of the range, PPO
ended every episode within 0.45 s for its first 300 k steps and learnt nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from agents.kinds import check_model_kind, model_provenance
from agents.residual import load_sb3_model, predict_in_blocks
from agents.sb3_env import NativeVecEnv
from cable_env.env import action_space
from cable_env.sim.allocation import static_tensions
from cable_env.sim.params import PlantParams
from cable_env.task.observation import observation_space
from cable_env.task.reward import TaskParams
from cable_env.vector_env import CableRobotVectorEnv

__all__ = [
    "ScratchPolicy",
    "ScratchVecEnv",
    "hover_action",
    "load_scratch_policy",
    "scratch_spaces",
    "set_log_std",
    "start_at_hover",
]


def scratch_spaces() -> tuple[spaces.Box, spaces.Box]:
    """The observation and action spaces of ``CableRobot-v0`` (tension mode)."""
    return observation_space(), action_space("tension")


def hover_action(params: PlantParams) -> np.ndarray:
    """The tension action (4,) that holds the payload still at the frame's centre, no wind."""
    centre = np.array([[params.frame_length / 2, params.frame_width / 2, params.pulley_height / 2]])
    tensions = static_tensions(centre, params).tensions[0]
    span = params.tension_max - params.tension_min
    return 2.0 * (tensions - params.tension_min) / span - 1.0


def start_at_hover(model: Any, action: np.ndarray) -> None:
    """Set the bias of an SB3 policy's action output so that its mean action is ``action``.

    PPO's Gaussian mean is the action itself; SAC's and TD3's actions are squashed by
    tanh, so their bias is atanh(``action``). The weights are left as SB3 drew them.
    """
    import torch
    from stable_baselines3 import PPO, SAC, TD3

    target = torch.as_tensor(np.asarray(action, dtype=np.float32))
    with torch.no_grad():
        if isinstance(model, PPO):
            model.policy.action_net.bias.copy_(target)
        elif isinstance(model, SAC):
            model.actor.mu.bias.copy_(torch.atanh(target))
        elif isinstance(model, TD3):
            for actor in (model.actor, model.actor_target):
                last = [m for m in actor.mu if isinstance(m, torch.nn.Linear)][-1]
                last.bias.copy_(torch.atanh(target))
        else:
            raise TypeError(f"unsupported model type {type(model).__name__}")


def set_log_std(model: Any, log_std: float) -> None:
    """SAC only: start the exploration std at e^``log_std`` (before tanh) in every state.

    SB3's log-std head starts near 0 (std about 1 before tanh), with which the actions
    are nearly uniform over the tension range and the payload is pulled into the frame
    within half a second. PPO's initial std is its ``policy_kwargs: log_std_init``.

    Raises:
        ValueError: ``model`` is not SAC.
    """
    import torch
    from stable_baselines3 import SAC

    if not isinstance(model, SAC):
        raise ValueError(
            "initial_log_std is SAC's; for PPO set policy_kwargs: log_std_init, TD3 has none"
        )
    with torch.no_grad():
        model.actor.log_std.weight.zero_()
        model.actor.log_std.bias.fill_(log_std)


class ScratchVecEnv(NativeVecEnv):
    """SB3 vector env of ``num_envs`` robots of ``CableRobot-v0`` (:class:`NativeVecEnv`)."""

    def __init__(
        self, num_envs: int, scenario: str | Sequence[str], task: TaskParams | None = None
    ) -> None:
        super().__init__(
            CableRobotVectorEnv(
                num_envs, scenario=scenario, task=task, autoreset_mode=AutoresetMode.SAME_STEP
            )
        )


class ScratchPolicy:
    """A from-scratch agent under the shared policy protocol: observation in, tension
    action out, the same whatever the batch holds (:func:`~agents.residual.predict_in_blocks`)."""

    privileged = False

    def __init__(self, model: Any, name: str, provenance: dict[str, Any] | None = None) -> None:
        self.model = model
        self.name = name
        if provenance is not None:
            self.provenance = provenance

    def reset(self, num_envs: int | None = None) -> None:
        """Nothing to reset: the network is a function of the observation."""

    def predict(self, obs, deterministic=True, episode_start=None, info=None) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        action = np.clip(predict_in_blocks(self.model, batch, deterministic), -1.0, 1.0)
        return action[0] if single else action


def load_scratch_policy(path: str | Path, algo: str, trust_pickle: bool = False) -> ScratchPolicy:
    """The from-scratch ``algo`` agent saved by ``train.py --agent scratch`` at ``path``.

    Nothing in the file is unpickled (:func:`agents.model_files.load_model`) unless
    ``trust_pickle``.

    Raises:
        ValueError: one line: no such file, not a model, or a model of another kind
            (a residual agent, or another algorithm's).
    """
    info = check_model_kind(path, algo)
    model = load_sb3_model(Path(path), algo, *scratch_spaces(), trust_pickle)
    return ScratchPolicy(model, algo, model_provenance(path, info))
