"""MPC: the prediction model against an exact integration, hard bounds, measured tracking."""

from __future__ import annotations

import importlib.util
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import baselines.box_qp as box_qp
import cable_env
from baselines import make_policy
from baselines.condensing import condense
from baselines.mpc import MPC, NU, NX, lag_coefficients
from baselines.riccati import lq_minimiser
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
        x1 = policy.last_prediction[0]  # deviations in mm, mm/s, N
        assert x1.shape == (NX,)
        q_ref = cable_env.decode_observation(obs)
        q_pred = (q_ref["error"] + q_ref["position"])[0] + q_ref["ref_velocity"][0] * DT
        obs, _, _, _, info = envs.step(action)
        np.testing.assert_allclose(q_pred + x1[:3] / 1000, info["q"][0], atol=atol)


@pytest.mark.parametrize("check", [True, False])
def test_problem_is_built_once_and_only_updated(monkeypatch, check):
    """One solver per batch per run. Every QP whose unconstrained minimiser leaves the box
    goes to the solver, and only those (all of them without the check)."""
    calls = {"build": 0, "solve": 0, "rows": 0}
    init, solve = box_qp.DaqpBatch.__init__, box_qp.DaqpBatch.solve

    def counted_init(self, *args):
        calls["build"] += 1
        return init(self, *args)

    def counted_solve(self, hess, grad, lo, hi, rows=None):
        calls["solve"] += 1
        calls["rows"] += self.n if rows is None else len(rows)
        return solve(self, hess, grad, lo, hi, rows)

    monkeypatch.setattr(box_qp.DaqpBatch, "__init__", counted_init)
    monkeypatch.setattr(box_qp.DaqpBatch, "solve", counted_solve)
    # robot 0 hovers in calm air; robot 1 starts 1 m off, where the bounds bind at first
    spec = calm(Hover(), duration=1.5)
    envs = cable_env.vector_env.CableRobotVectorEnv(2, scenario=spec)
    _, info = envs.reset(seed=[0, 1])
    start = info["q_ref"][0] + np.array([[0.0, 0.0, 0.0], [1.0, 0.0, -0.5]])
    obs, info = envs.reset(seed=[0, 1], options={"q0": start})
    policy = make_policy("mpc", params=spec.nominal, dt=DT, check_unconstrained=check)
    policy.reset(2)
    for k in range(spec.steps):
        action = policy.predict(obs, episode_start=np.full(2, k == 0))
        obs, *_ = envs.step(action)
    assert calls["build"] == 1
    free = policy.unconstrained_steps
    assert calls["rows"] == 2 * spec.steps - free.sum()
    if check:
        assert free[0] == spec.steps  # nothing binds for robot 0
        assert 0 < free[1] < spec.steps  # robot 1: the solver while the bounds bind
    else:
        np.testing.assert_array_equal(free, [0, 0])
        assert calls["solve"] == spec.steps
    np.testing.assert_array_equal(policy.solver_failures, [0, 0])


PER_ROBOT = {"horizon": 12, "rate_weight": [1e-2, 3e-2, 3e-3], "tension_weight": [1e-3, 0, 1e-2]}


