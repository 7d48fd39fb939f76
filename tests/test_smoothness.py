"""CAPS regularisation: consecutive pairs stay within episodes, the hook smooths the policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.residual import ResidualVecEnv, zero_last_layer
from agents.smoothness import CapsConfig, _consecutive_pairs, caps_loss, install_caps


def _ppo(n_envs: int = 2, n_steps: int = 16):
    from stable_baselines3 import PPO

    env = ResidualVecEnv(n_envs, ["paper"])
    return PPO(
        "MlpPolicy",
        env,
        n_steps=n_steps,
        batch_size=16,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [8, 8]},
    )


def _fill_rollout(model, starts_at: dict[int, list[int]]) -> None:
    """Observations that encode (t, robot); episode starts where ``starts_at`` says."""
    buf = model.rollout_buffer
    buf.reset()
    for t in range(buf.buffer_size):
        obs = np.zeros((buf.n_envs, *buf.obs_shape), dtype=np.float32)
        obs[:, 0] = t
        obs[:, 1] = np.arange(buf.n_envs)
        starts = np.array([t in starts_at.get(i, []) for i in range(buf.n_envs)], dtype=float)
        buf.add(
            obs,
            np.zeros((buf.n_envs, 3)),
            np.zeros(buf.n_envs),
            starts,
            torch.zeros(buf.n_envs),
            torch.zeros(buf.n_envs),
        )


@pytest.mark.parametrize("flattened", [False, True])
def test_temporal_pairs_are_consecutive_steps_of_one_episode(flattened):
    model = _ppo()
    _fill_rollout(model, {0: [0, 5], 1: [0, 9, 10]})
    if flattened:
        next(model.rollout_buffer.get(batch_size=8))  # get() flattens the buffer in place
    now, nxt = _consecutive_pairs(model, 2000, np.random.default_rng(0))
    np.testing.assert_array_equal(nxt[:, 0], now[:, 0] + 1)
    np.testing.assert_array_equal(nxt[:, 1], now[:, 1])
    pairs = {(int(a[1]), int(a[0])) for a in now}
    # Never into a new episode: robot 0 not from step 4, robot 1 not from 8 or 9.
    assert (0, 4) not in pairs and (1, 8) not in pairs and (1, 9) not in pairs
    assert len(pairs) == 2 * 15 - 3  # every other pair is drawn


def test_caps_loss_is_zero_for_a_constant_policy_and_the_hook_reduces_it():
    model = _ppo()
    model.learn(32)  # fills the rollout buffer with real states
    cfg = CapsConfig(temporal=1.0, spatial=1.0, sigma=0.5, batch_size=64)
    zero_last_layer(model)
    assert float(caps_loss(model, cfg, np.random.default_rng(0)).detach()) == 0.0
    with torch.no_grad():
        torch.manual_seed(0)
        model.policy.action_net.weight.normal_(0.0, 1.0)
        for layer in model.policy.mlp_extractor.policy_net:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.mul_(3.0)
    before = float(caps_loss(model, cfg, np.random.default_rng(1)).detach())
    assert before > 0.0
    handle = install_caps(model, cfg, seed=2)
    opt = model.policy.optimizer
    for group in opt.param_groups:
        group["lr"] = 1e-2
    for _ in range(100):  # steps on the CAPS gradient alone
        opt.zero_grad()
        opt.step()
    after = float(caps_loss(model, cfg, np.random.default_rng(1)).detach())
    assert after < 0.5 * before
    handle.remove()
    assert install_caps(model, CapsConfig()) is None  # inactive: no hook


@pytest.mark.parametrize(
    ("values", "needle"),
    [
        ({"temporal": -1.0}, "temporal must be finite and >= 0"),
        ({"sigma": 0.0}, "sigma must be positive"),
        ({"batch_size": 0}, "batch_size must be >= 1"),
        ({"lambda_t": 1.0}, "unknown caps setting"),
    ],
)
def test_bad_caps_settings_are_clear_errors(values, needle):
    with pytest.raises(ValueError, match=needle):
        CapsConfig.from_mapping(values)
