"""The compiled physics of whole episodes against ``solve_ivp`` through a gust and the
ramp, and which cable is which: each pulls toward its own pulley.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from formulas import OFF_CENTRE, PULLEYS, gust, ramp
from scipy.integrate import solve_ivp

import cable_env  # noqa: F401  (registers CableRobot-v0)
from baselines import make_policy
from cable_env.sim import dynamics
from cable_env.sim.allocation import static_tensions
from cable_env.sim.params import PlantParams

P = PlantParams()


# ------------------------------------------------------ physics through a gust and ramp
def reference_rhs(cmd: np.ndarray, wind_fn, params: PlantParams = P):
    """docs/design.md §1 written out: state (q, q̇, T), drag on airspeed, first-order winches."""
    drag = 0.5 * params.air_density * params.drag_coefficient * params.area

    def rhs(t, y):
        q, v, tension = y[:3], y[3:6], y[6:10]
        d = PULLEYS - q
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
        v_rel = wind_fn(t) - v
        acc = (u.T @ tension + drag * np.linalg.norm(v_rel) * v_rel) / params.mass
        acc[2] -= params.gravity
        return np.concatenate([v, acc, (cmd - tension) / params.actuator_tau])

    return rhs


def test_env_matches_solve_ivp_through_the_gust_and_the_ramp():
    """3-12 s of ``paper`` under MSMC, replayed open loop against an independent ODE."""
    env = gym.make("CableRobot-v0", scenario="paper")
    policy = make_policy("msmc", env)
    obs, info = env.reset(seed=4)
    infos = [{k: np.copy(v) for k, v in info.items()}]
    for _ in range(1200):
        obs, _, terminated, _, info = env.step(policy.predict(obs))
        assert not terminated
        infos.append({k: np.copy(v) for k, v in info.items()})
    t = np.array([i["t"] for i in infos])
    ws = np.array([i["wind_speed"] for i in infos])
    deterministic = 5.0 + gust(t, 4.0, 3.0, 6.0) + ramp(t, 10.0, 13.0, 3.0, 4.0)
    basis = np.column_stack([np.cos(2 * t), np.sin(2 * t)])
    (a, b), *_ = np.linalg.lstsq(basis, ws - deterministic, rcond=None)

    def wind(time):
        tt = np.array([time])
        v = 5.0 + gust(tt, 4.0, 3.0, 6.0) + ramp(tt, 10.0, 13.0, 3.0, 4.0)
        v = v[0] + a * math.cos(2 * time) + b * math.sin(2 * time)
        return np.array([v, 0.0, 0.0])

    k0, k1 = 300, 1200  # 3 s … 12 s: the gust (4-7 s) and the ramp from 10 s
    y = np.concatenate([infos[k0]["q"], infos[k0]["qd"], infos[k0]["tensions"]])
    for k in range(k0, k1):
        cmd = infos[k + 1]["tensions_cmd"]  # the command held over step k → k + 1
        sol = solve_ivp(
            reference_rhs(cmd, wind),
            (k * 0.01, (k + 1) * 0.01),
            y,
            method="DOP853",
            rtol=1e-10,
            atol=1e-12,
        )
        y = sol.y[:, -1]
    assert np.abs(infos[k1]["q"] - y[:3]).max() < 1e-6
    assert np.abs(infos[k1]["qd"] - y[3:6]).max() < 1e-5
    np.testing.assert_allclose(infos[k1]["tensions"], y[6:], atol=1e-6)
    # The window is not trivial: the gust and ramp pushed the payload around.
    assert ws[k0 : k1 + 1].max() > 10.0


# --------------------------------------------------------------------- cable semantics
@pytest.mark.parametrize("q", OFF_CENTRE)
def test_raising_cable_k_alone_pulls_toward_pulley_k(q):
    q = np.array(q)
    base = static_tensions(q, P).tensions[0]
    for k in range(4):
        raised = base.copy()
        raised[k] += 10.0
        acc = dynamics.accelerations(q, np.zeros(3), raised, np.zeros(3), P)[0]
        toward = (PULLEYS[k] - q) / np.linalg.norm(PULLEYS[k] - q)
        # m Δq̈ = ΔT_k u_k, exactly: the rest of the force balance is unchanged.
        np.testing.assert_allclose(acc, 10.0 / P.mass * toward, atol=1e-10)


@pytest.mark.parametrize("q", OFF_CENTRE[:3])
def test_env_action_k_drives_the_payload_toward_pulley_k(q, write_toml):
    """Through the env: action entry k raises cable k, whose pull points at B_k."""
    path = write_toml(
        f'name = "still"\nduration = 1.0\ntrajectory = "hover"\n'
        f"[trajectory_params]\ncentre = {list(map(float, q))}\n[wind]\nbase = 0.0\n"
    )
    env = gym.make("CableRobot-v0", scenario=str(path))
    p = P

    def to_action(tension):
        return (2 * (tension - p.tension_min) / (p.tension_max - p.tension_min) - 1).astype(
            np.float32
        )

    _, info = env.reset(seed=0)
    hold = info["tensions_cmd"].copy()
    _, _, _, _, still = env.step(to_action(hold))
    for k in range(4):
        raised = hold.copy()
        raised[k] += 40.0
        env.reset(seed=0)
        _, _, _, _, info = env.step(to_action(raised))
        dv = info["qd"] - still["qd"]
        toward = (PULLEYS[k] - np.array(q)) / np.linalg.norm(PULLEYS[k] - np.array(q))
        assert np.dot(dv, toward) / np.linalg.norm(dv) > 0.999


def hand_static_tensions(q: np.ndarray) -> np.ndarray:
    """W T = m g e_z by least squares plus the null direction, λ nearest T_mid (§4)."""
    d = PULLEYS - q
    w = (d / np.linalg.norm(d, axis=1, keepdims=True)).T  # 3 × 4
    f = np.array([0.0, 0.0, P.mass * P.gravity])
    tp = np.linalg.lstsq(w, f, rcond=None)[0]  # minimum-norm solution
    h = np.linalg.svd(w)[2][-1]  # unit null vector
    lam = h @ (np.full(4, 0.5 * (P.tension_min + P.tension_max)) - tp)
    with np.errstate(divide="ignore"):
        lo = np.where(h > 0, (P.tension_min - tp) / h, (P.tension_max - tp) / h)
        hi = np.where(h > 0, (P.tension_max - tp) / h, (P.tension_min - tp) / h)
    lam = np.clip(lam, lo.max(), hi.min())
    return tp + lam * h


@pytest.mark.parametrize("q", OFF_CENTRE)
def test_static_tensions_off_centre_match_a_hand_solution(q):
    q = np.array(q)
    expected = hand_static_tensions(q)
    assert np.ptp(expected) > 1.0  # off centre: the cables differ, so an index swap shows
    np.testing.assert_allclose(static_tensions(q, P).tensions[0], expected, atol=1e-8)
