"""Baseline controllers and the disturbance observer: analytic checks and measured tracking."""

from __future__ import annotations

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import cable_env
from baselines import DisturbanceObserver, make_policy, policy_names, tuned_gains
from baselines.oracle import invert_lag
from baselines.registry import PAPER_GAINS
from cable_env.bench.evaluation import rollout
from cable_env.scenarios import Scenario, get_scenario, scenario_names
from cable_env.sim.params import PlantParams
from cable_env.sim.trajectories import Hover
from cable_env.sim.wind import WindSpec
from cable_env.vector_env import CableRobotVectorEnv

P = PlantParams()
DT = 0.01


def held_still(observer, disturbance_at, steps):
    """Feed the observer a payload at rest whose cables balance gravity minus d(t)."""
    q = np.array([[10.0, 6.0, 5.0]])
    v = np.zeros((1, 3))
    w = cable_env.sim.geometry.structure_matrix(q, P)[0]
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
    w = cable_env.sim.geometry.structure_matrix(q, P)[0]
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


# ----------------------------------------------------------- observer initialisation
def still_in_wind(duration: float = 1.0) -> Scenario:
    """A payload held at rest in a constant 6 m/s wind along +x (no gusts, no noise)."""
    return Scenario(
        name="still-in-wind",
        duration=duration,
        trajectory=Hover(),
        wind=WindSpec(base=6.0, heading_deg=0.0),
    )


def test_observer_step_response_from_a_nonzero_start_is_the_first_order_lag():
    """Started at d̂₀ = d0, a step to d1 gives d̂_k = d1 + (d0 − d1) e^(−c k dt)."""
    c = 15.0
    obs = DisturbanceObserver(P, DT, bandwidth=c)
    d0, d1 = np.array([4.0, -2.0, 1.0]), np.array([-3.0, 5.0, 2.0])
    q, v = np.array([[10.0, 6.0, 5.0]]), np.zeros((1, 3))
    w = cable_env.sim.geometry.structure_matrix(q, P)[0]
    obs.reset(1)
    obs.restart(np.array([True]), v, d0[None])
    est = []
    for _ in range(40):
        est.append(obs.estimate(v)[0].copy())
        tensions = np.linalg.lstsq(w, np.array([0.0, 0.0, P.weight]) - d1, rcond=None)[0]
        obs.update(q, v, tensions[None])
    k = np.arange(40)[:, None]
    np.testing.assert_allclose(est, d1 + (d0 - d1) * np.exp(-c * DT * k), atol=1e-9)


@pytest.mark.parametrize("name", ["msmc", "pd-dob"])
def test_observer_starts_at_the_wind_force_and_the_start_has_no_transient(name):
    spec = still_in_wind()
    envs = CableRobotVectorEnv(1, scenario=spec)
    policy = make_policy(name, params=spec.nominal, dt=DT)
    obs, info = envs.reset(seed=[0])
    policy.reset(1)
    policy.predict(obs, episode_start=np.array([True]))
    wind = info["wind_force"][0]
    np.testing.assert_allclose(wind, [0.5 * 1.25 * 1.2 * 0.5 * 6.0**2, 0, 0])  # ½ρC_dA V²
    # Tolerance: the observation is float32 (tensions to ~1e-6 N), nothing else.
    np.testing.assert_allclose(policy.last_estimate[0], wind, atol=1e-4)
    # The first force is what holds the payload where it is: W(q₀) T₀.
    w0 = cable_env.sim.geometry.structure_matrix(info["q"], P)[0]
    np.testing.assert_allclose(policy.last_force[0], w0 @ info["tensions"][0], atol=1e-4)
    # ... so the payload stays put; started from d̂ = 0 it would be blown off by mm.
    result = rollout(make_policy(name, params=spec.nominal, dt=DT), spec, [0])
    assert result.metrics[0]["max_error_m"] < 1e-5
    zero_start = make_policy(name, params=spec.nominal, dt=DT)
    zero_start.observer.initial_estimate = lambda q, t, a: np.zeros_like(q)
    assert rollout(zero_start, spec, [0]).metrics[0]["max_error_m"] > 1e-3


def test_pd_dob_is_pd_minus_an_independent_observer():
    env = gym.make("CableRobot-v0", scenario="paper")
    gains = {"kp": 900.0, "kd": 300.0}
    pd_dob = make_policy("pd-dob", env, **gains)
    pd = make_policy("pd", env, **gains)
    observer = DisturbanceObserver(P, DT, bandwidth=15.0)
    observer.reset(1)
    obs, _ = env.reset(seed=2)
    for k in range(300):
        o = cable_env.decode_observation(obs[None])
        if k == 0:
            d0 = observer.initial_estimate(o["position"], o["tensions"], o["ref_acceleration"])
            observer.restart(np.array([True]), o["velocity"], d0)
        d_hat = observer.estimate(o["velocity"])
        observer.update(o["position"], o["velocity"], o["tensions"])
        action = pd_dob.predict(obs)
        pd.predict(obs)
        np.testing.assert_allclose(pd_dob.last_force, pd.last_force - d_hat, atol=1e-9)
        obs, *_ = env.step(action)
    assert make_policy("pid-dob", env).observer is not None
    assert make_policy("pid", env).observer is None


