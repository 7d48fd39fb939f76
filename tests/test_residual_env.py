"""CableRobotResidual-v0: checkers, exact MSMC at zero action, the residual's arithmetic."""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import baselines.policy
import cable_env
from agents.residual_env import (
    DEFAULT_CONFIG,
    LEGACY_CONFIG,
    CableRobotResidualEnv,
    CableRobotResidualVectorEnv,
    ResidualConfig,
)
from baselines import make_policy
from cable_env.scenarios import get_scenario
from cable_env.task.reward import TaskParams
from cable_env.vector_env import CableRobotVectorEnv

SHAPED = ResidualConfig(
    filter_tau=0.05,
    rate_limit=20.0,
    rate_weight=0.5,
    previous_residual=True,
    history=2,
    history_stride=3,
)
PLAIN_TASK = TaskParams()  # the plant's own reward, to compare with CableRobot-v0
# Two short episodes of different lengths, so robots restart at different steps.
SHORT = [
    replace(get_scenario("dryden-moderate"), duration=0.3),
    replace(get_scenario("paper"), duration=0.47),
]


@pytest.mark.parametrize("config", [None, LEGACY_CONFIG, SHAPED])
def test_registered_env_passes_gymnasium_and_sb3_checkers(config):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    assert cable_env.RESIDUAL_ENV_ID == "CableRobotResidual-v0"
    env = gym.make("CableRobotResidual-v0", config=config)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker's warning is a failure here
        check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=True)
    size = {None: 28 + 6 + 3 + 12, LEGACY_CONFIG: 28, SHAPED: 28 + 3 + 12}[config]
    assert env.observation_space.shape == (size,)
    assert env.unwrapped.config == (config or DEFAULT_CONFIG)
    venv = gym.make_vec(
        "CableRobotResidual-v0", num_envs=3, vectorization_mode="vector_entry_point"
    )
    assert isinstance(venv, CableRobotResidualVectorEnv)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (3, 49) and venv.observation_space.contains(obs)


def _msmc_reference(mode: AutoresetMode, steps: int, base: str = "msmc"):
    """The base law (MSMC) on the plain vector env: observations, commanded tensions and
    rewards."""
    env = CableRobotVectorEnv(2, scenario=SHORT, autoreset_mode=mode)
    policy = make_policy(base, params=env.nominal_params, dt=env.dt)
    obs, _ = env.reset(seed=[3, 8])
    start = np.ones(2, dtype=bool)
    done = np.zeros(2, dtype=bool)
    rows = []
    for _ in range(steps):
        action = policy.predict(obs, episode_start=start)
        obs, reward, term, trunc, info = env.step(action)
        rows.append((obs, info["tensions_cmd"], reward, term | trunc))
        # Same-step: the observation after an ending step starts the next episode.
        # Next-step: the step after the ending one resets (its action unused) and returns
        # the first observation.
        start = (term | trunc) if mode == AutoresetMode.SAME_STEP else done
        done = term | trunc
    return rows


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("config", [LEGACY_CONFIG, SHAPED])
def test_zero_residual_is_msmc_bit_for_bit_through_autoresets(mode, config):
    steps = 120  # episodes of 30 and 47 steps: each robot restarts at least twice
    reference = _msmc_reference(mode, steps)
    env = CableRobotResidualVectorEnv(
        2, scenario=SHORT, config=config, task=PLAIN_TASK, autoreset_mode=mode
    )
    env.reset(seed=[3, 8])
    ends = 0
    for obs_ref, cmd_ref, reward_ref, done_ref in reference:
        obs, reward, term, trunc, info = env.step(np.zeros((2, 3), dtype=np.float32))
        # The plant part of the agent's observation is the plant's, the error magnified.
        np.testing.assert_array_equal(obs[:, 6:22], obs_ref[:, 6:22])
        np.testing.assert_array_equal(obs[:, 0:3], np.clip(obs_ref[:, 0:3] * 100.0, -10, 10))
        np.testing.assert_array_equal(info["tensions_cmd"], cmd_ref)
        np.testing.assert_array_equal(reward, reward_ref)
        np.testing.assert_array_equal(term | trunc, done_ref)
        np.testing.assert_array_equal(info["residual_force"], 0.0)
        ends += int(done_ref.sum())
    assert ends >= 4


