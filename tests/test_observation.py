"""The observation's sensor noise, measured from observations.

Each channel (:mod:`cable_env.task.observation`) carries the scenario's σ.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from scipy import stats

import cable_env  # noqa: F401  (registers CableRobot-v0)
from baselines import make_policy


# ------------------------------------------------------------------------ sensor noise
def chi2_ok(samples: np.ndarray, sigma: float, alpha: float = 1e-4) -> bool:
    """(n − 1) s² / σ² lies inside the two-sided 1 − α interval of χ²(n − 1)."""
    n = samples.size
    stat = (n - 1) * samples.var(ddof=1) / sigma**2
    return stats.chi2.ppf(alpha / 2, n - 1) < stat < stats.chi2.ppf(1 - alpha / 2, n - 1)


def test_sensor_noise_of_each_channel_has_the_scenarios_sigma():
    env = gym.make("CableRobot-v0", scenario="sensor-noise")
    policy = make_policy("msmc", env)
    obs, info = env.reset(seed=11)
    sensor = env.unwrapped.scenario.sensor
    sigmas = {"position": 0.002, "velocity": 0.02, "tension": 0.5}  # the scenario's file
    assert (sensor.position_std, sensor.velocity_std, sensor.tension_std) == tuple(sigmas.values())
    noise = {k: [] for k in sigmas}
    while True:
        # Observation layout (env docstring): position / 10 m at 6:9, velocity at 9:12,
        # applied tensions / 100 N at 18:22; info holds the true values.
        noise["position"].append(obs[6:9].astype(float) * 10.0 - info["q"])
        noise["velocity"].append(obs[9:12].astype(float) - info["qd"])
        noise["tension"].append(obs[18:22].astype(float) * 100.0 - info["tensions"])
        obs, _, terminated, truncated, info = env.step(policy.predict(obs))
        assert not terminated
        if truncated:
            break
    for name, sigma in sigmas.items():
        x = np.concatenate(noise[name])
        assert x.size >= 6000
        assert chi2_ok(x, sigma), f"{name}: measured σ = {x.std():.4g}, expected {sigma}"
        assert abs(x.mean()) < 4 * sigma / math.sqrt(x.size), f"{name}: biased"
        # White: successive draws are uncorrelated.
        per_axis = np.stack(noise[name])
        lag1 = np.mean([np.corrcoef(c[:-1], c[1:])[0, 1] for c in per_axis.T])
        assert abs(lag1) < 0.05
