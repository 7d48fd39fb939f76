"""The wind an episode sees, through ``gym.make`` and ``info``, against the paper's
formulas (eqs. 1–4) and the IEC gust written out here.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from formulas import eog, gust, ramp
from scipy import stats

import cable_env  # noqa: F401  (registers CableRobot-v0)
from baselines import make_policy
from cable_env.sim.params import PlantParams

P = PlantParams()


# ------------------------------------------------------------ the paper's wind, eqs. 1-4
def fit_random(t: np.ndarray, residual: np.ndarray, omega: float) -> tuple[float, float, float]:
    """Least-squares fit of residual = a cos ωt + b sin ωt: (amplitude, phase, worst misfit).

    Eq. 4 is V_nmax R cos(ωt + φ) = V_nmax R (cos φ cos ωt − sin φ sin ωt); the sign of R
    and φ mod π trade places, so the fit returns |V_nmax R| and φ mod π.
    """
    basis = np.column_stack([np.cos(omega * t), np.sin(omega * t)])
    (a, b), *_ = np.linalg.lstsq(basis, residual, rcond=None)
    misfit = float(np.abs(basis @ [a, b] - residual).max()) if len(t) > 2 else 0.0
    return float(np.hypot(a, b)), float(np.arctan2(-b, a) % np.pi), misfit


def run_episode(scenario, seed: int = 0):
    """A whole episode under MSMC; (t, wind velocity, V(t)) at every step, t = 0 included."""
    env = gym.make("CableRobot-v0", scenario=scenario)
    policy = make_policy("msmc", env)
    obs, info = env.reset(seed=seed)
    ts, wv, ws = [info["t"]], [info["wind_velocity"].copy()], [info["wind_speed"]]
    while True:
        obs, _, terminated, truncated, info = env.step(policy.predict(obs))
        ts.append(info["t"])
        wv.append(info["wind_velocity"].copy())
        ws.append(info["wind_speed"])
        assert not terminated, f"the episode failed at t = {info['t']} s"
        if truncated:
            break
    env.close()
    return np.array(ts), np.array(wv), np.array(ws)


def check_heading(t, wv, ws, heading_deg, rate_deg_s=0.0):
    psi = np.radians(heading_deg + rate_deg_s * t)
    expected = ws[:, None] * np.column_stack([np.cos(psi), np.sin(psi), np.zeros_like(t)])
    np.testing.assert_allclose(wv, expected, atol=1e-9)


@pytest.mark.parametrize("scenario,heading", [("paper", 0.0), ("crosswind", 90.0)])
def test_whole_episode_wind_is_the_papers_basic_gust_ramp_random(scenario, heading):
    t, wv, ws = run_episode(scenario, seed=3)
    assert t[-1] == pytest.approx(20.0) and len(t) == 2001
    deterministic = 5.0 + gust(t, 4.0, 3.0, 6.0) + ramp(t, 10.0, 13.0, 3.0, 4.0)
    amplitude, _, misfit = fit_random(t, ws - deterministic, 2.0)
    # Eq. 4's form, with one R and one φ for the whole episode: 1e-9 m/s over 20 s.
    assert misfit < 1e-9
    assert 0.0 < amplitude <= 1.0  # V_nmax |R| with R ~ U(−1, 1), V_nmax = 1 m/s
    # The gust's 6 m/s peak at 5.5 s and the ramp's 4 m/s plateau are in the data.
    assert ws[550] >= 11.0 - amplitude - 1e-9 and ws[1400] >= 9.0 - amplitude - 1e-9
    check_heading(t, wv, ws, heading)


def test_turning_wind_heading_follows_its_rate():
    t, wv, ws = run_episode("turning-wind", seed=1)
    deterministic = 5.0 + gust(t, 4.0, 3.0, 6.0) + ramp(t, 10.0, 13.0, 3.0, 4.0)
    _, _, misfit = fit_random(t, ws - deterministic, 2.0)
    assert misfit < 1e-9
    check_heading(t, wv, ws, 0.0, 9.0)


def test_repeated_gusts_over_a_whole_episode():
    t, wv, ws = run_episode("repeated-gusts", seed=2)
    deterministic = 5.0 + sum(
        gust(t, *g) for g in [(3.0, 2.0, 6.0), (7.0, 2.5, 8.0), (11.0, 2.0, 7.0), (15.0, 3.0, 9.0)]
    )
    amplitude, _, misfit = fit_random(t, ws - deterministic, 2.0)
    assert misfit < 1e-9 and amplitude <= 1.0
    check_heading(t, wv, ws, 0.0)


def test_extreme_operating_gust_over_a_whole_episode():
    t, wv, ws = run_episode("eog", seed=0)
    np.testing.assert_allclose(ws, 5.0 + eog(t, 5.0, 10.5, 10.0), atol=1e-9)
    # The EOG's dip before the rise: V < 5 m/s early in the window, well above it later.
    assert ws[(t > 5.0) & (t < 7.0)].min() < 4.0 and ws.max() > 10.0
    check_heading(t, wv, ws, 0.0)


def test_all_components_along_an_oblique_heading(write_toml):
    path = write_toml(
        'name = "oblique"\nduration = 20.0\ntrajectory = "circle"\n'
        "[wind]\nheading_deg = 30.0\nbase = 4.0\n"
        "[[wind.gust]]\nstart = 2.5\nperiod = 1.5\namplitude = 5.0\n"
        "[[wind.gust]]\nstart = 3.0\nperiod = 4.0\namplitude = 3.0\n"
        "[wind.ramp]\nstart = 8.2\npeak = 9.7\nhold = 2.35\namplitude = 2.5\n"
        "[wind.random]\namplitude = 1.5\nomega = 1.3\n"
        "[wind.eog]\nstart = 14.0\namplitude = 4.0\nperiod = 5.0\n"
    )
    t, wv, ws = run_episode(str(path), seed=5)
    deterministic = (
        4.0
        + gust(t, 2.5, 1.5, 5.0)
        + gust(t, 3.0, 4.0, 3.0)
        + ramp(t, 8.2, 9.7, 2.35, 2.5)
        + eog(t, 14.0, 5.0, 4.0)
    )
    amplitude, _, misfit = fit_random(t, ws - deterministic, 1.3)
    assert misfit < 1e-9 and 0.0 < amplitude <= 1.5
    check_heading(t, wv, ws, 30.0)


def test_random_component_draws_are_uniform_over_seeds(write_toml):
    """R ~ U(−1, 1) and φ ~ U(0, 2π) per episode: |R| ~ U(0, 1) and φ mod π ~ U(0, π)."""
    path = write_toml(
        'name = "random-only"\nduration = 1.0\ntrajectory = "hover"\n'
        "[wind]\nbase = 0.0\n[wind.random]\namplitude = 2.0\nomega = 3.0\n"
    )
    env = gym.make("CableRobot-v0", scenario=str(path))
    p = P
    radii, phases = [], []
    for seed in range(300):
        _, info = env.reset(seed=seed)
        hold = 2 * (info["tensions_cmd"] - p.tension_min) / (p.tension_max - p.tension_min) - 1
        t, ws = [0.0], [info["wind_speed"]]
        for _ in range(30):
            _, _, _, _, info = env.step(hold.astype(np.float32))
            t.append(info["t"])
            ws.append(info["wind_speed"])
        amplitude, phase, misfit = fit_random(np.array(t), np.array(ws), 3.0)
        assert misfit < 1e-9
        radii.append(amplitude / 2.0)
        phases.append(phase)
    assert max(radii) <= 1.0
    assert stats.kstest(radii, "uniform", args=(0.0, 1.0)).pvalue > 1e-3
    assert stats.kstest(phases, "uniform", args=(0.0, np.pi)).pvalue > 1e-3
