"""The Gymnasium environment: API checks, determinism, pickling, errors, rendering."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import cable_env
from cable_env.sim import geometry
from cable_env.sim import layout as L

HOLD = np.full(4, -0.78, dtype=np.float32)  # ≈ the static tensions at mid height


def rollout(env, seed, steps=150, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed)
    frames = [(obs.copy(), 0.0, info["q"].copy(), info["wind_velocity"].copy())]
    for _ in range(steps):
        action = np.clip(HOLD + 0.05 * rng.standard_normal(4), -1, 1).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        frames.append((obs.copy(), reward, info["q"].copy(), info["wind_velocity"].copy()))
        if terminated or truncated:
            break
    return frames


@pytest.mark.parametrize("mode", ["tension", "wrench"])
@pytest.mark.parametrize("scenario", ["paper", "sensor-noise", "dryden-moderate"])
def test_gymnasium_and_sb3_check_env_without_warnings(mode, scenario):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("CableRobot-v0", scenario=scenario, action_mode=mode)
        gym_check_env(env.unwrapped)
        sb3_check_env(gym.make("CableRobot-v0", scenario=scenario, action_mode=mode), warn=True)
        env.reset(seed=0)
        env.step(env.action_space.sample())  # the passive checker on a real step


def test_spaces_and_registration():
    env = gym.make("CableRobot-v0")
    assert env.observation_space.shape == (22,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (4,)
    assert (env.action_space.low == -1).all() and (env.action_space.high == 1).all()
    assert gym.make("CableRobot-v0", action_mode="wrench").action_space.shape == (3,)
    assert env.spec.vector_entry_point == "cable_env.vector_env:CableRobotVectorEnv"
    params = env.unwrapped.params
    assert params.mass == 5.0 and params.pulleys.shape == (4, 3) and params.dt == 0.01


def test_same_seed_identical_and_different_seed_different():
    for scenario in ["paper", "dryden-severe", "sensor-noise", "random-gusts"]:
        a = rollout(gym.make("CableRobot-v0", scenario=scenario), seed=11)
        b = rollout(gym.make("CableRobot-v0", scenario=scenario), seed=11)
        c = rollout(gym.make("CableRobot-v0", scenario=scenario), seed=12)
        assert len(a) == len(b)
        for fa, fb in zip(a, b, strict=True):
            for xa, xb in zip(fa, fb, strict=True):
                np.testing.assert_array_equal(xa, xb)
        wind_a = np.array([f[3] for f in a])
        n = min(len(a), len(c))
        wind_a, wind_c = wind_a[:n], np.array([f[3] for f in c[:n]])
        assert np.abs(wind_a - wind_c).max() > 1e-3, scenario


def test_pickled_env_continues_identically():
    env = gym.make("CableRobot-v0", scenario="dryden-moderate")
    env.reset(seed=5)
    for _ in range(130):  # past a noise-buffer refill
        env.step(HOLD)
    copy = pickle.loads(pickle.dumps(env))
    for _ in range(120):
        a = env.step(HOLD)
        b = copy.step(HOLD)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1] == b[1]
        np.testing.assert_array_equal(a[4]["q"], b[4]["q"])


def test_out_of_range_actions_are_clipped():
    a = gym.make("CableRobot-v0").unwrapped
    b = gym.make("CableRobot-v0").unwrapped
    a.reset(seed=0)
    b.reset(seed=0)
    big = np.array([5.0, -9.0, 1.0, -0.5], dtype=np.float32)
    clipped = np.clip(big, -1, 1)
    ra, rb = a.step(big), b.step(clipped)
    np.testing.assert_array_equal(ra[0], rb[0])
    np.testing.assert_allclose(ra[4]["tensions_cmd"], [250.0, 5.0, 250.0, 66.25])


def test_huge_finite_actions_are_clipped_and_complex_ones_refused():
    from cable_env.vector_env import CableRobotVectorEnv

    env = gym.make("CableRobot-v0").unwrapped
    envs = CableRobotVectorEnv(2)
    env.reset(seed=0)
    envs.reset(seed=[0, 1])
    # 1e300 is finite: clipped like 5.0, never refused as non-finite.
    info = env.step(np.array([1e300, -1e300, 1e308, 0.0]))[4]
    np.testing.assert_allclose(info["tensions_cmd"][:3], [250.0, 5.0, 250.0])
    assert info["saturated"]
    info = envs.step(np.full((2, 4), -1e300))[4]
    np.testing.assert_allclose(info["tensions_cmd"], 5.0)
    assert info["saturated"].all()
    before = env._sim.state.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: the action is refused
        for step, bad in ((env.step, np.full(4, 0.5 + 1j)), (envs.step, np.full((2, 4), 1j))):
            with pytest.raises(ValueError, match=r"^action holds complex numbers"):
                step(bad)
        with pytest.raises(ValueError, match=r"Python objects \(NoneType\)"):
            env.step(np.array([None] * 4))
    np.testing.assert_array_equal(env._sim.state, before)


def test_non_finite_action_raises_and_changes_nothing():
    env = gym.make("CableRobot-v0").unwrapped
    env.reset(seed=0)
    env.step(HOLD)
    before = env._sim.state.copy()
    for bad in ([np.nan, 0, 0, 0], [0, np.inf, 0, 0]):
        with pytest.raises(ValueError, match="NaN or inf"):
            env.step(np.array(bad, dtype=np.float32))
    np.testing.assert_array_equal(env._sim.state, before)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, dtype=np.float32))


def test_reset_options():
    env = gym.make("CableRobot-v0").unwrapped
    _, info = env.reset(seed=0, options={"q0": [9.0, 5.0, 4.0], "qd0": [0.1, 0.2, 0.3]})
    np.testing.assert_array_equal(info["q"], [9.0, 5.0, 4.0])
    np.testing.assert_array_equal(info["qd"], [0.1, 0.2, 0.3])
    # Default start: on the reference, moving with it, and the winches hold it there.
    _, info = env.reset(seed=0)
    np.testing.assert_allclose(info["q"], info["q_ref"])
    np.testing.assert_allclose(info["qd"], info["qd_ref"])
    with pytest.raises(ValueError, match="outside the frame"):
        env.reset(options={"q0": [30.0, 5.0, 4.0]})
    with pytest.raises(ValueError, match="three finite numbers"):
        env.reset(options={"q0": [1.0, 2.0]})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"q_0": [1.0, 2.0, 3.0]})


def test_termination_when_the_payload_is_dropped():
    env = gym.make("CableRobot-v0", scenario="calm")
    env.reset(seed=0)
    slack = np.full(4, -1.0, dtype=np.float32)  # T_min on all cables: it falls
    for _ in range(300):
        _, reward, terminated, truncated, info = env.step(slack)
        if terminated:
            break
    assert terminated and not truncated
    assert info["failure"] in (L.FAIL_ERROR, L.FAIL_GROUND)
    assert reward < -100  # the failure penalty


def test_reward_formula():
    env = gym.make("CableRobot-v0", scenario="calm").unwrapped
    _, info0 = env.reset(seed=0)
    action = np.array([-0.7, -0.8, -0.75, -0.9], dtype=np.float32)
    _, reward, _, _, info = env.step(action)
    task = env._sim.task
    tv = np.abs(info["tensions_cmd"] - info0["tensions_cmd"]).sum() / 245.0
    assert reward == pytest.approx(-info["error_m"] / task.error_scale - task.tv_weight * tv)
    assert info["error_m"] == pytest.approx(np.linalg.norm(info["q"] - info["q_ref"]))


def test_single_info_matches_the_batched_layout():
    from cable_env.simulation import INFO_KEYS, info_from_row, info_from_rows

    env = gym.make("CableRobot-v0", scenario="paper", action_mode="wrench").unwrapped
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.1, 2.0, 0.0], dtype=np.float32))  # infeasible
    row = env._out[0]
    assert set(info) == set(INFO_KEYS)
    batched = info_from_rows(row[None])
    for key, value in info_from_row(row).items():
        np.testing.assert_array_equal(np.asarray(value), batched[key][0], err_msg=key)
        assert type(value) is type(info[key])
    assert info["error_m"] == pytest.approx(np.linalg.norm(info["q"] - info["q_ref"]))
    assert info["saturated"] and info["wrench_error"] > 1.0


def test_observation_decodes_to_the_true_state_without_noise():
    env = gym.make("CableRobot-v0", scenario="paper")
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, _, _, _, info = env.step(HOLD)
    o = cable_env.decode_observation(obs)
    np.testing.assert_allclose(o["position"][...], info["q"], atol=1e-5)
    np.testing.assert_allclose(o["velocity"], info["qd"], atol=1e-6)
    np.testing.assert_allclose(o["error"], info["q_ref"] - info["q"], atol=1e-6)
    np.testing.assert_allclose(o["tensions"], info["tensions"], rtol=1e-6)
    np.testing.assert_allclose(o["ref_velocity"], info["qd_ref"], atol=1e-6)


def test_sensor_noise_has_the_stated_spread():
    env = gym.make("CableRobot-v0", scenario="sensor-noise")
    obs, _ = env.reset(seed=0)
    dev = []
    for _ in range(400):
        obs, _, _, _, info = env.step(HOLD)
        o = cable_env.decode_observation(obs)
        dev.append(np.concatenate([o["position"] - info["q"], o["tensions"] - info["tensions"]]))
    std = np.array(dev).std(axis=0)
    np.testing.assert_allclose(std[:3], 0.002, rtol=0.15)
    np.testing.assert_allclose(std[3:], 0.5, rtol=0.15)


def test_wrench_mode_applies_the_allocated_force():
    env = gym.make("CableRobot-v0", scenario="calm", action_mode="wrench").unwrapped
    env.reset(seed=0, options={"q0": [10.0, 6.0, 5.0], "qd0": [0.0, 0.0, 0.0]})
    _, _, _, _, info = env.step(np.array([0.1, -0.05, 0.02], dtype=np.float32))
    assert not info["saturated"] and info["wrench_error"] < 1e-9
    w = geometry.structure_matrix(np.array([10.0, 6.0, 5.0]), env.params)[0]
    np.testing.assert_allclose(w @ info["tensions_cmd"], [20.0, -10.0, 49.0 + 4.0], atol=1e-9)


def test_rgb_array_render_shows_the_robot():
    env = gym.make("CableRobot-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame0 = env.render()
    assert frame0.shape == (480, 640, 3) and frame0.dtype == np.uint8
    for _ in range(50):
        env.step(np.array([1.0, -1.0, -1.0, -1.0], dtype=np.float32))
    frame1 = env.render()
    assert frame0.std() > 10  # not a blank image
    assert (frame0 != frame1).mean() > 0.001  # the payload and cables moved
    env.close()


def test_human_render_updates_its_figure():
    env = gym.make("CableRobot-v0", render_mode="human").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Agg cannot open a window
        env.reset(seed=0)
        env.step(HOLD)
    payload = env._renderer.payload.get_data_3d()
    np.testing.assert_allclose(np.ravel(payload), env._out[0, L.O_Q : L.O_Q + 3])
    env.close()


def test_the_start_tensions_give_the_reference_acceleration_with_damping_and_extra_force():
    """m q̈(0) = W T₀ + F_w − m g e_z − c q̇₀ + F_ext equals m q̈_d(0) for the true plant."""
    from dataclasses import replace

    from cable_env.scenarios import get_scenario
    from cable_env.sim.trajectories import Circle
    from cable_env.sim.wind import WindSpec
    from cable_env.vector_env import CableRobotVectorEnv

    base = get_scenario("calm")
    plant = replace(base.plant, damping=8.0, extra_force=(3.0, -2.0, 4.0))
    spec = replace(
        base,
        name="damped-start",
        duration=1.0,
        trajectory=Circle(omega=1.0),  # q̇_d(0) = (0, 3, 0) m/s: damping acts at t = 0
        wind=WindSpec(base=5.0, heading_deg=30.0),
        plant=plant,
    )
    envs = CableRobotVectorEnv(1, scenario=spec)
    _, info = envs.reset(seed=[0])
    q, qd = info["q"][0], info["qd"][0]
    assert np.linalg.norm(qd) > 1.0
    w = geometry.structure_matrix(q[None], plant)[0]
    force = (
        w @ info["tensions"][0]
        + info["wind_force"][0]
        - plant.damping * qd
        + np.asarray(plant.extra_force)
        - np.array([0.0, 0.0, plant.mass * plant.gravity])
    )
    _, _, qdd_ref = spec.trajectory(np.array([0.0]))
    np.testing.assert_allclose(force, plant.mass * qdd_ref[0], atol=1e-9)
    envs.close()
