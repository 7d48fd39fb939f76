"""Each wind component against its formula; turbulence statistics; the env's wind."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cable_env  # noqa: F401
from cable_env import layout as L
from cable_env.wind import (
    ExtremeOperatingGust,
    Gust,
    Ramp,
    RandomWind,
    Turbulence,
    WindSpec,
    simulate_turbulence,
)

T = np.array(
    [0.0, 1.0, 3.99, 4.0, 4.75, 5.5, 6.2, 7.0, 7.01, 10.0, 11.5, 13.0, 14.0, 16.0, 16.01, 19.0]
)


def test_gust_matches_paper_eq2():
    g = Gust(start=4.0, period=3.0, amplitude=6.0)
    expected = np.where((T >= 4) & (T <= 7), 3.0 * (1 - np.cos(2 * np.pi * (T - 4) / 3)), 0.0)
    np.testing.assert_allclose(g.speed(T), expected, atol=1e-12)
    assert g.speed(5.5)[0] == pytest.approx(6.0)  # the peak is V_gmax


def test_ramp_matches_paper_eq3():
    r = Ramp(start=10.0, peak=13.0, hold=3.0, amplitude=4.0)
    expected = np.select(
        [(T >= 10) & (T <= 13), (T > 13) & (T <= 16)], [4.0 * (T - 10) / 3, 4.0], 0.0
    )
    np.testing.assert_allclose(r.speed(T), expected, atol=1e-12)


def test_random_matches_paper_eq4():
    w = RandomWind(amplitude=1.0, omega=2.0)
    np.testing.assert_allclose(w.speed(T, r=-0.4, phase=1.1), -0.4 * np.cos(2.0 * T + 1.1))


def test_eog_matches_iec_formula():
    g = ExtremeOperatingGust(start=5.0, amplitude=10.0)
    tau = T - 5.0
    inside = (tau >= 0) & (tau <= 10.5)
    expected = np.where(
        inside,
        -0.37 * 10.0 * np.sin(3 * np.pi * tau / 10.5) * (1 - np.cos(2 * np.pi * tau / 10.5)),
        0.0,
    )
    np.testing.assert_allclose(g.speed(T), expected, atol=1e-12)
    # The gust peaks at +0.74 V_gust half way through.
    assert g.speed(5.0 + 5.25)[0] == pytest.approx(0.74 * 10.0)


def test_spec_sums_components():
    spec = WindSpec(
        base=5.0,
        gusts=(Gust(4, 3, 6), Gust(9, 1, 2)),
        ramp=Ramp(10, 13, 3, 4),
        random=RandomWind(1.0, 2.0),
        eog=ExtremeOperatingGust(2.0, 3.0),
    )
    total = spec.speed(T, random_r=0.5, random_phase=0.3)
    parts = (
        5.0
        + Gust(4, 3, 6).speed(T)
        + Gust(9, 1, 2).speed(T)
        + Ramp(10, 13, 3, 4).speed(T)
        + RandomWind(1.0, 2.0).speed(T, 0.5, 0.3)
        + ExtremeOperatingGust(2.0, 3.0).speed(T)
    )
    np.testing.assert_allclose(total, parts, atol=1e-12)


def test_env_wind_follows_heading_and_turns():
    env = gym.make("CableRobot-v0", scenario="turning-wind")
    env.reset(seed=1)
    sim = env.unwrapped._sim
    spec = env.unwrapped.scenario.wind
    r = sim.wind[0, L.W_RAND_AMP] / sim.wind[0, L.W_RAND_MAX]
    phase = sim.wind[0, L.W_RAND_PHASE]
    assert -1 <= r <= 1 and 0 <= phase <= 2 * np.pi
    action = np.full(4, -0.78, dtype=np.float32)
    for k in range(1, 301):
        _, _, _, _, info = env.step(action)
        t = k * 0.01
        v = spec.speed(t, random_r=r, random_phase=phase)[0]
        psi = np.radians(9.0 * t)
        np.testing.assert_allclose(
            info["wind_velocity"], v * np.array([np.cos(psi), np.sin(psi), 0.0]), atol=1e-12
        )
        assert info["wind_speed"] == pytest.approx(v)


def test_dryden_parameters_match_mil_spec():
    for intensity, su, sw in [
        ("light", 1.46, 0.77),
        ("moderate", 2.91, 1.54),
        ("severe", 4.37, 2.31),
    ]:
        sigma = Turbulence("dryden", intensity).sigma(5.0)
        np.testing.assert_allclose(sigma, [su, su, sw], rtol=0.005)
    np.testing.assert_allclose(Turbulence("dryden").length_scales(), [67.3, 67.3, 10.0], rtol=0.005)


@pytest.mark.parametrize("intensity", ["light", "severe"])
def test_dryden_long_run_std_within_5_percent(intensity):
    spec = WindSpec(base=5.0, turbulence=Turbulence("dryden", intensity))
    rng = np.random.default_rng(42)
    # 400 chains of 120 s (about 9 time constants of u), started at zero: skip 5 T of burn-in.
    samples = simulate_turbulence(spec, 0.01, 12000, rng, chains=400, stationary_start=False)
    time_constants = spec.turbulence_time_constants()
    sigma = spec.turbulence_sigma()
    for axis in range(3):
        burn = int(5 * time_constants[axis] / 0.01)
        std = samples[:, burn:, axis].std()
        assert abs(std / sigma[axis] - 1) < 0.05, (axis, std, sigma[axis])


def test_turbulence_autocorrelation_has_time_constant_l_over_u():
    spec = WindSpec(base=5.0, turbulence=Turbulence("dryden", "moderate"))
    rng = np.random.default_rng(7)
    x = simulate_turbulence(spec, 0.01, 3000, rng, chains=2000)[:, :, 2]  # w: T = 10 m / 5 m/s
    lag = 100  # 1 s
    rho = (x[:, :-lag] * x[:, lag:]).mean() / x.var()
    assert rho == pytest.approx(np.exp(-1.0 / 2.0), abs=0.02)


def test_kaimal_sigma_follows_iec():
    sigma = Turbulence("kaimal", "moderate").sigma(6.0)
    s1 = 0.14 * (0.75 * 6.0 + 5.6)
    np.testing.assert_allclose(sigma, [s1, 0.8 * s1, 0.5 * s1])
    np.testing.assert_allclose(Turbulence("kaimal").length_scales(), [56.7, 18.9, 4.62])


def test_env_turbulence_statistics_and_seeds():
    envs = gym.make_vec(
        "CableRobot-v0",
        num_envs=64,
        vectorization_mode="vector_entry_point",
        scenario="dryden-severe",
    )
    envs.reset(seed=0)
    samples = []
    action = np.full((64, 4), -0.78)
    for _ in range(300):
        _, _, _, _, info = envs.step(action)
        samples.append(info["wind_velocity"].copy())
    w = np.array(samples)  # (300, 64, 3); wind along +x, so z is the vertical turbulence
    sigma_w = Turbulence("dryden", "severe").sigma(5.0)[2]
    # Stationary start: the spread across robots at any time is sigma.
    assert abs(w[:, :, 2].std() / sigma_w - 1) < 0.1
    # Different seeds, different wind.
    assert np.abs(w[:, 0, 2] - w[:, 1, 2]).max() > 0.1


def test_random_component_differs_between_seeds_and_repeats_within():
    def first_winds(seed):
        env = gym.make("CableRobot-v0", scenario="paper")
        env.reset(seed=seed)
        return np.array(
            [env.step(np.full(4, -0.78, dtype=np.float32))[4]["wind_speed"] for _ in range(50)]
        )

    a, b, c = first_winds(0), first_winds(0), first_winds(1)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3
