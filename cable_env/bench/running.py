"""Running policies on scenarios for the commands: what ``evaluate.py --policy`` and the
leaderboard (:mod:`cable_env.bench.board`) share.

A policy is built by a factory ``make_policy(name, params, dt, model=, preset=,
true_params=)`` (:func:`cable_env.bench.policies.make_policy`, or a stand-in in tests);
the audits of the scenarios are computed once and shared by every policy.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Sequence
from typing import Any

from cable_env.bench.commandline import error_message
from cable_env.bench.evaluation import batches, evaluate
from cable_env.bench.policies import policy_name
from cable_env.bench.records import PolicyResult
from cable_env.task.reward import TaskParams

__all__ = [
    "FAILED_RMSE",
    "PolicyFactory",
    "audits",
    "evaluate_policy",
    "named_error",
    "probe_policy",
    "progress",
]

PolicyFactory = Callable[..., Any]

# m: the RMSE a failed episode counts as in a tuning or validation objective, the
# failure bound itself (an episode ends when its error exceeds it).
FAILED_RMSE = TaskParams().max_error


def probe_policy(make_policy: PolicyFactory, name: str, spec: Any, seed: int) -> None:
    """Build a user policy and run it on one observation, so a broken one fails up front."""
    import numpy as np
    from gymnasium.vector import AutoresetMode

    from cable_env.vector_env import CableRobotVectorEnv

    policy = make_policy(name, spec.nominal, spec.plant.dt, true_params=spec.plant)
    envs = CableRobotVectorEnv(1, scenario=spec, autoreset_mode=AutoresetMode.DISABLED)
    try:
        obs, info = envs.reset(seed=[seed])
        policy.reset(1)
        action = np.asarray(
            policy.predict(
                obs,
                deterministic=True,
                episode_start=np.ones(1, bool),
                info=info if getattr(policy, "privileged", False) else None,
            )
        )
    finally:
        envs.close()
    if action.shape != (1, 4) or not np.isfinite(action).all():
        raise ValueError(f"policy {name!r}: its first action is not 4 finite tensions")


def progress(total: int, label: str):
    """A progress bar over ``total`` scenarios (a context manager with ``update(n)``)."""
    from tqdm import tqdm

    # Only for runs of many episodes, and only on a terminal.
    return tqdm(
        total=total,
        desc=label,
        unit="scenario",
        disable=None if total > 2 else True,
        file=sys.stderr,
        leave=False,
    )


def audits(scenarios: Sequence[Any], seeds: Sequence[int]) -> dict[str, Any]:
    """The audit of each scenario on the evaluation seeds: once, shared by every policy."""
    from cable_env.bench.audit import audit_scenario

    return {spec.name: audit_scenario(spec, seeds) for spec in scenarios}


def evaluate_policy(
    name, scenarios, seeds, make_policy, model, preset, bar=None, audits=None, parts=None,
    ladders=(),
):  # fmt: skip
    """One policy on every scenario: the :class:`PolicyResult` with its name and provenance
    (and ``ladders``, the :class:`~cable_env.bench.stress.LadderInfo` of the levels among
    ``scenarios``).

    The scenarios that can share an env (:func:`~cable_env.bench.evaluation.batches`)
    run as one batched :func:`evaluate` each, with one policy built for the batch from
    its first scenario (nominal plant, dt, and true plant: a privileged policy takes
    each robot's true plant from ``prepare``). ``parts`` maps scenario names to their
    :class:`~cable_env.bench.records.ScenarioResult` computed elsewhere (by the Ray
    workers of ``--ray``, on the same batches); they are combined exactly as the ones
    computed here, and nothing runs here.
    """
    done: list[Any] = [None] * len(scenarios)
    privileged, provenance = False, None
    for chunk in batches(scenarios, len(seeds)):
        group = [scenarios[j] for j in chunk]
        first = group[0]
        policy = make_policy(
            name, first.nominal, first.plant.dt, model=model, preset=preset,
            true_params=first.plant,
        )  # fmt: skip
        privileged = bool(getattr(policy, "privileged", False))
        # A user's controller: where its code came from; a learned policy: its model file
        # and how that was trained.
        if hasattr(policy, "provenance"):
            provenance = policy.provenance
        try:
            if parts is not None:
                results = [parts[spec.name] for spec in group]
            else:
                results = evaluate(policy, group, seeds, audits=audits).scenarios
        except (ValueError, FloatingPointError) as exc:
            raise named_error(exc, group, name) from exc
        for j, result in zip(chunk, results, strict=True):
            done[j] = result
        if bar is not None:
            bar.update(len(chunk))
    result = PolicyResult.combine(
        done, policy=policy_name(name), privileged=privileged, provenance=provenance
    )
    return dataclasses.replace(result, ladders=tuple(ladders))


def named_error(exc: BaseException, group: Sequence[Any], policy: str) -> ValueError:
    """The error of a batch of scenarios as one line naming the scenario and the policy.

    A message that names one of the batch's scenarios already (a metric's) gets the
    policy after that name; any other names the batch's scenario, or its first and last.
    """
    message = error_message(exc)
    for spec in group:
        where = f"scenario {spec.name!r}"
        if message.startswith(where):
            return ValueError(message.replace(where, f"{where} ({policy})", 1))
    if len(group) == 1:
        where = f"scenario {group[0].name!r}"
    else:
        where = f"scenarios {group[0].name!r} … {group[-1].name!r} (a batch of {len(group)})"
    return ValueError(f"{where} ({policy}): {message}")