@pytest.mark.parametrize("base", ["pd-dob", "smc-dob"])
def test_a_zero_residual_on_another_base_is_that_base_bit_for_bit(base):
    """The base option: the residual starts exactly at the chosen base law."""
    mode = AutoresetMode.NEXT_STEP
    reference = _msmc_reference(mode, 60, base=base)
    config = dataclasses.replace(SHAPED, base=base)
    env = CableRobotResidualVectorEnv(
        2, scenario=SHORT, config=config, task=PLAIN_TASK, autoreset_mode=mode
    )
    env.reset(seed=[3, 8])
    for obs_ref, cmd_ref, reward_ref, _ in reference:
        obs, reward, *_, info = env.step(np.zeros((2, 3), dtype=np.float32))
        np.testing.assert_array_equal(obs[:, 6:22], obs_ref[:, 6:22])
        np.testing.assert_array_equal(info["tensions_cmd"], cmd_ref)
        np.testing.assert_array_equal(reward, reward_ref)
    msmc = _msmc_reference(mode, 60)
    assert any(not np.array_equal(a[1], b[1]) for a, b in zip(reference, msmc, strict=True))


@pytest.mark.parametrize(
    ("base", "needle"),
    [
        ("oracle", "residual base 'oracle' is privileged"),
        ("nope", "residual base 'nope': unknown policy 'nope'"),
    ],
)
def test_a_base_without_a_force_law_or_privileged_is_refused(base, needle):
    with pytest.raises(ValueError, match=needle):
        CableRobotResidualEnv("paper", config={"base": base})


def test_a_base_with_neither_a_force_law_nor_a_tension_command_is_refused(monkeypatch):
    import agents.residual_env

    class Opaque:  # a policy that answers actions and exposes nothing else
        def predict(self, obs, *args, **kwargs):
            return np.zeros((len(obs), 4), dtype=np.float32)

    monkeypatch.setattr(agents.residual_env, "make_policy", lambda name, **_: Opaque())
    with pytest.raises(ValueError, match="residual base 'msmc' has no force law"):
        CableRobotResidualEnv("paper", config={"base": "msmc"})


def _first_forces(monkeypatch, config, action):
    """Forces handed to the allocator on the first step, and the first reward."""
    seen = []
    real = baselines.policy.distribute_tensions

    def spy(position, force, params):
        seen.append(np.array(force))
        return real(position, force, params)

    monkeypatch.setattr(baselines.policy, "distribute_tensions", spy)
    env = CableRobotResidualEnv("paper", config=ResidualConfig(**config))
    env.reset(seed=4)
    _, reward, *_ = env.step(np.asarray(action, dtype=np.float32))
    monkeypatch.undo()
    return seen[-1][0], reward


@pytest.mark.parametrize("scale", [7.0, 20.0])
def test_residual_reaches_the_allocator_scaled(monkeypatch, scale):
    a = np.array([0.5, -0.25, 1.0])
    zero, _ = _first_forces(monkeypatch, {"scale": scale}, np.zeros(3))
    pushed, _ = _first_forces(monkeypatch, {"scale": scale}, a)
    # Same seed, same first observation: the same u_MSMC, so the difference is s·a.
    np.testing.assert_allclose(pushed - zero, scale * a, rtol=0, atol=1e-9)
    clipped, _ = _first_forces(monkeypatch, {"scale": scale}, 3 * a)
    np.testing.assert_allclose(clipped - zero, scale * np.clip(3 * a, -1, 1), atol=1e-9)


def test_low_pass_and_rate_penalty_on_the_first_step(monkeypatch):
    a = np.array([0.75, -0.375, 0.25])  # exact in float32, the action dtype
    tau, weight, s = 0.05, 0.3, 20.0
    zero, reward0 = _first_forces(monkeypatch, {"filter_tau": tau, "rate_weight": weight}, 0 * a)
    pushed, reward = _first_forces(monkeypatch, {"filter_tau": tau, "rate_weight": weight}, a)
    gain = 1.0 - math.exp(-0.01 / tau)  # r_1 = (1 − β) a from r_0 = 0
    np.testing.assert_allclose(pushed - zero, s * gain * a, atol=1e-9)
    # Without the penalty the same action earns the plant's reward; the difference is
    # the rate term w Σ|r_1 − r_0|.
    same, plain = _first_forces(monkeypatch, {"filter_tau": tau}, a)
    np.testing.assert_array_equal(same, pushed)
    np.testing.assert_allclose(plain - reward, weight * gain * np.abs(a).sum(), rtol=1e-9)
    assert reward0 == _first_forces(monkeypatch, {"filter_tau": tau}, 0 * a)[1]


def test_filter_and_rate_limit_follow_their_recurrences():
    env = CableRobotResidualEnv("paper", config=ResidualConfig(filter_tau=0.1, rate_limit=2.0))
    env.reset(seed=0)
    beta, step = math.exp(-0.01 / 0.1), 2.0 * 0.01
    a = np.array([1.0, -0.0625, 0.0])  # exact in float32
    expected = np.zeros(3)
    for _ in range(30):  # x stays rate-limited throughout: (1 − β)(1 − 0.6) > 0.02
        _, _, _, _, info = env.step(a.astype(np.float32))
        low = beta * expected + (1 - beta) * a
        expected = expected + np.clip(low - expected, -step, step)
        np.testing.assert_allclose(info["residual_force"], 20.0 * expected, rtol=1e-12)
    # The rate limit bound the x axis (1 per 0.5 s), the filter alone the small y axis.
    assert expected[0] == pytest.approx(30 * step)
    assert expected[1] == pytest.approx(-0.0625 * (1 - beta**30))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    np.testing.assert_array_equal(info["residual_force"], 0.0)  # state reset with the episode