# --------------------------------------------------------------------- the oracle
def test_lag_inversion_reaches_the_allocated_tension_in_one_step():
    """Analytic: with T⁺ = a T + (1 − a) T_cmd the inverted command lands on T_des."""
    tau, dt = 0.05, DT
    a = math.exp(-dt / tau)
    applied = np.array([[30.0, 40.0, 50.0, 60.0]])
    desired = np.array([[35.0, 38.0, 55.0, 61.0]])
    cmd = invert_lag(desired, applied, tau, dt, P.tension_min, P.tension_max)
    np.testing.assert_allclose(a * applied + (1 - a) * cmd, desired, rtol=1e-13)
    np.testing.assert_allclose(
        invert_lag(desired, applied, 0.0, dt, P.tension_min, P.tension_max), desired
    )
    # A jump the winch cannot make in one step is clipped to the bound.
    far = invert_lag(np.array([[5.0, 240.0, 50.0, 60.0]]), applied, tau, dt, 5.0, 250.0)
    assert far[0, 0] == 5.0 and far[0, 1] == 250.0


def test_oracle_tension_reaches_its_allocation_after_one_env_step():
    """Through the env's own winch model: applied tension at k + 1 = T_des of step k."""
    spec = replace(get_scenario("slow-winch"), duration=1.0)
    envs = CableRobotVectorEnv(1, scenario=spec)
    policy = make_policy("oracle", params=spec.nominal, dt=DT, true_params=spec.plant)
    obs, info = envs.reset(seed=[0])
    policy.reset(1)
    hits = 0
    for k in range(100):
        action = policy.predict(obs, episode_start=np.array([k == 0]), info=info)
        desired = policy.last_desired.copy()
        obs, _, _, _, info = envs.step(action)
        inside = (info["tensions_cmd"] > P.tension_min) & (info["tensions_cmd"] < P.tension_max)
        if inside.all():
            np.testing.assert_allclose(info["tensions"], desired, atol=1e-6)
            hits += 1
    assert hits > 50


@pytest.mark.parametrize("scenario", ["mass-mismatch", "point-to-point"])
def test_oracle_beats_msmc(scenario):
    spec = replace(get_scenario(scenario), duration=8.0)
    rmse = {}
    for name in ("oracle", "msmc"):
        policy = make_policy(name, params=spec.nominal, dt=DT, true_params=spec.plant)
        rmse[name] = np.mean([m["rmse_m"] for m in rollout(policy, spec, [0, 1]).metrics])
    assert rmse["oracle"] < 0.5 * rmse["msmc"], rmse


def test_oracle_uses_each_robots_true_plant_in_randomised_scenarios():
    spec = replace(get_scenario("random-gusts"), duration=6.0)
    policy = make_policy("oracle", params=spec.nominal, dt=DT)
    result = rollout(policy, spec, [0, 1, 2])
    masses = {p.mass for p in policy.truth.plants}
    assert len(masses) == 3 and 5.0 not in masses
    # The same law told only the nominal 5 kg plant (no per-robot plants) tracks worse.
    blind = make_policy("oracle", params=spec.nominal, dt=DT, true_params=spec.nominal)
    blind.prepare = None
    told = np.mean([m["rmse_m"] for m in result.metrics])
    assert told < 0.8 * np.mean([m["rmse_m"] for m in rollout(blind, spec, [0, 1, 2]).metrics])


# ------------------------------------------------------------- tuning ranges
def log_position(value: float, lo: float, hi: float) -> float:
    return (math.log(value) - math.log(lo)) / (math.log(hi) - math.log(lo))


def test_tuned_gains_sit_inside_their_ranges_or_on_a_documented_floor():
    """Within 2 % of a range's log-space width from an edge fails, unless a floor."""
    doc = tuned_gains()
    assert doc["search_space"] == "log"
    tol = doc["edge_tolerance"]
    assert tol == 0.02
    floors = doc["floors"]
    for name, ranges in doc["search_ranges"].items():
        for gain, (lo, hi) in ranges.items():
            x = log_position(doc["gains"][name][gain], lo, hi)
            assert x < 1 - tol, f"{name}.{gain} at the top of its range"
            if x <= tol:
                assert gain in floors.get(name, {}), f"{name}.{gain} at the bottom of its range"
    for name in ("mpc", "mpc-oracle"):
        for key, values in doc["mpc_grid"].items():
            value = doc["gains"][name][key]
            assert min(values) <= value <= max(values)
            if value in (min(values), max(values)):
                ceiling = value == max(values) and key in doc["mpc_ceilings"]
                assert ceiling, f"{name}.{key} = {value} at the end of its grid"


class _Scripted:
    """A policy that holds mid-range tensions and keeps the ``info`` it is handed."""

    def __init__(self, privileged: bool) -> None:
        self.name = "scripted"
        self.privileged = privileged
        self.seen: list = []

    def reset(self, n: int) -> None:
        self.n = n

    def predict(self, obs, deterministic=True, episode_start=None, info=None):
        self.seen.append(info)
        return np.zeros((self.n, 4), dtype=np.float32)


@pytest.mark.parametrize("privileged", [False, True])
def test_only_a_privileged_policy_is_handed_the_envs_info(privileged):
    spec = still_in_wind(duration=0.05)
    policy = _Scripted(privileged)
    rollout(policy, spec, [0])
    assert len(policy.seen) == spec.steps
    if not privileged:
        assert all(info is None for info in policy.seen)
    else:
        # ½ρC_dA V² along +x at the start, the payload at rest.
        np.testing.assert_allclose(
            policy.seen[0]["wind_force"][0], [0.5 * 1.25 * 1.2 * 0.5 * 6.0**2, 0, 0]
        )