@pytest.mark.parametrize(
    ("name", "settings"),
    [("mpc", {}), ("mpc-oracle", {}), ("mpc", PER_ROBOT)],
    ids=["mpc", "mpc-oracle", "mpc-h12-per-robot-weights"],
)
def test_the_riccati_minimiser_is_the_solvers_answer_inside_the_box(name, settings):
    """On the stages of real MPC steps, the Riccati recursion's minimiser equals DAQP's
    solution of the condensed QP where no bound is active (and the linear solve's), also
    at another horizon with a weight per robot."""
    spec = replace(get_scenario("paper"), duration=1.0)
    envs = cable_env.vector_env.CableRobotVectorEnv(3, scenario=spec)
    obs, info = envs.reset(seed=[0, 1, 2])
    policy = make_policy(
        name, params=spec.nominal, dt=DT, true_params=spec.plant, check_unconstrained=False,
        **settings,
    )  # fmt: skip
    policy.reset(3)
    policy.prepare(spec, [0, 1, 2], plants=envs.params)
    for k in range(40):  # every QP is condensed and sent to the solver
        prev = policy.prev_cmd.copy()
        obs, _, _, _, info = envs.step(
            policy.predict(obs, episode_start=np.full(3, k == 0), info=info)
        )
    a_mat, b_mat, c, hess, grad = policy._work[:5]
    t_ref, x0, lo, hi = policy._work[9], policy._work[11], policy._work[12], policy._work[13]
    ref, ok = box_qp.DaqpBatch(3, hess.shape[1], NU, 1e-9, 1000).solve(
        hess,
        grad,
        lo - 1e3,
        hi + 1e3,  # a box so wide that no bound is active
    )
    assert ok.all()
    for i in range(3):
        z = np.zeros(hess.shape[1])
        w = (policy._w_rate[i, 0, 0], policy._w_ref[i])
        assert lq_minimiser(a_mat[i], b_mat[i], c[i], x0[i], policy._q[i], t_ref[i], prev[i], *w, z)
        scale = np.abs(ref[i]).max()
        np.testing.assert_allclose(z, ref[i], rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(z, np.linalg.solve(hess[i], -grad[i]), rtol=0, atol=1e-9 * scale)
    # input weights that make a stage's Hessian indefinite are reported, not solved
    z = np.zeros(hess.shape[1])
    args = (a_mat[0], b_mat[0], c[0], x0[0], policy._q[0], t_ref[0], prev[0], -1e9, -1e9, z)
    assert not lq_minimiser(*args)
    assert not z.any()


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
    with pytest.raises(ValueError, match="solver"):
        MPC(P, DT, solver="cvxopt")
    with pytest.raises(ValueError, match="estimator"):
        MPC(P, DT, estimator="ukf")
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
    envs = cable_env.vector_env.CableRobotVectorEnv(2, scenario=spec)
    obs, _ = envs.reset(seed=[0, 1])
    policy = make_policy("mpc", params=spec.nominal, dt=DT, check_unconstrained=False)
    policy.reset(2)
    policy.predict(obs, episode_start=np.array([True, True]))
    # robot 1's QP unsolved without an iterate: T_ref,0 is sent and the step counted
    no_answer = lambda self, h, g, lo, hi, rows=None: (  # noqa: E731
        np.where([[False], [True]], np.nan, np.zeros_like(g)),
        np.array([True, False]),
    )
    monkeypatch.setattr(box_qp.DaqpBatch, "solve", no_answer)
    policy.predict(obs)
    np.testing.assert_array_equal(policy.solver_failures, [0, 1])
    assert np.isfinite(policy.last_command).all()
    # a command 1 N above T_max is clipped: the controller's own clipping
    above = lambda self, h, g, lo, hi, rows=None: (  # noqa: E731
        hi + 1.0,
        np.ones(len(g), dtype=bool),
    )
    monkeypatch.setattr(box_qp.DaqpBatch, "solve", above)
    policy.predict(obs)
    assert policy.last_feasible.tolist() == [False, False]
    np.testing.assert_array_equal(policy.last_command, np.full((2, 4), P.tension_max))


def random_box_qps(n: int, size: int = 4 * 20, seed: int = 0):
    """Convex box QPs shaped like the MPC's (SPD Hessian, some bounds active)."""
    rng = np.random.default_rng(seed)
    m = rng.standard_normal((n, size, size))
    hess = m @ m.transpose(0, 2, 1) / size + 1e-2 * np.eye(size)
    grad = 2.0 * rng.standard_normal((n, size))
    lo, hi = -rng.uniform(0.5, 2.0, (n, size)), rng.uniform(0.5, 2.0, (n, size))
    return hess, grad, lo, hi


def kkt_residual(hess, grad, lo, hi, z):
    """Largest violation of the box QP's optimality conditions at z (projected gradient)."""
    step = np.clip(z - (np.einsum("nij,nj->ni", hess, z) + grad), lo, hi)
    return np.abs(step - z).max()


@pytest.mark.parametrize("solver", list(box_qp.SOLVERS))
def test_batched_solve_equals_the_per_robot_solve(solver):
    """A batch of random box QPs: each row is the QP's solution, as solved alone."""
    pytest.importorskip({"proxqp": "proxsuite"}.get(solver, solver))
    hess, grad, lo, hi = random_box_qps(5)
    batch = box_qp.SOLVERS[solver](5, hess.shape[1], NU, 1e-9, 100000)
    z, solved = batch.solve(hess, grad, lo, hi)
    assert solved.all()
    assert (z >= lo - 1e-6).all() and (z <= hi + 1e-6).all()
    assert ((z <= lo + 1e-6) | (z >= hi - 1e-6)).any()  # some bounds are active
    assert kkt_residual(hess, grad, lo, hi, z) < 1e-5
    for i in range(5):
        one = box_qp.SOLVERS[solver](1, hess.shape[1], NU, 1e-9, 100000)
        zi, ok = one.solve(hess[i : i + 1], grad[i : i + 1], lo[i : i + 1], hi[i : i + 1])
        assert ok.all()
        np.testing.assert_allclose(zi[0], z[i], atol=1e-5)
    # and every solver gives DAQP's answer
    ref, _ = box_qp.DaqpBatch(5, hess.shape[1], NU, 1e-9, 100000).solve(hess, grad, lo, hi)
    np.testing.assert_allclose(z, ref, atol=1e-5)


def test_condensed_problem_equals_the_explicit_products():
    """The numba condensing against Γ built stage by stage and ΣΓᵀQΓ, ΣΓᵀQf in numpy."""
    rng = np.random.default_rng(1)
    n, h = 3, 6
    a = np.eye(NX) + 0.1 * rng.standard_normal((n, h, NX, NX))
    b = rng.standard_normal((n, h, NX, NU))
    c, x0, q = rng.standard_normal((n, h, NX)), rng.standard_normal((n, NX)), rng.random((n, NX))
    hess, grad, free = condense(a, b, c, x0, q)
    for i in range(n):
        gam, f = np.zeros((h + 1, NX, NU * h)), np.zeros((h + 1, NX))
        f[0] = x0[i]
        for k in range(h):
            gam[k + 1] = a[i, k] @ gam[k]
            gam[k + 1][:, NU * k : NU * (k + 1)] += b[i, k]
            f[k + 1] = a[i, k] @ f[k] + c[i, k]
        h_ref = sum(gam[k].T @ np.diag(q[i]) @ gam[k] for k in range(1, h + 1))
        g_ref = sum(gam[k].T @ (q[i] * f[k]) for k in range(1, h + 1))
        np.testing.assert_allclose(hess[i], h_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(grad[i], g_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(free[i], f, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("check", [True, False])
def test_mpc_solvers_give_the_same_closed_loop(check):
    """The QP is the same whatever solves it, and whether the unconstrained minimiser is
    tried first: the commands agree to solver tolerance (on ``paper``, and from a 1 m
    offset where the bounds bind)."""
    for spec in (
        replace(get_scenario("paper"), duration=0.3),
        calm(Hover(), duration=0.3, offset=(1.0, 0.0, -0.5)),
    ):
        errors = {}
        for solver in box_qp.SOLVERS:
            if importlib.util.find_spec({"proxqp": "proxsuite"}.get(solver, solver)) is None:
                continue  # an optional candidate that is not installed
            policy = make_policy(
                "mpc", params=spec.nominal, dt=DT, solver=solver, eps=1e-9,
                check_unconstrained=check,
            )  # fmt: skip
            errors[solver] = rollout(policy, spec, [0]).traces[0].error
        reference = make_policy("mpc", params=spec.nominal, dt=DT, check_unconstrained=False)
        expected = rollout(reference, spec, [0]).traces[0].error
        for solver, err in errors.items():
            np.testing.assert_allclose(err, expected, atol=1e-7, err_msg=solver)
