"""Roll out one episode of CableRobot-v0 with a PD + feedforward force loop.

    python examples/rollout.py [--scenario paper] [--seed 0]

Prints the tracking RMSE, the largest error and the wind the payload met.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import cable_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=cable_env.DEFAULT_SCENARIO)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    try:
        env = gym.make("CableRobot-v0", scenario=args.scenario, action_mode="wrench")
    except (cable_env.ScenarioError, ValueError) as exc:
        raise SystemExit(f"error: {exc}") from None
    obs, info = env.reset(seed=args.seed)
    mass = env.unwrapped.nominal_params.mass
    scale = env.unwrapped.task.wrench_scale
    errors, winds = [], []
    terminated = truncated = False
    while not (terminated or truncated):
        o = cable_env.decode_observation(obs)
        # Desired force beyond gravity: feedforward plus PD on the measured error.
        force = mass * (o["ref_acceleration"] + 40.0 * o["error"] + 12.0 * o["error_rate"])
        obs, _, terminated, truncated, info = env.step((force / scale).astype(np.float32))
        errors.append(info["error_m"])
        winds.append(info["wind_speed"])
    errors = np.array(errors)
    print(
        f"scenario {args.scenario!r}, seed {args.seed}: {len(errors)} steps "
        f"({'failed' if terminated else 'completed'})"
    )
    print(
        f"position RMSE {1000 * np.sqrt(np.mean(errors**2)):.1f} mm, "
        f"max error {1000 * errors.max():.1f} mm, wind speed {min(winds):.1f} to "
        f"{max(winds):.1f} m/s"
    )


if __name__ == "__main__":
    main()
