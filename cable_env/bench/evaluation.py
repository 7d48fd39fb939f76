"""One evaluator for every policy: batched rollouts on fixed seeds, then the §9 metrics.

A policy is anything with ``reset(num_envs)`` and ``predict(obs, deterministic,
episode_start, info)`` returning tension actions (:class:`baselines.policy.Policy`).
All seeds of a scenario run together as one native vector env, robot i seeded with
``seeds[i]`` exactly as a single env ``reset(seed=seeds[i])`` would be. Actions are
deterministic. ``info`` is handed to ``predict`` so that a policy declared privileged
(the oracle) can read the true wind; every other policy ignores it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from cable_env import geometry
from cable_env.bench.metrics import EpisodeTrace, aggregate, episode_metrics
from cable_env.scenarios import ScenarioLike, resolve_scenario
from cable_env.vector_env import CableRobotVectorEnv

__all__ = ["DEFAULT_SEEDS", "Rollout", "evaluate", "rollout", "scenario_hash"]

DEFAULT_SEEDS = (0, 1, 2, 3, 4)
RECORDED = (
    "t",
    "q",
    "qd",
    "q_ref",
    "qd_ref",
    "tensions",
    "tensions_cmd",
    "wind_velocity",
    "wind_force",
    "wind_speed",
    "error_m",
)


def scenario_hash(scenario: ScenarioLike) -> str:
    """Short digest of everything that defines a scenario (its dataclass fields)."""
    return hashlib.sha256(repr(scenario).encode()).hexdigest()[:16]


@dataclass
class Rollout:
    """Episodes of one policy on one scenario, one per seed."""

    scenario: str
    seeds: list[int]
    traces: list[EpisodeTrace]
    metrics: list[dict[str, float]]
    steps: np.ndarray  # (N,) steps each episode lasted
    record: dict[str, np.ndarray] = field(default_factory=dict)  # (steps, N, ...) if asked


def rollout(
    policy: Any,
    scenario: str | Path | ScenarioLike,
    seeds: Sequence[int] = DEFAULT_SEEDS,
    record: bool = False,
) -> Rollout:
    """Run ``policy`` on ``scenario`` for each seed in one batched env; score each episode.

    Args:
        policy: batched policy (see module docstring); reset before the run.
        scenario: registered name, TOML path or scenario object.
        seeds: one episode per seed.
        record: also keep the full time series in ``Rollout.record`` (for figures).
    """
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    if n == 0:
        raise ValueError("rollout needs at least one seed")
    spec = resolve_scenario(scenario)
    envs = CableRobotVectorEnv(n, scenario=spec, autoreset_mode=AutoresetMode.DISABLED)
    obs, info = envs.reset(seed=seeds)
    policy.reset(n)
    max_steps = max(s.steps for s in envs.scenarios)
    pulleys = [p.pulleys for p in envs.params]
    shared_pulleys = all(np.array_equal(p, pulleys[0]) for p in pulleys)
    buf = {
        "error": np.zeros((max_steps, n, 3)),
        "velocity_error": np.zeros((max_steps, n, 3)),
        "tensions": np.zeros((max_steps, n, 4)),
        "tensions_cmd": np.zeros((max_steps, n, 4)),
        "length_rates": np.zeros((max_steps, n, 4)),
        "infeasible": np.zeros((max_steps, n), dtype=bool),
        "rewards": np.zeros((max_steps, n)),
    }
    rec = {k: [] for k in RECORDED} if record else {}
    previous_cmd = info["tensions_cmd"].copy()
    alive = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=np.int64)
    failed = np.zeros(n, dtype=bool)
    start = np.ones(n, dtype=bool)
    for k in range(max_steps):
        action = policy.predict(obs, deterministic=True, episode_start=start, info=info)
        start[:] = False
        obs, reward, terminated, truncated, info = envs.step(action)
        buf["error"][k] = info["q_ref"] - info["q"]
        buf["velocity_error"][k] = info["qd_ref"] - info["qd"]
        buf["tensions"][k] = info["tensions"]
        buf["tensions_cmd"][k] = info["tensions_cmd"]
        if shared_pulleys:
            rates = geometry.cable_length_rates(info["q"], info["qd"], pulleys[0])
        else:
            rates = np.vstack(
                [
                    geometry.cable_length_rates(info["q"][i], info["qd"][i], pulleys[i])
                    for i in range(n)
                ]
            )
        buf["length_rates"][k] = rates
        feasible = getattr(policy, "last_feasible", None)
        if feasible is None or np.shape(feasible) != (n,):
            feasible = info["feasible"]
        buf["infeasible"][k] = ~np.asarray(feasible, dtype=bool)
        buf["rewards"][k] = reward
        if record:
            for key in RECORDED:
                rec[key].append(np.array(info[key], dtype=float))
        steps[alive] = k + 1
        failed |= alive & terminated
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    traces, metrics = [], []
    for i in range(n):
        p = envs.params[i]
        length = steps[i]
        trace = EpisodeTrace(
            dt=envs.dt,
            **{key: value[:length, i] for key, value in buf.items()},
            previous_cmd=previous_cmd[i],
            failed=bool(failed[i]),
            tension_min=p.tension_min,
            tension_max=p.tension_max,
            total_steps=envs.scenarios[i].steps,
        )
        traces.append(trace)
        metrics.append(episode_metrics(trace))
    record_arrays = {key: np.array(v) for key, v in rec.items()}
    return Rollout(spec.name, seeds, traces, metrics, steps, record_arrays)


def evaluate(
    policy: Any,
    scenarios: Sequence[str | Path | ScenarioLike],
    seeds: Sequence[int] = DEFAULT_SEEDS,
) -> dict[str, Any]:
    """Score ``policy`` on each scenario and overall.

    Returns ``{"scenarios": {name: {"episodes", "seeds", "scenario_hash", "metrics",
    "per_seed"}}, "overall": {metric: {"mean", "std", "ci95"}}, "episodes",
    "per_episode"}``: ``metrics`` holds mean, std and the 95 % bootstrap interval over
    seeds, ``per_seed`` every episode's value, ``per_episode`` the raw dicts.
    """
    out: dict[str, Any] = {"scenarios": {}, "overall": {}}
    every = []
    for item in scenarios:
        spec = resolve_scenario(item)
        result = rollout(policy, spec, seeds)
        out["scenarios"][spec.name] = {
            "episodes": len(result.metrics),
            "seeds": list(result.seeds),
            "scenario_hash": scenario_hash(spec),
            "metrics": aggregate(result.metrics),
            "per_seed": {k: [m[k] for m in result.metrics] for k in result.metrics[0]},
        }
        every.extend(result.metrics)
    out["overall"] = aggregate(every)
    out["episodes"] = len(every)
    out["per_episode"] = every
    return out
