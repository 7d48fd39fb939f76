"""MPC: the prediction model against an exact integration, hard bounds, measured tracking."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import baselines.mpc as mpc_module
import cable_env
from baselines import make_policy
from baselines.mpc import MPC, NU, NX, lag_coefficients
from cable_env.bench.evaluation import rollout
from cable_env.scenarios import Scenario, get_scenario
from cable_env.sim.params import PlantParams
from cable_env.sim.trajectories import Hover
from cable_env.sim.wind import WindSpec

P = PlantParams()
DT = P.dt


def calm(trajectory=None, duration=4.0, offset=(0.0, 0.0, 0.0)) -> Scenario:
    base = get_scenario("calm")
    return replace(
        base,
        name="mpc-calm",
        duration=duration,
        trajectory=trajectory if trajectory is not None else base.trajectory,
        initial_offset=offset,
        wind=WindSpec(),
    )


@pytest.mark.parametrize("tau", [0.0, 0.05, 0.2])
def test_one_step_model_matches_an_exact_integration(tau):
    """The QP's step (q, q̇, T, u) → (q⁺, q̇⁺, T⁺) equals solve_ivp of the same ODE."""
    m, w = 5.0, cable_env.sim.geometry.structure_matrix(np.array([[9.0, 5.0, 4.0]]), P)[0]
    f = np.array([3.0, -1.0, -m * P.gravity])  # constant non-cable force
    q0, v0 = np.array([9.0, 5.0, 4.0]), np.array([0.3, -0.2, 0.1])
    t0, u = np.array([20.0, 35.0, 28.0, 40.0]), np.array([60.0, 10.0, 30.0, 25.0])

    def rhs(t, y):
        tens = y[6:] if tau > 0 else u
        dtens = (u - y[6:]) / tau if tau > 0 else np.zeros(4)
        return np.concatenate([y[3:6], (w @ tens + f) / m, dtens])

    exact = solve_ivp(rhs, (0, DT), np.concatenate([q0, v0, t0]), rtol=1e-12, atol=1e-12).y[:, -1]
    a, beta, gamma = lag_coefficients(tau, DT)
    v1 = v0 + DT / m * (w @ (beta * t0 + (1 - beta) * u) + f)
    q1 = q0 + DT * v0 + 0.5 * DT**2 / m * (w @ (gamma * t0 + (1 - gamma) * u) + f)
    np.testing.assert_allclose(q1, exact[:3], atol=1e-12)
    np.testing.assert_allclose(v1, exact[3:6], atol=1e-10)
    if tau > 0:
        np.testing.assert_allclose(a * t0 + (1 - a) * u, exact[6:], atol=1e-9)


@pytest.mark.parametrize(
    "plant", [{}, {"damping": 5.0, "extra_force": (1.5, -2.0, 0.5)}], ids=["bare", "damped"]
)
def test_qp_predicts_the_first_step_of_the_plant(plant):
    """The solved QP's x₁ is where the env puts the payload after the command u₀.

    On the true plant (``mpc-oracle``: no observer lag in the loop) and solved to 1e-9,
    what is left is the model's own error: W frozen over the step and, with ``[plant]
    damping`` c, the force −c·q̇ held over the step: c/m·|q̈|·dt³/6, ≤ 1.7e-6 m for
    |q̈| ≤ 10 m/s². Leaving −c·q̇ out of the model force puts x₁ off by ½dt²·c·|q̇|/m
    (1.6e-5 m here).
    """
    spec = calm(Hover(), duration=0.5, offset=(0.05, -0.02, 0.03))
    spec = replace(spec, plant=replace(spec.plant, **plant))
    c = spec.plant.damping
    atol = 1e-6 + c / spec.plant.mass * 10.0 * DT**3 / 6
    envs = cable_env.vector_env.CableRobotVectorEnv(1, scenario=spec)
    policy = make_policy(
        "mpc-oracle", params=spec.nominal, dt=DT, true_params=spec.plant, eps=1e-9,
        max_iter=100000,
    )  # fmt: skip
    obs, info = envs.reset(seed=[0])
    policy.reset(1)
    for k in range(20):
        action = policy.predict(obs, episode_start=np.array([k == 0]), info=info)
        pb = policy.problems[0]
        x1 = pb.last[NX : 2 * NX]  # deviations in mm, mm/s, N
        q_ref = cable_env.decode_observation(obs)
        q_pred = (q_ref["error"] + q_ref["position"])[0] + q_ref["ref_velocity"][0] * DT
        obs, _, _, _, info = envs.step(action)
        np.testing.assert_allclose(q_pred + x1[:3] / 1000, info["q"][0], atol=atol)


def test_problem_is_built_once_and_only_updated(monkeypatch):
    """One OSQP setup per robot per run; every later step only updates and solves."""
    calls = {"setup": 0, "solve": 0}
    setup, solve = mpc_module._Problem.setup, mpc_module._Problem.solve

    def counted_setup(self, *args):
        calls["setup"] += 1
        return setup(self, *args)

    def counted_solve(self, *args):
        calls["solve"] += 1
        return solve(self, *args)

    monkeypatch.setattr(mpc_module._Problem, "setup", counted_setup)
    monkeypatch.setattr(mpc_module._Problem, "solve", counted_solve)
    spec = calm(duration=0.3)
    policy = make_policy("mpc", params=spec.nominal, dt=DT)
    rollout(policy, spec, [0, 1])
    assert calls == {"setup": 2, "solve": 2 * spec.steps}
    np.testing.assert_array_equal(policy.solver_failures, [0, 0])


