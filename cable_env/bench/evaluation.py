"""One evaluator for every policy: batched rollouts on fixed seeds, then the §9 metrics.

A policy is anything with ``reset(num_envs)`` and ``predict(obs, deterministic,
episode_start, info)`` returning tension actions (:class:`baselines.policy.Policy`).
Every (scenario, seed) pair is one robot of a native vector env, seeded exactly as a
single env of its scenario ``reset(seed=...)`` would be; :func:`evaluate` runs the
scenarios that can share an env together (:func:`batches`), and each scenario's result
is the one of its rollout alone, bit for bit. Actions are deterministic. The env's
``info`` (true state, true wind force) is handed to ``predict`` only for a policy that
declares ``privileged = True`` (``oracle``, ``mpc-oracle``; marked † on the
leaderboard); every other policy gets ``info=None``.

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
from cable_env.scenarios import ScenarioLike, episode_steps, resolve_scenario
from cable_env.sim import geometry
from cable_env.simulation import real_actions
from cable_env.vector_env import CableRobotVectorEnv

__all__ = [
    "BATCH_ROBOT_STEPS",
    "DEFAULT_BATCH",
    "DEFAULT_SEEDS",
    "Rollout",
    "batches",
    "evaluate",
    "rollout",
    "score_episodes",
]

DEFAULT_SEEDS = (0, 1, 2, 3, 4)
# The default cap of one env of :func:`evaluate`: robots, and robot-steps of traces
# (about 160 bytes each, so 2²⁰ of them hold about 170 MB).
DEFAULT_BATCH = 512
BATCH_ROBOT_STEPS = 2**20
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
    return _rollout_many(policy, [resolve_scenario(scenario)], seeds, record, [audit])[0]


def _rollout_many(
    policy: Any,
    specs: Sequence[ScenarioLike],
    seeds: Sequence[int],
    record: bool,
    audits: Sequence[Any],
) -> list[Rollout]:
    """:func:`rollout` of several resolved scenarios at once: one :class:`Rollout` each.

    Every (scenario, seed) pair is one robot of a single vector env, scenario-major
    (robot ``j * len(seeds) + k`` runs ``specs[j]`` with ``seeds[k]``), so the scenarios
    must share the nominal plant, dt and substeps. Robot i is the robot a rollout of its
    scenario alone would run, and the policy treats robots independently: each
    :class:`Rollout` equals the one of its scenario alone, bit for bit. A single scenario
    is handed to the env as this very object.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("rollout needs at least one seed")
    margins = [_audit_margins(a, seeds, spec.name) for spec, a in zip(specs, audits, strict=True)]
    m = len(seeds)
    robot_specs = [spec for spec in specs for _ in seeds]
    robot_seeds = seeds * len(specs)
    if len(specs) == 1:
        envs = CableRobotVectorEnv(m, scenario=specs[0], autoreset_mode=AutoresetMode.DISABLED)
    else:
        envs = CableRobotVectorEnv(
            len(robot_specs),
            scenario=robot_specs,
            autoreset_mode=AutoresetMode.DISABLED,
            per_robot_scenarios=True,
        )
    obs, info = envs.reset(seed=robot_seeds)
    policy.reset(envs.num_envs)
    # Privileged references take the episodes' true plants (and their wind preview);
    # the true plant never reaches a policy that is not marked privileged. ``scenario``
    # is one scenario for every robot, or a list of one per robot.
    prepare = getattr(policy, "prepare", None)
    if callable(prepare) and getattr(policy, "privileged", False):
        if len(specs) == 1:
            prepare(specs[0], seeds, plants=envs.params)
        else:
            prepare(robot_specs, robot_seeds, plants=envs.params)
    run = _run_episodes(policy, envs, obs, info, record)
    done = []
    for j, spec in enumerate(specs):
        robots = range(j * m, (j + 1) * m)
        traces, metrics = [], []
        for k, i in enumerate(robots):
            trace = run.trace(envs, i)
            if margins[j] is not None:
                trace = replace(trace, reference_margin=margins[j][k])
            traces.append(trace)
            metrics.append(episode_metrics(trace))
            check_finite(metrics[-1], spec.name, seeds[k])
        steps = run.steps[robots.start : robots.stop].copy()
        lived = int(steps.max())
        record_arrays = {
            key: v[:lived, robots.start : robots.stop].copy() for key, v in run.record.items()
        }
        done.append(Rollout(spec.name, list(seeds), traces, metrics, steps, record_arrays))
    return done


