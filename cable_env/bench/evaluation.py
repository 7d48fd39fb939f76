"""One evaluator for every policy: batched rollouts on fixed seeds, then the §9 metrics.

A policy is anything with ``reset(num_envs)`` and ``predict(obs, deterministic,
episode_start, info)`` returning tension actions (:class:`baselines.policy.Policy`).
All seeds of a scenario run together as one native vector env, robot i seeded with
``seeds[i]`` exactly as a single env ``reset(seed=seeds[i])`` would be. Actions are
deterministic. The env's ``info`` (true state, true wind force) is handed to ``predict``
only for a policy that declares ``privileged = True`` (``oracle``, ``mpc-oracle``; marked
† on the leaderboard); every other policy gets ``info=None``.

Each episode's physics feasibility comes from the scenario's audit
(:mod:`cable_env.bench.audit`: the reference wrench's capacity margin on the step grid,
over the whole scenario, so a failed episode still has it) or, without an audit, from
``info["reference_margin_n"]`` of the steps lived. The controller's own clipping is
``info["saturated"]`` (the env clipped its request), or-ed with ``not last_feasible``
for a policy that allocates its force itself (the built-in controllers clip inside their
allocator, which the env cannot see); a policy without that attribute is measured by
the env alone. The audit runs once per scenario and is shared by every policy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from cable_env.bench.metrics import EpisodeTrace, check_finite, episode_metrics
from cable_env.bench.records import PolicyResult, ScenarioResult
from cable_env.identity import scenario_hash
from cable_env.scenarios import ScenarioLike, resolve_scenario
from cable_env.sim import geometry
from cable_env.vector_env import CableRobotVectorEnv

__all__ = ["DEFAULT_SEEDS", "Rollout", "evaluate", "rollout", "score_episodes"]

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


@dataclass
class Rollout:
    """Episodes of one policy on one scenario, one per seed."""

    scenario: str
    seeds: list[int]
    traces: list[EpisodeTrace]
    metrics: list[dict[str, float]]
    steps: np.ndarray  # (N,) steps each episode lasted
    record: dict[str, np.ndarray] = field(default_factory=dict)  # (steps, N, ...) if asked


def _audit_margins(audit: Any, seeds: list[int], name: str) -> list[np.ndarray] | None:
    """The audit's per-step reference margin of each seed, in the order of ``seeds``."""
    if audit is None:
        return None
    by_seed = {int(s.seed): np.asarray(s.margin_n, dtype=float) for s in audit.per_seed}
    missing = [s for s in seeds if s not in by_seed]
    if missing:
        raise ValueError(f"the audit of scenario {name!r} does not cover seed {missing[0]}")
    return [by_seed[s] for s in seeds]


def rollout(
    policy: Any,
    scenario: str | Path | ScenarioLike,
    seeds: Sequence[int] = DEFAULT_SEEDS,
    record: bool = False,
    audit: Any = None,
) -> Rollout:
    """Run ``policy`` on ``scenario`` for each seed in one batched env; score each episode.

    Args:
        policy: batched policy (see module docstring); reset before the run.
        scenario: registered name, TOML path or scenario object.
        seeds: one episode per seed.
        record: also keep the full time series in ``Rollout.record`` (for figures).
        audit: the scenario's :class:`~cable_env.bench.audit.ScenarioAudit` covering
            ``seeds``; its margin replaces the env's (same definition, whole scenario).

    Raises:
        ValueError: a metric that is still not finite, naming scenario, seed and metric.
    """
    return _rollout(policy, resolve_scenario(scenario), seeds, record, audit)


