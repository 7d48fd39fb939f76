"""Baseline controllers and the disturbance observer: analytic checks and measured tracking."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import cable_env
from baselines import DisturbanceObserver, make_policy, policy_names, tuned_gains
from baselines.registry import PAPER_GAINS
from cable_env.bench.evaluation import rollout
from cable_env.params import PlantParams
from cable_env.scenarios import scenario_names

P = PlantParams()
DT = 0.01


def held_still(observer, disturbance_at, steps):
    """Feed the observer a payload at rest whose cables balance gravity minus d(t)."""
    q = np.array([[10.0, 6.0, 5.0]])
    v = np.zeros((1, 3))
    w = cable_env.geometry.structure_matrix(q, P)[0]
    observer.reset(1)
    observer.restart(np.array([True]), v)
    estimates = []
    for k in range(steps):
        d = disturbance_at(k * DT)
        tau = np.array([0.0, 0.0, P.weight]) - d  # m q̈ = τ + d − G = 0
        tensions = np.linalg.lstsq(w, tau, rcond=None)[0][None]
        estimates.append(observer.estimate(v)[0].copy())
        observer.update(q, v, tensions)
    return np.array(estimates)


def test_observer_step_response_is_the_exact_first_order_lag():
    c = 15.0
    obs = DisturbanceObserver(P, DT, bandwidth=c)
    d = np.array([12.0, -7.0, 3.0])
    est = held_still(obs, lambda t: d, 60)
    k = np.arange(60)
    expected = d[None] * (1 - np.exp(-c * DT * k))[:, None]
    np.testing.assert_allclose(est, expected, atol=1e-9)
    k95 = math.ceil(3.0 / (c * DT))  # 3/c seconds
    assert np.all(est[k95] / d >= 0.95)
    assert np.all(est[k95 - 2] / d < 0.95)


def test_observer_ramp_lag_is_slope_over_bandwidth():
    c, r = 15.0, np.array([4.0, -2.0, 1.0])  # N/s
    obs = DisturbanceObserver(P, DT, bandwidth=c)
    est = held_still(obs, lambda t: r * t, 300)
    lag = r * (299 * DT) - est[-1]
    np.testing.assert_allclose(lag, r / c * (c * DT / (1 - math.exp(-c * DT))), rtol=1e-6)
    assert np.all(np.abs(lag) <= np.abs(r) / c * (1 + c * DT))


def test_observer_is_unbiased_on_an_accelerating_payload():
    """No disturbance, constant acceleration: d̂ must settle at zero, not at a share of m a."""
    obs = DisturbanceObserver(P, DT, bandwidth=15.0)
    q = np.array([[10.0, 6.0, 5.0]])
    w = cable_env.geometry.structure_matrix(q, P)[0]
    acc = np.array([0.75, -0.5, 0.2])
    tau = P.mass * acc + np.array([0.0, 0.0, P.weight])  # m q̈ = τ − G exactly: d = 0
    tensions = np.linalg.lstsq(w, tau, rcond=None)[0][None]
    obs.reset(1)
    obs.restart(np.array([True]), np.zeros((1, 3)))
    for k in range(200):
        v = (k * DT * acc)[None]
        est = obs.estimate(v)[0]
        obs.update(q, v, tensions)
    np.testing.assert_allclose(est, 0.0, atol=1e-9)


def test_observer_tracks_the_true_wind_force_in_the_paper_scenario():
    env = gym.make("CableRobot-v0", scenario="paper")
    policy = make_policy("msmc", env)
    obs, info = env.reset(seed=0)
    err, force = [], []
    for _ in range(2000):
        action = policy.predict(obs)
        # d̂ at this step estimates the wind force acting now.
        err.append(policy.last_estimate[0] - info["wind_force"])
        force.append(info["wind_force"])
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    err, force = np.array(err[50:]), np.array(force[50:])
    assert np.sqrt((err**2).sum(1).mean()) < 0.1 * np.sqrt((force**2).sum(1).mean())


def test_sliding_surfaces_converge_on_a_calm_circle():
    env = gym.make("CableRobot-v0", scenario="calm")
    for name in ("smc", "msmc-nodob"):
        policy = make_policy(name, env)
        obs, _ = env.reset(seed=0)
        surface = []
        for _ in range(2000):
            o = cable_env.decode_observation(obs)
            if name == "smc":
                s = policy.c * o["error"] + o["error_rate"]
            else:
                s = o["error_rate"] + policy.mu * o["error"]
            surface.append(np.abs(s).max())
            obs, _, terminated, _, _ = env.step(policy.predict(obs))
            assert not terminated
        surface = np.array(surface)
        assert surface[0] > 0.3  # starts 0.3 m off the reference
        # With the winch lag τ_a the sign term keeps s in a band of about n τ_a (ṡ = −n
        # sign(s) acting τ_a late); the smoothed near mode of MSMC has no such band.
        band = 2.0 * float(policy.n) * P.actuator_tau if name == "smc" else 0.0
        assert surface[-1000:].max() < max(0.02, band), name
        assert surface[-1000:].max() < surface[0] / 50, name
        if name == "msmc-nodob":
            assert policy.near[0]  # ends in the integral (near) mode


def test_msmc_switch_is_bumpless_and_its_force_jump_bounded():
    env = gym.make("CableRobot-v0", scenario="offset-start")
    policy = make_policy("msmc", env)
    obs, _ = env.reset(seed=0)
    forces, switches, bounds = [], [], []
    m = P.mass
    for _ in range(600):
        o = cable_env.decode_observation(obs)
        was_near = policy.near.copy() if policy.num_envs else np.array([False])
        action = policy.predict(obs)
        forces.append(policy.last_force[0].copy())
        switched = bool(policy.switched[0])
        switches.append(switched)
        e, de = o["error"][0], o["error_rate"][0]
        if switched and not was_near[0]:  # entered the near mode: s2 == s1
            s1 = de + policy.mu * e
            s2 = de + policy.mu1 * e + policy.mu2 * policy.integral[0]
            np.testing.assert_allclose(s2, s1, atol=1e-12)
        s = np.linalg.norm(de + policy.mu * e)
        bounds.append(
            m * float(policy.mu2) * np.linalg.norm(e)
            + math.sqrt(3) * float(policy.d1 + policy.d3)
            + abs(float(policy.d2 - policy.d4)) * s
            + m * abs(float(policy.mu - policy.mu1)) * np.linalg.norm(de)
        )
        obs, *_ = env.step(action)
    forces, switches = np.array(forces), np.array(switches)
    assert switches.sum() >= 1
    jumps = np.linalg.norm(np.diff(forces, axis=0), axis=1)
    normal = np.median(jumps)
    for k in np.flatnonzero(switches[1:]) + 1:
        assert jumps[k - 1] <= bounds[k] + 5 * normal, (k, jumps[k - 1], bounds[k])


@pytest.mark.parametrize("name", policy_names())
def test_every_policy_keeps_tensions_in_bounds_on_the_paper_scenario(name):
    env = gym.make("CableRobot-v0", scenario="paper")
    policy = make_policy(name, env)
    obs, info = env.reset(seed=1)
    for _ in range(2000):
        action = policy.predict(obs, info=info)
        assert action.dtype == np.float32 and np.abs(action).max() <= 1.0 + 1e-6
        obs, _, terminated, truncated, info = env.step(action)
        assert P.tension_min <= info["tensions"].min() and info["tensions"].max() <= P.tension_max
        assert not terminated, name
        if truncated:
            break
    assert truncated


@pytest.mark.parametrize("scenario", ["paper", "crosswind", "mass-mismatch", "eog"])
def test_msmc_beats_smc_and_msmc_nodob_and_chatters_far_less(scenario):
    seeds = [0, 1, 2]
    rmse, tv = {}, {}
    for name in ("msmc", "msmc-nodob", "smc"):
        result = rollout(make_policy(name, params=P, dt=DT), scenario, seeds)
        assert not any(m["failure_rate"] for m in result.metrics), name
        rmse[name] = np.mean([m["rmse_m"] for m in result.metrics])
        tv[name] = np.mean([m["tension_tv_n_per_s"] for m in result.metrics])
    assert rmse["msmc"] < rmse["msmc-nodob"]
    assert rmse["msmc"] < rmse["smc"]
    assert tv["msmc"] < tv["smc"] / 5


def test_paper_gains_are_as_printed_and_too_weak_to_hold_the_payload():
    assert PAPER_GAINS["msmc"]["mu"] == PAPER_GAINS["msmc"]["mu2"] == 0.1
    assert {PAPER_GAINS["msmc"][k] for k in ("d1", "d2", "d3", "d4")} == {0.01}
    result = rollout(make_policy("msmc", params=P, dt=DT, preset="paper"), "paper", [0])
    assert result.metrics[0]["max_error_m"] > 0.5  # reported in the README


def test_tuned_gains_cover_every_policy_and_come_from_the_train_split():
    doc = tuned_gains()
    assert set(doc["gains"]) == set(policy_names())
    assert set(doc["train_scenarios"]) <= set(scenario_names("train"))
    assert not set(doc["train_scenarios"]) & set(scenario_names("test"))


def test_bad_inputs_give_clear_errors():
    env = gym.make("CableRobot-v0")
    policy = make_policy("msmc", env)
    bad = np.zeros(22, dtype=np.float32)
    bad[3] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        policy.predict(bad)
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("lqr", env)
    with pytest.raises(ValueError, match="no gains for 'pd'"):
        make_policy("pd", env, preset="paper")
    with pytest.raises(ValueError, match="action_mode='tension'"):
        make_policy("msmc", gym.make("CableRobot-v0", action_mode="wrench"))
    with pytest.raises(ValueError, match="privileged"):
        make_policy("oracle", env).predict(np.zeros(22, dtype=np.float32))


def test_batched_policy_equals_one_robot_at_a_time():
    envs = gym.make_vec(
        "CableRobot-v0",
        num_envs=3,
        vectorization_mode="vector_entry_point",
        scenario="dryden-moderate",
    )
    batched = make_policy("msmc", envs)
    singles = [make_policy("msmc", envs) for _ in range(3)]
    obs, _ = envs.reset(seed=7)
    for _ in range(50):
        a = batched.predict(obs)
        for i, pol in enumerate(singles):
            np.testing.assert_array_equal(pol.predict(obs[i]), a[i])
        obs, *_ = envs.step(a)
