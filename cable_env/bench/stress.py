"""The stress track's pieces: ladders as records, their curves, tolerance and limit.

A policy's **tolerance** on a ladder is the highest level such that at it and at every
milder level its episodes fail at most ``failure_limit`` of the time (0: none) and its
RMSE, the mean over the seeds, stays within ``rmse_limit_m`` (1 cm). The ladder's
**feasibility limit** is its highest level whose reference the audit finds feasible at
every step of every seed (``docs/design.md`` §9). Both are levels (the ladder's own
values), with their index in the ladder beside them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "FAILURE_LIMIT",
    "RMSE_LIMIT_M",
    "LadderInfo",
    "curves",
    "feasibility",
    "tolerance",
]

RMSE_LIMIT_M = 0.01  # a level is tolerated while the mean RMSE stays within 1 cm …
FAILURE_LIMIT = 0.0  # … and no episode fails
CURVES = ("rmse_m", "failure_rate", "recovery_time_s")  # per-level means of these metrics


@dataclass(frozen=True)
class LadderInfo:
    """What the scores need of a ladder: its field, levels and level scenarios' names."""

    name: str
    field: str
    levels: tuple[float, ...]
    scenarios: tuple[str, ...]  # ``name@level``, mild to severe

    def __post_init__(self) -> None:
        if len(self.levels) != len(self.scenarios) or len(self.levels) < 1:
            raise ValueError(f"ladder {self.name!r}: one scenario per level")

    @classmethod
    def of(cls, ladder: Any) -> LadderInfo:
        """From a :class:`cable_env.ladders.Ladder`."""
        return cls(ladder.name, ladder.field, tuple(ladder.levels), tuple(ladder.names))

    def to_json(self) -> dict[str, Any]:
        return {"field": self.field, "levels": list(self.levels), "scenarios": list(self.scenarios)}

    @classmethod
    def from_json(cls, name: str, doc: Mapping[str, Any]) -> LadderInfo:
        return cls(
            str(name),
            str(doc["field"]),
            tuple(v if isinstance(v, int) else float(v) for v in doc["levels"]),
            tuple(str(s) for s in doc["scenarios"]),
        )


def curves(
    ladder: LadderInfo, per_seed: Mapping[str, Mapping[str, Sequence[float]]]
) -> dict[str, list[float]]:
    """Per level, the mean over seeds of the RMSE, failure rate and recovery time."""
    return {
        metric: [float(np.mean(per_seed[s][metric])) for s in ladder.scenarios] for metric in CURVES
    }


def tolerance(
    ladder: LadderInfo,
    rmse_m: Sequence[float],
    failure_rate: Sequence[float],
    rmse_limit_m: float = RMSE_LIMIT_M,
    failure_limit: float = FAILURE_LIMIT,
) -> tuple[float | None, int | None]:
    """(level, index) of the tolerance; (None, None) when even the mildest level fails."""
    index = None
    for i, (rmse, fail) in enumerate(zip(rmse_m, failure_rate, strict=True)):
        if not (math.isfinite(rmse) and rmse <= rmse_limit_m and fail <= failure_limit):
            break
        index = i
    return (None, None) if index is None else (ladder.levels[index], index)


def feasibility(
    ladder: LadderInfo, scenarios: Mapping[str, Mapping[str, Any]]
) -> tuple[float | None, int | None]:
    """(level, index) of the feasibility limit, from each level's audit in ``scenarios``
    (the result files' ``scenarios`` entries); (None, None) when no level is feasible."""
    index = None
    for i, name in enumerate(ladder.scenarios):
        margin = scenarios[name]["audit"]["min_margin_n"]
        if isinstance(margin, (int, float)) and math.isfinite(margin) and margin >= 0.0:
            index = i
    return (None, None) if index is None else (ladder.levels[index], index)


def ladder_report(
    ladder: LadderInfo,
    per_seed: Mapping[str, Mapping[str, Sequence[float]]],
    scenarios: Mapping[str, Mapping[str, Any]],
    rmse_limit_m: float = RMSE_LIMIT_M,
    failure_limit: float = FAILURE_LIMIT,
) -> dict[str, Any]:
    """One policy on one ladder: ``{field, levels, scenarios, feasibility_limit,
    feasibility_index, tolerance, tolerance_index, rmse_m, failure_rate,
    recovery_time_s}`` (the ``ladders`` entry of ``evaluate.py --json``)."""
    c = curves(ladder, per_seed)
    limit, limit_index = feasibility(ladder, scenarios)
    tol, tol_index = tolerance(ladder, c["rmse_m"], c["failure_rate"], rmse_limit_m, failure_limit)
    return {
        **ladder.to_json(),
        "feasibility_limit": limit,
        "feasibility_index": limit_index,
        "tolerance": tol,
        "tolerance_index": tol_index,
        **c,
    }