def test_history_holds_past_errors_and_estimates():
    cfg = ResidualConfig(history=2, history_stride=3, previous_residual=True)
    env = CableRobotResidualEnv("dryden-moderate", config=cfg)
    obs, _ = env.reset(seed=1)
    seen = [obs]
    rng = np.random.default_rng(0)
    for _ in range(12):
        action = rng.uniform(-1, 1, 3).astype(np.float32)
        obs, _, _, _, info = env.step(action)
        np.testing.assert_allclose(obs[28:31], info["residual_force"] / 20.0, rtol=1e-6)
        seen.append(obs)
    now = np.array([np.concatenate([o[0:3], o[25:28]]) for o in seen])
    for t, o in enumerate(seen):
        for k in (1, 2):
            np.testing.assert_array_equal(
                o[31 + 6 * (k - 1) : 37 + 6 * (k - 1)], now[max(t - 3 * k, 0)]
            )


def test_single_env_is_robot_i_of_the_vector_env():
    venv = CableRobotResidualVectorEnv(2, scenario=SHORT, config=SHAPED)
    singles = [CableRobotResidualEnv(SHORT, config=SHAPED) for _ in range(2)]
    obs, _ = venv.reset(seed=5)
    first = [e.reset(seed=5 + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.array(first))
    rng = np.random.default_rng(1)
    for _ in range(25):  # within the first episode of both robots
        actions = rng.uniform(-1, 1, (2, 3)).astype(np.float32)
        obs, reward, *_ = venv.step(actions)
        for i, e in enumerate(singles):
            o, r, *_ = e.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert reward[i] == r


@pytest.mark.parametrize(
    ("config", "needle"),
    [
        ({"filter_tau": -0.1}, "filter_tau must be finite and >= 0"),
        ({"scale": 0.0}, "scale must be positive"),
        ({"history": 1.5}, "history must be an integer"),
        ({"smooth": 1}, "unknown residual setting"),
        ({"previous_residual": "yes"}, "previous_residual must be true or false"),
    ],
)
def test_bad_residual_settings_are_clear_errors(config, needle):
    with pytest.raises(ValueError, match=needle):
        CableRobotResidualEnv("paper", config=config)


def test_vector_env_refuses_disabled_autoreset():
    with pytest.raises(ValueError, match="autoresets"):
        CableRobotResidualVectorEnv(2, autoreset_mode=AutoresetMode.DISABLED)


def test_log_error_reward_and_fine_error_observation():
    e0 = 0.002
    plain = CableRobotResidualEnv("dryden-moderate", config=LEGACY_CONFIG)
    shaped = CableRobotResidualEnv(
        "dryden-moderate", config=ResidualConfig(log_error=e0, fine_error=True)
    )
    assert shaped.observation_space.shape == (34,)
    a, b = plain.reset(seed=2)[0], shaped.reset(seed=2)[0]
    np.testing.assert_array_equal(b[:28], a)
    rng = np.random.default_rng(3)
    for _ in range(20):
        action = rng.uniform(-1, 1, 3).astype(np.float32)
        oa, ra, *_, info = plain.step(action)
        ob, rb, *_ = shaped.step(action)
        np.testing.assert_array_equal(ob[:28], oa)  # same plant, same MSMC
        # e in mm and ė in cm/s, from the plant's own error (the first block is in cm).
        np.testing.assert_allclose(ob[28:31], np.clip(oa[0:3] * 10.0, -10, 10), rtol=1e-5)
        np.testing.assert_allclose(ob[31:34], np.clip(oa[3:6] * 10.0, -10, 10), rtol=1e-5)
        assert ra - rb == pytest.approx(math.log1p(info["error_m"] / e0), rel=1e-12)


def test_command_lag_is_last_command_minus_measured_tension():
    env = CableRobotResidualEnv("dryden-moderate", config=ResidualConfig(command_lag=True))
    assert env.observation_space.shape == (32,)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[28:32], 0.0)  # nothing commanded yet
    rng = np.random.default_rng(0)
    for _ in range(15):
        obs, *_, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        # No sensor noise here: the measured tension is the applied one (to float32).
        expected = np.clip(info["tensions_cmd"] - info["tensions"], -10, 10)
        np.testing.assert_allclose(obs[28:32], expected, atol=2e-3)
    assert np.abs(obs[28:32]).max() > 0.01  # the winch lags its command