@dataclass
class _Episodes:
    """What one batched run of :func:`_run_episodes` leaves: per-step buffers and flags."""

    buf: dict[str, np.ndarray]  # (max steps, N, ...) each; row k valid while robot alive
    previous_cmd: np.ndarray  # (N, 4) tension commands at reset, N
    initial_error: np.ndarray  # (N, 3) reference minus position at reset, m
    steps: np.ndarray  # (N,) steps each episode lasted
    failed: np.ndarray  # (N,) bool, ended by termination
    record: dict[str, np.ndarray]  # (loop steps, N, ...) if asked

    def trace(self, envs: CableRobotVectorEnv, i: int) -> EpisodeTrace:
        """Robot ``i``'s episode (views of the buffers, as long as it lived)."""
        p = envs.params[i]
        length = self.steps[i]
        return EpisodeTrace(
            dt=envs.dt,
            **{key: value[:length, i] for key, value in self.buf.items()},
            previous_cmd=self.previous_cmd[i],
            failed=bool(self.failed[i]),
            tension_min=p.tension_min,
            tension_max=p.tension_max,
            total_steps=envs.scenarios[i].steps,
            initial_error=self.initial_error[i],
            error_bound=envs.task.max_error,
        )


def _held(fresh: np.ndarray, last: np.ndarray, ended: np.ndarray) -> np.ndarray:
    """``fresh`` with the rows of ended robots taken from ``last`` (a copy if any)."""
    if not ended.any():
        return fresh
    out = np.array(fresh, copy=True)
    out[ended] = last[ended]
    return out


