"""The train generator's documented ranges and its reproducibility (:mod:`cable_env.scenarios`)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from formulas import hand_cable_force
from scipy import stats

import cable_env  # noqa: F401  (registers CableRobot-v0)
from cable_env.scenarios import RandomGustScenarios
from cable_env.sim.params import PlantParams

P = PlantParams()


# --------------------------------------------------------------- the train generator
def test_random_gust_generator_draws_its_documented_ranges():
    """Over many resets of ``random-gusts``: each field uniform over its documented range."""
    env = gym.make("CableRobot-v0", scenario="random-gusts")
    draws = []
    for seed in range(600):
        _, info = env.reset(seed=seed)
        s = env.unwrapped.scenario
        draws.append(s)
        # The episode's wind at t = 0 blows along the drawn heading (no turbulence).
        if s.wind.turbulence is None and info["wind_speed"] > 0.1:
            heading = math.degrees(math.atan2(info["wind_velocity"][1], info["wind_velocity"][0]))
            assert (heading - s.wind.heading_deg + 180.0) % 360.0 - 180.0 == pytest.approx(
                0.0, abs=1e-9
            )
            # The drawn mass reaches the physics: the winches start at the tensions that
            # hold m_true g (a circle starts with q̈_d,z = 0, and the wind is horizontal).
            lift = hand_cable_force(info["q"], info["tensions"])[2]
            assert lift == pytest.approx(s.plant.mass * P.gravity, rel=1e-9)
    env.close()

    def uniform(values, lo, hi, name):
        values = np.asarray(values)
        assert values.min() >= lo and values.max() <= hi, name
        assert stats.kstest(values, "uniform", args=(lo, hi - lo)).pvalue > 1e-4, name

    # README / RandomGustScenarios docs: mass 4-7 kg, winch lag 0.02-0.25 s, base wind
    # 2-6 m/s, heading 0-360°, 1-3 gusts of 2-7 m/s over 1-5 s starting in [1, 17] s.
    uniform([s.plant.mass for s in draws], 4.0, 7.0, "mass")
    uniform([s.plant.actuator_tau for s in draws], 0.02, 0.25, "actuator_tau")
    uniform([s.wind.base for s in draws], 2.0, 6.0, "base")
    uniform([s.wind.heading_deg for s in draws], 0.0, 360.0, "heading")
    gusts = [g for s in draws for g in s.wind.gusts]
    uniform([g.amplitude for g in gusts], 2.0, 7.0, "gust amplitude")
    uniform([g.period for g in gusts], 1.0, 5.0, "gust period")
    uniform([g.start for g in gusts], 1.0, 17.0, "gust start")
    counts = np.bincount([len(s.wind.gusts) for s in draws], minlength=4)
    assert counts[0] == 0 and len(counts) == 4
    assert stats.chisquare(counts[1:]).pvalue > 1e-4
    uniform([s.wind.random.amplitude for s in draws], 0.0, 1.5, "random amplitude")
    uniform([s.wind.random.omega for s in draws], 0.5, 3.0, "random omega")
    ramps = [s.wind.ramp for s in draws if s.wind.ramp is not None]
    assert stats.binomtest(len(ramps), len(draws), 0.5).pvalue > 1e-4
    uniform([r.amplitude for r in ramps], 1.0, 3.0, "ramp amplitude")
    turbulent = sum(s.wind.turbulence is not None for s in draws)
    assert stats.binomtest(turbulent, len(draws), 0.3).pvalue > 1e-4
    # Controllers keep the nominal model whatever the draw.
    assert all(s.nominal.mass == 5.0 and s.nominal.actuator_tau == 0.05 for s in draws)


def test_random_gust_generator_is_reproducible_per_seed():
    gen = RandomGustScenarios()
    a = gen.sample(np.random.default_rng(7))
    b = gen.sample(np.random.default_rng(7))
    c = gen.sample(np.random.default_rng(8))
    assert a == b and a != c
