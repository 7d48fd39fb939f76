"""Typed results of the evaluator, built in one place and read back from their JSON.

- :class:`ScenarioResult`: one policy on one scenario: the scenario's description (track,
  audit, seeds, hash), every metric per seed, and their mean, std and interval.
- :class:`PolicyResult`: one policy on every scenario, with the ``overall`` summary
  pooled over every episode; :meth:`PolicyResult.combine` is the one place that pools.

Their JSON is the layout of ``evaluate.py --json`` (``docs/design.md`` §9)::

    {"policy", "scenarios": {name: {track, audit, episodes, seeds, scenario_hash}},
     "per_scenario": {name: {metric: {mean, std, ci95}}},
     "per_seed": {name: {metric: [value per seed]}}, "overall": {metric: {...}},
     "privileged", "provenance" (a user's policy, or a learned one's model and training),
     "ladders": {name: {field, levels, scenarios, feasibility_limit, tolerance, …}} (if any),
     "episodes", "meta" (if any)}

and the leaderboard keeps the same pieces per policy (:mod:`cable_env.bench.reporting`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from cable_env.bench.metrics import aggregate
from cable_env.bench.stress import LadderInfo, ladder_report

__all__ = ["PolicyResult", "ScenarioResult", "episode_label"]

Summary = dict[str, dict[str, Any]]  # {metric: {"mean", "std", "ci95"}}


def episode_label(scenario: str, seed: int) -> str:
    """How an error names an episode."""
    return f"scenario {scenario!r} seed {seed}"


@dataclass(frozen=True)
class ScenarioResult:
    """One policy's episodes on one scenario, one per seed."""

    name: str
    seeds: tuple[int, ...]
    per_seed: Mapping[str, list[float]]  # {metric: [value per seed]}
    summary: Summary  # over the seeds (:func:`cable_env.bench.metrics.aggregate`)
    track: str | None = None  # from the audit (None without one)
    audit: Mapping[str, Any] | None = None  # ``ScenarioAudit.to_json()``
    scenario_hash: str | None = None

    @classmethod
    def from_episodes(
        cls,
        name: str,
        seeds: Sequence[int],
        episodes: Sequence[Mapping[str, float]],
        audit: Any = None,
        scenario_hash: str | None = None,
    ) -> ScenarioResult:
        """The result of ``episodes`` (metric dicts, one per seed in order).

        Raises:
            ValueError: no episodes, or a non-finite metric (naming scenario and seed).
        """
        if not episodes or len(episodes) != len(seeds):
            raise ValueError(f"scenario {name!r}: one episode per seed, got {len(episodes)}")
        labels = [episode_label(name, s) for s in seeds]
        return cls(
            name=name,
            seeds=tuple(int(s) for s in seeds),
            per_seed={k: [m[k] for m in episodes] for k in episodes[0]},
            summary=aggregate(episodes, labels=labels),
            track=audit.track if audit is not None else None,
            audit=audit.to_json() if audit is not None else None,
            scenario_hash=scenario_hash,
        )

    def episodes(self) -> list[dict[str, float]]:
        """The metric dict of each episode, in the order of :attr:`seeds`."""
        return [{k: v[i] for k, v in self.per_seed.items()} for i in range(len(self.seeds))]

    def labels(self) -> list[str]:
        return [episode_label(self.name, s) for s in self.seeds]

    def describe(self) -> dict[str, Any]:
        """The scenario's entry in ``scenarios`` of the result files."""
        return {
            "track": self.track,
            "audit": self.audit,
            "episodes": len(self.seeds),
            "seeds": list(self.seeds),
            "scenario_hash": self.scenario_hash,
        }

    @classmethod
    def from_json(
        cls,
        name: str,
        entry: Mapping[str, Any],
        summary: Summary,
        per_seed: Mapping[str, list[float]],
    ) -> ScenarioResult:
        """From the ``scenarios``, ``per_scenario`` and ``per_seed`` entries of ``name``."""
        return cls(
            name=name,
            seeds=tuple(int(s) for s in entry["seeds"]),
            per_seed={k: list(v) for k, v in per_seed.items()},
            summary=dict(summary),
            track=entry.get("track"),
            audit=entry.get("audit"),
            scenario_hash=entry.get("scenario_hash"),
        )


