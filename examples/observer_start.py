"""The observer's start: d̂₀ from the measured tensions against d̂₀ = 0, for ``msmc``.

python examples/observer_start.py [SCENARIO_OR_TOML]

Every episode starts with the payload in the reference's motion under tensions that
balance the wind, so d̂₀ = m q̈_d(0) + G − W(q₀) T₀ is the disturbance at t = 0. Starting
from zero instead makes the first 3/c ≈ 0.2 s a transient in which MSMC ignores a wind
it could read off the tensions. Prints RMSE and maximum error (mean and worst over
seeds 0–4) for both starts, tuned gains.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from baselines import make_policy
from cable_env.bench.evaluation import rollout
from cable_env.scenarios import resolve_scenario

SEEDS = (0, 1, 2, 3, 4)
DEFAULT = Path(__file__).with_name("dryden-5ms-moderate-turbulence.toml")


def main(scenario: str | Path = DEFAULT) -> None:
    spec = resolve_scenario(scenario)
    for label, zero_start in (("d̂₀ = 0", True), ("d̂₀ from the tensions", False)):
        policy = make_policy("msmc", params=spec.nominal, dt=spec.plant.dt)
        if zero_start:
            # The ablation: the estimate the observer would start from, replaced by zero.
            policy.observer.initial_estimate = lambda q, t, a: np.zeros_like(q)
        metrics = rollout(policy, spec, SEEDS).metrics
        rmse = 1000 * np.array([m["rmse_m"] for m in metrics])
        peak = 1000 * np.array([m["max_error_m"] for m in metrics])
        print(
            f"{spec.name}, msmc, {label}: RMSE {rmse.mean():.2f} mm, "
            f"max error {peak.mean():.1f} mm (worst seed {peak.max():.1f} mm)"
        )


if __name__ == "__main__":
    main(*sys.argv[1:2])