def _pulley_groups(envs: CableRobotVectorEnv) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(robots, pulleys)`` of the robots sharing each distinct pulley layout."""
    groups: list[tuple[list[int], np.ndarray]] = []
    for i, p in enumerate(envs.params):
        for robots, pulleys in groups:
            if np.array_equal(p.pulleys, pulleys):
                robots.append(i)
                break
        else:
            groups.append(([i], p.pulleys))
    return [(np.array(r), pulleys) for r, pulleys in groups]


def _run_episodes(
    policy: Any, envs: CableRobotVectorEnv, obs: np.ndarray, info: dict, record: bool
) -> _Episodes:
    """Step ``policy`` on ``envs`` (just reset) until every robot's episode has ended.

    A robot whose episode has ended while others run on is fed, from then on, the last
    observation (and info) it was given while alive, never an episode start, and the
    env gets its last action applied while alive: what the policy makes of a diverged
    robot's non-finite state cannot reach the policy or break the batch, and the other
    robots, which the policy treats independently, see nothing of it. A policy with a
    ``hold(ended)`` method is told before each step which robots are held, so it can
    skip their work (their actions are discarded).
    """
    n = envs.num_envs
    max_steps = max(s.steps for s in envs.scenarios)
    pulley_groups = _pulley_groups(envs)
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
    fed_obs, fed_info = obs, info
    sent = np.zeros((n, envs.single_action_space.shape[0]))
    hold = getattr(policy, "hold", None)
    hold = hold if callable(hold) else None
    for k in range(max_steps):
        ended = ~alive
        fed_obs = _held(obs, fed_obs, ended)
        if hold is not None:
            hold(ended)
        if privileged:
            fed_info = {key: _held(v, fed_info[key], ended) for key, v in info.items()}
        action = policy.predict(
            fed_obs,
            deterministic=True,
            episode_start=start,
            info=fed_info if privileged else None,
        )
        start[:] = False
        action = real_actions(action)
        if action.shape == sent.shape:  # any other shape: the env refuses it, as such
            action = _held(action, sent, ended)
            sent = action.copy()  # the policy may reuse the array it returned
        obs, reward, terminated, truncated, info = envs.step(action)
        buf["error"][k] = info["q_ref"] - info["q"]
        buf["velocity_error"][k] = info["qd_ref"] - info["qd"]
        buf["tensions"][k] = info["tensions"]
        buf["tensions_cmd"][k] = info["tensions_cmd"]
        for robots, pulleys in pulley_groups:
            if len(robots) == n:
                buf["length_rates"][k] = geometry.cable_length_rates(info["q"], info["qd"], pulleys)
            else:
                buf["length_rates"][k, robots] = geometry.cable_length_rates(
                    info["q"][robots], info["qd"][robots], pulleys
                )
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
    record_arrays = {key: np.array(v) for key, v in rec.items()}
    return _Episodes(buf, previous_cmd, initial_error, steps, failed, record_arrays)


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
    batch: int | None = None,
) -> PolicyResult:
    """Score ``policy`` on each scenario and overall.

    Each scenario is resolved here, once, and that object is what the audit, the rollout
    and the env are given. Scenarios that can share an env (same nominal plant, control
    step, substeps and episode length) run together, every (scenario, seed) one robot of
    one vector env, in chunks of whole scenarios; each scenario's result is the one of
    its rollout alone, bit for bit (the policy treats robots independently).

    Args:
        policy: batched policy (see module docstring).
        scenarios: names, TOML paths or scenario objects.
        seeds: one episode per seed and scenario.
        audits: ``{scenario name: ScenarioAudit}`` covering ``seeds``; a scenario
            missing here is audited now (:func:`cable_env.bench.audit.audit_scenario`).
        batch: at most this many robots per env (at least one scenario's seeds); None:
            at most :data:`DEFAULT_BATCH` robots and :data:`BATCH_ROBOT_STEPS`
            robot-steps, which bounds the traces held at once to about 170 MB.

    Returns:
        The :class:`~cable_env.bench.records.PolicyResult` (no policy name): per
        scenario its description, every metric per seed and their mean, std and 95 %
        bootstrap interval, in the order of ``scenarios``, and ``overall`` the same
        pooled over every episode.
    """
    from cable_env.bench.audit import audit_scenario

    if batch is not None and (
        isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1
    ):
        raise ValueError(f"batch must be a positive number of robots, got {batch!r}")
    specs = [resolve_scenario(item) for item in scenarios]
    found = [(audits or {}).get(spec.name) for spec in specs]
    found = [
        audit_scenario(s, seeds) if a is None else a for s, a in zip(specs, found, strict=True)
    ]
    parts: list[ScenarioResult | None] = [None] * len(specs)
    for chunk in batches(specs, len(seeds), batch):
        done = _rollout_many(
            policy, [specs[j] for j in chunk], seeds, False, [found[j] for j in chunk]
        )
        for j, result in zip(chunk, done, strict=True):
            parts[j] = score_episodes(result, found[j], scenario_hash(specs[j]))
    return PolicyResult.combine(parts)


def _env_key(spec: ScenarioLike) -> tuple:
    """What scenarios sharing one env must agree on (the episode length too, so that
    no robot waits for a longer episode and the traces are sized by it)."""
    p = spec.plant
    return (p.dt, p.substeps, episode_steps(spec.duration, p.dt))


def batches(
    specs: Sequence[ScenarioLike], num_seeds: int, batch: int | None = None
) -> list[list[int]]:
    """Indices of ``specs`` in chunks that each run as one env of :func:`evaluate`.

    Scenarios join a group with the same nominal plant, dt, substeps and episode length
    (first-seen order, every index once); a group is cut into runs of consecutive
    members of at most ``batch`` robots (``num_seeds`` per scenario, at least one
    scenario per chunk). ``batch`` None: :data:`DEFAULT_BATCH` robots and
    :data:`BATCH_ROBOT_STEPS` robot-steps.
    """
    groups: list[list[int]] = []
    for j, spec in enumerate(specs):
        for group in groups:
            first = specs[group[0]]
            if _env_key(first) == _env_key(spec) and first.nominal == spec.nominal:
                group.append(j)
                break
        else:
            groups.append([j])
    chunks = []
    for group in groups:
        cap = batch
        if cap is None:
            steps = _env_key(specs[group[0]])[2]
            cap = min(DEFAULT_BATCH, BATCH_ROBOT_STEPS // steps)
        per_chunk = max(1, cap // max(1, num_seeds))
        chunks += [group[i : i + per_chunk] for i in range(0, len(group), per_chunk)]
    return chunks