@dataclass(frozen=True)
class PolicyResult:
    """One policy on every scenario of a run."""

    scenarios: tuple[ScenarioResult, ...]
    overall: Summary  # pooled over every episode of every scenario
    policy: str | None = None
    privileged: bool = False
    provenance: Any = None  # where a user's controller, or a learned policy's model, came from
    meta: Mapping[str, Any] | None = field(default=None, compare=False)  # run provenance
    ladders: tuple[LadderInfo, ...] = ()  # the ladders whose levels are among the scenarios

    @classmethod
    def combine(
        cls,
        parts: Sequence[ScenarioResult],
        policy: str | None = None,
        privileged: bool = False,
        provenance: Any = None,
    ) -> PolicyResult:
        """The result of ``parts`` (one per scenario, names distinct), pooled overall."""
        names = [p.name for p in parts]
        if not parts or len(set(names)) != len(names):
            raise ValueError(f"a result needs distinct scenarios, got {names}")
        every = [m for p in parts for m in p.episodes()]
        labels = [label for p in parts for label in p.labels()]
        return cls(
            scenarios=tuple(parts),
            overall=aggregate(every, labels=labels),
            policy=policy,
            privileged=bool(privileged),
            provenance=provenance,
        )

    @property
    def episodes(self) -> int:
        return sum(len(s.seeds) for s in self.scenarios)

    @property
    def per_episode(self) -> list[dict[str, float]]:
        """Every episode's metric dict, scenario by scenario."""
        return [m for s in self.scenarios for m in s.episodes()]

    def scenario(self, name: str) -> ScenarioResult:
        for s in self.scenarios:
            if s.name == name:
                return s
        raise KeyError(name)

    def per_scenario(self) -> dict[str, Summary]:
        return {s.name: s.summary for s in self.scenarios}

    def per_seed(self) -> dict[str, Mapping[str, list[float]]]:
        return {s.name: s.per_seed for s in self.scenarios}

    def describe(self) -> dict[str, dict[str, Any]]:
        return {s.name: s.describe() for s in self.scenarios}

    def to_json(self) -> dict[str, Any]:
        """The layout of ``evaluate.py --json`` (see the module docstring)."""
        out: dict[str, Any] = {
            "policy": self.policy,
            "scenarios": self.describe(),
            "per_scenario": self.per_scenario(),
            "per_seed": self.per_seed(),
            "overall": self.overall,
            "privileged": self.privileged,
        }
        if self.provenance is not None:
            out["provenance"] = self.provenance
        if self.ladders:
            scenarios, per_seed = out["scenarios"], out["per_seed"]
            out["ladders"] = {
                lad.name: ladder_report(lad, per_seed, scenarios) for lad in self.ladders
            }
        out["episodes"] = self.episodes
        if self.meta is not None:
            out["meta"] = dict(self.meta)
        return out

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> PolicyResult:
        """From :meth:`to_json`'s layout (a ``--json`` file, or a leaderboard's entry with
        the leaderboard's ``scenarios``)."""
        scenarios = tuple(
            ScenarioResult.from_json(name, entry, doc["per_scenario"][name], doc["per_seed"][name])
            for name, entry in doc["scenarios"].items()
        )
        return cls(
            scenarios=scenarios,
            overall=dict(doc["overall"]),
            policy=doc.get("policy"),
            privileged=bool(doc.get("privileged", False)),
            provenance=doc.get("provenance"),
            meta=doc.get("meta"),
            ladders=tuple(
                LadderInfo.from_json(name, entry)
                for name, entry in (doc.get("ladders") or {}).items()
            ),
        )
