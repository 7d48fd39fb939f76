"""CAPS smoothness regularisation of an SB3 policy (Mysore et al. 2021), as a loss hook.

CAPS adds to the actor's loss

    λ_T ‖π(s_t) − π(s_{t+1})‖²  +  λ_S ‖π(s) − π(s̃)‖²,   s̃ ~ N(s, σ² I),

with π the deterministic action (the Gaussian's mean for PPO, the squashed mean for SAC,
the actor for TD3): the temporal term asks for similar actions on consecutive states, the
spatial one for similar actions on nearby states. A policy that is smooth in its input
does not pass observation noise and the quantised winch response on to the tensions.
The distances are squared, unlike the paper's: the gradient of a plain norm has unit
size however small the difference, and it pins a residual policy that starts at a = 0
(measured: λ = 0.03 on the plain norm kept PPO at MSMC's score for 250 k steps).

The terms are added at every actor optimiser step by a pre-step hook of the optimiser:
the hook samples its own batch (consecutive pairs from PPO's rollout buffer or an
off-policy replay buffer), back-propagates the CAPS loss into the gradients the
algorithm has just computed, and the step then applies the sum. No algorithm class is
subclassed; the hook is installed again when a model is loaded to resume training. For
PPO the CAPS gradient joins after SB3's gradient-norm clip of the PPO loss.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

__all__ = ["CapsConfig", "caps_loss", "install_caps"]


@dataclass(frozen=True)
class CapsConfig:
    """Weights and sampling of the CAPS terms."""

    temporal: float = 0.0  # λ_T, per unit of squared action distance
    spatial: float = 0.0  # λ_S, per unit of squared action distance
    sigma: float = 0.05  # std of the spatial perturbation, in observation units
    batch_size: int = 256  # states sampled per optimiser step

    def __post_init__(self) -> None:
        for name in ("temporal", "spatial", "sigma"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"caps {name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"caps {name} must be finite and >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        if not self.sigma > 0:
            raise ValueError(f"caps sigma must be positive, got {self.sigma!r}")
        if isinstance(self.batch_size, bool) or not isinstance(self.batch_size, int):
            raise ValueError(f"caps batch_size must be an integer, got {self.batch_size!r}")
        if self.batch_size < 1:
            raise ValueError(f"caps batch_size must be >= 1, got {self.batch_size}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None) -> CapsConfig:
        """A config from a mapping (YAML); unknown keys are errors."""
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown caps setting(s) {sorted(unknown)}; known: {sorted(known)}")
        return cls(**{**asdict(cls()), **values})

    @property
    def active(self) -> bool:
        return self.temporal > 0 or self.spatial > 0


def _mean_action(model: Any):
    """The deterministic, differentiable action of an SB3 PPO, SAC or TD3 model."""
    from stable_baselines3 import PPO, SAC

    if isinstance(model, PPO):
        return lambda obs: model.policy.get_distribution(obs).mode()
    if isinstance(model, SAC):
        return lambda obs: model.actor(obs, deterministic=True)
    return model.actor  # TD3


def _consecutive_pairs(model: Any, batch_size: int, rng: np.random.Generator):
    """(s_t, s_{t+1}) of one episode, as float32 arrays, from the model's buffer."""
    from stable_baselines3 import PPO

    if isinstance(model, PPO):
        buf = model.rollout_buffer
        # get() flattens the observations in place, robot-major (n_envs·n_steps, ...), and
        # leaves the episode starts as they were, (n_steps, n_envs).
        obs = buf.observations
        if buf.generator_ready:
            obs = obs.reshape(buf.n_envs, buf.buffer_size, -1)
        else:
            obs = obs.swapaxes(0, 1)
        starts = buf.episode_starts.swapaxes(0, 1)
        # A pair is usable when s_{t+1} does not start a new episode.
        env, t = np.nonzero(starts[:, 1:] < 0.5)
        pick = rng.integers(len(env), size=batch_size)
        env, t = env[pick], t[pick]
        return obs[env, t], obs[env, t + 1]
    data = model.replay_buffer.sample(batch_size)
    keep = (data.dones.flatten() < 0.5).cpu().numpy()
    return data.observations[keep].cpu().numpy(), data.next_observations[keep].cpu().numpy()


def caps_loss(model: Any, config: CapsConfig, rng: np.random.Generator):
    """λ_T · temporal + λ_S · spatial CAPS loss on a fresh batch (a torch scalar)."""
    import torch

    act = _mean_action(model)
    now, nxt = _consecutive_pairs(model, config.batch_size, rng)
    now = torch.as_tensor(now, dtype=torch.float32)
    nxt = torch.as_tensor(nxt, dtype=torch.float32)
    a_now = act(now)
    loss = torch.zeros(())
    if config.temporal > 0:
        temporal = (a_now - act(nxt)).square().sum(dim=1).mean()
        loss = loss + config.temporal * temporal
    if config.spatial > 0:
        noise = torch.as_tensor(rng.normal(0.0, config.sigma, now.shape), dtype=torch.float32)
        spatial = (a_now - act(now + noise)).square().sum(dim=1).mean()
        loss = loss + config.spatial * spatial
    return loss


def _actor_optimizer(model: Any):
    from stable_baselines3 import PPO

    return model.policy.optimizer if isinstance(model, PPO) else model.actor.optimizer


def install_caps(model: Any, config: CapsConfig, seed: int = 0) -> Any:
    """Add the CAPS loss to every actor optimiser step of ``model``; returns the hook handle.

    Does nothing (returns None) when both weights are zero.
    """
    if not config.active:
        return None
    rng = np.random.default_rng(seed)
    optimizer = _actor_optimizer(model)
    totals = {"n": 0, "loss": 0.0}

    def hook(opt: Any, args: Any, kwargs: Any) -> None:
        loss = caps_loss(model, config, rng)
        loss.backward()  # accumulates into the gradients of the algorithm's own loss
        totals["n"] += 1
        totals["loss"] += float(loss.detach())
        if totals["n"] % 50 == 0:
            model.logger.record("train/caps_loss", totals["loss"] / 50)
            totals["loss"] = 0.0

    return optimizer.register_step_pre_hook(hook)