def test_bounds_hold_exactly_and_bind_on_a_large_offset():
    """A 1 m offset asks for more than the winches give: the bound binds and holds."""
    spec = calm(Hover(), duration=2.0, offset=(1.0, 0.0, -0.5))
    policy = make_policy("mpc", params=spec.nominal, dt=DT)
    envs = cable_env.vector_env.CableRobotVectorEnv(2, scenario=spec)
    obs, info = envs.reset(seed=[0, 1])
    policy.reset(2)
    commands = []
    for k in range(200):
        obs, _, terminated, _, info = envs.step(
            policy.predict(obs, episode_start=np.full(2, k == 0))
        )
        commands.append(policy.last_command.copy())
        assert not terminated.any()
    commands = np.array(commands)
    assert commands.min() >= P.tension_min and commands.max() <= P.tension_max
    at_bound = np.isclose(commands, P.tension_min) | np.isclose(commands, P.tension_max)
    assert at_bound.any()  # the constraint is active, not just unneeded
    np.testing.assert_array_less(np.abs(info["q"] - info["q_ref"]).max(), 0.05)


@pytest.mark.parametrize(
    ("trajectory", "tol_mm"), [(Hover(), 0.01), (None, 0.2)], ids=["hover", "circle"]
)
def test_tracks_hover_and_circle_in_calm_air(trajectory, tol_mm):
    """Calm air, start on the reference: RMSE below 0.01 mm (hover) and 0.2 mm (circle)."""
    spec = calm(trajectory, duration=4.0)
    result = rollout(make_policy("mpc", params=spec.nominal, dt=DT), spec, [0])
    assert result.metrics[0]["rmse_m"] < tol_mm / 1000


def test_mpc_oracle_previews_the_wind_and_beats_mpc_on_the_paper_wind():
    spec = replace(get_scenario("paper"), duration=6.0)
    rmse = {}
    for name in ("mpc", "mpc-oracle"):
        policy = make_policy(name, params=spec.nominal, dt=DT, true_params=spec.plant)
        result = rollout(policy, spec, [0, 1])
        rmse[name] = np.mean([m["rmse_m"] for m in result.metrics])
        if name == "mpc-oracle":
            assert policy.privileged and policy.winds is not None
            assert policy.winds.shape[:2] == (2, spec.steps + 1)
    assert rmse["mpc-oracle"] < 0.5 * rmse["mpc"]


def test_batched_mpc_equals_one_robot_at_a_time():
    spec = replace(get_scenario("dryden-moderate"), duration=0.4)
    batched = rollout(make_policy("mpc", params=spec.nominal, dt=DT), spec, [3, 4])
    single = rollout(make_policy("mpc", params=spec.nominal, dt=DT), spec, [4])
    np.testing.assert_array_equal(batched.traces[1].error, single.traces[0].error)


def test_bad_mpc_settings_are_clear_errors():
    with pytest.raises(ValueError, match="horizon"):
        MPC(P, DT, horizon=1)
    with pytest.raises(ValueError, match="horizon"):
        MPC(P, DT, horizon=2.5)
    with pytest.raises(ValueError, match="rate_weight"):
        MPC(P, DT, rate_weight=-1.0)
    with pytest.raises(ValueError, match="disturbance"):
        MPC(P, DT, disturbance="none")
    with pytest.raises(ValueError, match="privileged"):
        make_policy("mpc-oracle", params=P, dt=DT).predict(np.zeros(22, dtype=np.float32))
    assert NU == 4


def test_an_infeasible_reference_is_not_the_mpcs_own_clipping():
    """In a wind beyond the winches' capacity the reference allocation clips, the QP's
    command meets its hard bounds: ``last_feasible`` reports the latter (True)."""
    spec = replace(calm(Hover(), duration=0.2), wind=WindSpec(base=45.0, heading_deg=0.0))
    policy = make_policy("mpc", params=spec.nominal, dt=DT)
    envs = cable_env.vector_env.CableRobotVectorEnv(1, scenario=spec)
    obs, info = envs.reset(seed=[0])
    assert info["reference_margin_n"][0] < 0  # no bounded tensions hold the reference
    policy.reset(1)
    for k in range(10):
        obs, _, _, _, info = envs.step(policy.predict(obs, episode_start=np.array([k == 0])))
        assert policy.last_feasible.tolist() == [True]
    np.testing.assert_array_equal(policy.solver_failures, [0])


def test_unsolved_qps_are_counted_per_robot_and_clipping_is_reported(monkeypatch):
    spec = calm(Hover(), duration=0.1, offset=(0.2, 0.0, 0.0))
    capped = make_policy("mpc", params=spec.nominal, dt=DT, max_iter=1)
    rollout(capped, spec, [0, 1])
    # one iteration never meets eps = 1e-5: every step of both robots is counted
    np.testing.assert_array_equal(capped.solver_failures, [spec.steps, spec.steps])
    # a first command 1 N above T_max is clipped: the controller's own clipping
    policy = make_policy("mpc", params=spec.nominal, dt=DT)
    policy.reset(1)
    envs = cable_env.vector_env.CableRobotVectorEnv(1, scenario=spec)
    obs, _ = envs.reset(seed=[0])
    monkeypatch.setattr(
        MPC, "_solve_one", lambda self, i, *a: np.full(4, spec.nominal.tension_max + 1.0)
    )
    policy.predict(obs, episode_start=np.array([True]))
    assert policy.last_feasible.tolist() == [False]
    np.testing.assert_array_equal(policy.last_command, np.full((1, 4), P.tension_max))