def _rollout(
    policy: Any, spec: ScenarioLike, seeds: Sequence[int], record: bool, audit: Any
) -> Rollout:
    """:func:`rollout` of a scenario already resolved (the env gets this very object)."""
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    if n == 0:
        raise ValueError("rollout needs at least one seed")
    margins = _audit_margins(audit, seeds, spec.name)
    envs = CableRobotVectorEnv(n, scenario=spec, autoreset_mode=AutoresetMode.DISABLED)
    obs, info = envs.reset(seed=seeds)
    policy.reset(n)
    # Privileged references take the episodes' true plants (and their wind preview);
    # the true plant never reaches a policy that is not marked privileged.
    prepare = getattr(policy, "prepare", None)
    if callable(prepare) and getattr(policy, "privileged", False):
        prepare(spec, seeds, plants=envs.params)
    max_steps = max(s.steps for s in envs.scenarios)
    pulleys = [p.pulleys for p in envs.params]
    shared_pulleys = all(np.array_equal(p, pulleys[0]) for p in pulleys)
    buf = {
        "error": np.zeros((max_steps, n, 3)),
        "velocity_error": np.zeros((max_steps, n, 3)),
        "tensions": np.zeros((max_steps, n, 4)),
        "tensions_cmd": np.zeros((max_steps, n, 4)),
        "length_rates": np.zeros((max_steps, n, 4)),
        "reference_margin": np.zeros((max_steps, n)),
        "saturated": np.zeros((max_steps, n), dtype=bool),
        "rewards": np.zeros((max_steps, n)),
    }
    rec = {k: [] for k in RECORDED} if record else {}
    previous_cmd = info["tensions_cmd"].copy()
    initial_error = np.asarray(info["q_ref"] - info["q"], dtype=float)
    alive = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=np.int64)
    failed = np.zeros(n, dtype=bool)
    start = np.ones(n, dtype=bool)
    # The env's info carries the true state and wind force: only a policy that declares
    # itself privileged (marked † on the leaderboard) may read it.
    privileged = bool(getattr(policy, "privileged", False))
    for k in range(max_steps):
        action = policy.predict(
            obs, deterministic=True, episode_start=start, info=info if privileged else None
        )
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
        buf["reference_margin"][k] = info["reference_margin_n"]
        # The controller's own clipping: what the env clipped (an action beyond [−1, 1],
        # a wrench-mode allocation out of bounds) or, for a policy that allocates a
        # force itself (``last_feasible``), what its own allocator had to clip.
        saturated = np.asarray(info["saturated"], dtype=bool)
        own = getattr(policy, "last_feasible", None)
        if own is not None and np.shape(own) == (n,):
            saturated = saturated | ~np.asarray(own, dtype=bool)
        buf["saturated"][k] = saturated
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
            initial_error=initial_error[i],
            error_bound=envs.task.max_error,
        )
        if margins is not None:
            trace = replace(trace, reference_margin=margins[i])
        traces.append(trace)
        metrics.append(episode_metrics(trace))
        check_finite(metrics[-1], spec.name, seeds[i])
    record_arrays = {key: np.array(v) for key, v in rec.items()}
    return Rollout(spec.name, seeds, traces, metrics, steps, record_arrays)


def score_episodes(result: Rollout, audit: Any = None, digest: str | None = None) -> ScenarioResult:
    """The :class:`~cable_env.bench.records.ScenarioResult` of a rollout.

    ``audit`` gives the scenario's track and audit entry (None without one), ``digest``
    its :func:`~cable_env.identity.scenario_hash`.
    """
    return ScenarioResult.from_episodes(
        result.scenario, result.seeds, result.metrics, audit, digest
    )


def evaluate(
    policy: Any,
    scenarios: Sequence[str | Path | ScenarioLike],
    seeds: Sequence[int] = DEFAULT_SEEDS,
    audits: Mapping[str, Any] | None = None,
) -> PolicyResult:
    """Score ``policy`` on each scenario and overall.

    Each scenario is resolved here, once, and that object is what the audit, the rollout
    and the env are given.

    Args:
        policy: batched policy (see module docstring).
        scenarios: names, TOML paths or scenario objects.
        seeds: one episode per seed and scenario.
        audits: ``{scenario name: ScenarioAudit}`` covering ``seeds``; a scenario
            missing here is audited now (:func:`cable_env.bench.audit.audit_scenario`).

    Returns:
        The :class:`~cable_env.bench.records.PolicyResult` (no policy name): per
        scenario its description, every metric per seed and their mean, std and 95 %
        bootstrap interval, and ``overall`` the same pooled over every episode.
    """
    from cable_env.bench.audit import audit_scenario

    parts = []
    for item in scenarios:
        spec = resolve_scenario(item)
        audit = (audits or {}).get(spec.name)
        if audit is None:
            audit = audit_scenario(spec, seeds)
        done = _rollout(policy, spec, seeds, record=False, audit=audit)
        parts.append(score_episodes(done, audit, scenario_hash(spec)))
    return PolicyResult.combine(parts)
