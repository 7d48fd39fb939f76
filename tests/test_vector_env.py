"""The native vector env equals N single envs, step by step, through autoresets."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import cable_env  # noqa: F401

SHORT = """
name = "short-turbulent-noisy"
duration = 0.35
trajectory = "circle"
[wind]
base = 5.0
[[wind.gust]]
start = 0.1
period = 0.2
amplitude = 4.0
[wind.random]
amplitude = 1.0
omega = 2.0
[wind.turbulence]
model = "dryden"
intensity = 0.3
[sensor]
position_std = 0.002
velocity_std = 0.01
tension_std = 0.5
"""


def actions_for(rng, n):
    return np.clip(-0.78 + 0.1 * rng.standard_normal((n, 4)), -1, 1).astype(np.float32)


def make_vec(n, **kwargs):
    return gym.make_vec(
        "CableRobot-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs
    )


def compare_with_singles(n, scenario, steps, seed=100, mode=AutoresetMode.NEXT_STEP):
    venv = make_vec(n, scenario=scenario, autoreset_mode=mode)
    singles = [gym.make("CableRobot-v0", scenario=scenario) for _ in range(n)]
    vobs, vinfo = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        obs, info = env.reset(seed=seed + i)
        np.testing.assert_array_equal(vobs[i], obs)
        np.testing.assert_array_equal(vinfo["q"][i], info["q"])
    rng = np.random.default_rng(0)
    restart = np.zeros(n, dtype=bool)
    resets = 0
    for _ in range(steps):
        actions = actions_for(rng, n)
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(actions)
        for i, env in enumerate(singles):
            if restart[i]:  # NEXT_STEP: this step resets robot i
                obs, info = env.reset()
                rew, term, trunc = 0.0, False, False
                resets += 1
            else:
                obs, rew, term, trunc, info = env.step(actions[i])
                if mode == AutoresetMode.SAME_STEP and (term or trunc):
                    np.testing.assert_array_equal(vinfo["final_obs"][i], obs)
                    assert vinfo["_final_obs"][i]
                    np.testing.assert_array_equal(vinfo["final_info"]["q"][i], info["q"])
                    obs, info = env.reset()
                    resets += 1
            np.testing.assert_array_equal(vobs[i], obs)
            assert vrew[i] == rew and vterm[i] == term and vtrunc[i] == trunc
            for key in ("q", "qd", "tensions", "tensions_cmd", "wind_velocity", "wind_force"):
                np.testing.assert_array_equal(vinfo[key][i], info[key])
            assert vinfo["error_m"][i] == info["error_m"]
            restart[i] = (term or trunc) and mode == AutoresetMode.NEXT_STEP
    return resets


def test_vector_env_equals_single_envs_with_autoreset(write_toml):
    path = str(write_toml(SHORT))
    resets = compare_with_singles(6, [path, "random-gusts", "paper"], steps=180)
    assert resets >= 3  # several episodes ended and restarted on the way


def test_same_step_autoreset_equals_single_envs(write_toml):
    path = str(write_toml(SHORT))
    resets = compare_with_singles(4, path, steps=120, mode=AutoresetMode.SAME_STEP)
    assert resets >= 4


@pytest.mark.slow
def test_parallel_kernel_equals_single_envs():
    # 300 robots: above the threshold where the kernel runs on all cores.
    compare_with_singles(300, "dryden-moderate", steps=30)


def test_vector_spaces_seeds_and_masks():
    venv = make_vec(5, scenario="paper")
    assert venv.observation_space.shape == (5, 22) and venv.action_space.shape == (5, 4)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    a, _ = venv.reset(seed=[3, 4, 5, 6, 7])
    b, _ = venv.reset(seed=3)
    np.testing.assert_array_equal(a, b)
    for _ in range(10):
        obs, *_ = venv.step(np.full((5, 4), -0.78, dtype=np.float32))
    mask = np.array([True, False, False, True, False])
    reset_obs, _ = venv.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(reset_obs[~mask], obs[~mask])
    assert not np.array_equal(reset_obs[mask], obs[mask])
    with pytest.raises(ValueError, match="NaN or inf"):
        venv.step(np.full((5, 4), np.nan, dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((4, 4), dtype=np.float32))
    with pytest.raises(ValueError, match="seed list"):
        venv.reset(seed=[1, 2])


def test_vector_env_pickles():
    venv = make_vec(3, scenario="dryden-light")
    venv.reset(seed=0)
    for _ in range(5):
        venv.step(np.full((3, 4), -0.78, dtype=np.float32))
    copy = pickle.loads(pickle.dumps(venv))
    a = venv.step(np.full((3, 4), -0.7, dtype=np.float32))
    b = copy.step(np.full((3, 4), -0.7, dtype=np.float32))
    np.testing.assert_array_equal(a[0], b[0])
