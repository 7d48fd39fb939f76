"""Privileged training of residual agents (``docs/design.md`` §11): what only training sees.

A residual trained with ``privileged: critic`` or ``privileged: teacher`` in its config
gets :data:`PRIVILEGED_FEATURES` appended to its observation during training: the true
wind force, the true tracking error and its rate, and the tensions the winches apply
(the plant's state, which the agent otherwise sees only through noisy, lagged
measurements and the observer's estimate d̂). They come from the plant's ``info``, which
the evaluator hands only to policies that declare themselves privileged.

- ``critic``, an asymmetric actor-critic (Pinto et al. 2018): PPO's value function reads
  the whole vector, its actor only the first columns, the agent's own observation
  (:class:`AsymmetricPolicy`). The deployed actor is an ordinary residual policy: the
  evaluator fills the privileged columns with NaN, which the actor never reads, so an
  actor that did would answer NaN and be refused.
- ``teacher``: the actor reads everything. A teacher is a privileged policy (it needs the
  plant's ``info``), a step towards a student distilled from it
  (:mod:`agents.distill`); it is not a leaderboard entry.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import MlpExtractor
from torch import nn

from agents.residual_env import EXTRA_LIMIT, FORCE_SCALE
from agents.sb3_env import NativeVecEnv

__all__ = [
    "MODES",
    "PRIVILEGED_FEATURES",
    "PRIVILEGED_SIZE",
    "AsymmetricPolicy",
    "PrivilegedVecEnv",
    "SplitExtractor",
    "policy_class_for",
    "privileged_features",
    "privileged_mode",
    "widened",
]

MODES = ("critic", "teacher")
PRIVILEGED_FEATURES = (
    ("wind_force", 3, "true wind force F_w, units of 100 N"),
    ("true_error", 3, "true error q_ref − q, cm, clipped at ±10"),
    ("true_error_rate", 3, "true error rate q̇_ref − q̇, 0.1 m/s, clipped at ±10"),
    ("tensions", 4, "applied cable tensions, units of 100 N"),
)
PRIVILEGED_SIZE = sum(width for _, width, _ in PRIVILEGED_FEATURES)


def privileged_mode(value: Any, where: str = "config") -> str | None:
    """The config's ``privileged`` setting: None (absent), ``critic`` or ``teacher``."""
    if value is None:
        return None
    if value not in MODES:
        raise ValueError(f"{where}: privileged must be one of {', '.join(MODES)}, got {value!r}")
    return str(value)


def privileged_features(info: dict[str, Any]) -> np.ndarray:
    """The (N, 13) privileged vector of a plant ``info`` batch (float32)."""
    limited = lambda x: np.clip(x, -EXTRA_LIMIT, EXTRA_LIMIT)  # noqa: E731
    parts = [
        np.asarray(info["wind_force"], dtype=float) * FORCE_SCALE,
        limited((np.asarray(info["q_ref"]) - np.asarray(info["q"])) * 100.0),
        limited((np.asarray(info["qd_ref"]) - np.asarray(info["qd"])) * 10.0),
        np.asarray(info["tensions"], dtype=float) * FORCE_SCALE,
    ]
    return np.concatenate(parts, axis=-1).astype(np.float32)


def widened(space: spaces.Box) -> spaces.Box:
    """``space`` with the privileged columns appended, bounded at ±20 (clipped ones: ±10)."""
    high = np.concatenate([space.high, np.full(PRIVILEGED_SIZE, 2 * EXTRA_LIMIT)])
    return spaces.Box(-high.astype(np.float32), high.astype(np.float32), dtype=np.float32)


class PrivilegedVecEnv(NativeVecEnv):
    """:class:`~agents.sb3_env.NativeVecEnv` of the residual task whose observation ends
    with :func:`privileged_features` of the same step (the last step's, for a final
    observation)."""

    def __init__(self, venv: Any) -> None:
        super().__init__(venv)
        self.actor_inputs = int(venv.single_observation_space.shape[0])
        self.observation_space = widened(venv.single_observation_space)

    def observation(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return np.concatenate([obs, privileged_features(info)], axis=1)


class SplitExtractor(nn.Module):
    """PPO's two MLPs: the actor's on the first ``actor_inputs`` features, the critic's on
    all of them."""

    def __init__(self, feature_dim, actor_inputs, net_arch, activation_fn, device) -> None:
        super().__init__()
        self.actor_inputs = int(actor_inputs)
        actor = MlpExtractor(self.actor_inputs, net_arch, activation_fn, device)
        critic = MlpExtractor(feature_dim, net_arch, activation_fn, device)
        self.policy_net, self.value_net = actor.policy_net, critic.value_net
        self.latent_dim_pi, self.latent_dim_vf = actor.latent_dim_pi, critic.latent_dim_vf

    def forward(self, features):
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features):
        return self.policy_net(features[..., : self.actor_inputs])

    def forward_critic(self, features):
        return self.value_net(features)


class AsymmetricPolicy(ActorCriticPolicy):
    """SB3's ``MlpPolicy`` whose actor reads only the first ``actor_inputs`` columns of the
    observation; its critic reads them all."""

    def __init__(self, *args: Any, actor_inputs: int, **kwargs: Any) -> None:
        self.actor_inputs = int(actor_inputs)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = SplitExtractor(
            self.features_dim, self.actor_inputs, self.net_arch, self.activation_fn, self.device
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "actor_inputs": self.actor_inputs}


def policy_class_for(data: Any) -> Any:
    """The policy class a saved model's ``data`` JSON was built with: the asymmetric
    actor-critic when its ``policy_kwargs`` name ``actor_inputs``, else None (the
    algorithm's ``MlpPolicy``)."""
    kwargs = data.get("policy_kwargs") if isinstance(data, dict) else None
    if isinstance(kwargs, dict) and "actor_inputs" in kwargs:
        return AsymmetricPolicy
    return None
