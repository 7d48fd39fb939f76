"""What ``--merge`` takes from a results file and a leaderboard: checked per-seed values only.

A results file is a user's claim. Nothing in it is taken on trust (``docs/security.md``):

- it is read with a cap (:data:`RESULTS_FILE_LIMIT`) as strict JSON (no ``NaN``);
- its policy name is a safe name (:func:`cable_env.inputs.name_problem`) that no other
  entry and no registered policy has, in any letter case;
- its seeds are integers, its hashes strings;
- its per-seed values are exactly the known metrics (:data:`cable_env.bench.metrics.METRICS`),
  one JSON number per seed (no string, no ``true``), finite and in the metric's range
  (``failure_rate`` in [0, 1], an RMSE > 0, ...);
- every aggregate (``per_scenario``, ``overall``, the episode count) is recomputed from
  those values, never copied; the scenarios' tracks and audits are the leaderboard's;
- ``privileged`` is a bool, and for a registered name the registry's (the caller's);
- its provenance is kept only up to :data:`PROVENANCE_LIMIT` bytes of JSON.

The policies already on the leaderboard are recomputed the same way from their per-seed
values, so a hand-edited ``leaderboard.json`` cannot carry a forged aggregate either.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cable_env.bench.metrics import METRICS, aggregate
from cable_env.bench.records import PolicyResult, ScenarioResult, episode_label
from cable_env.bench.scoring import TRACK_NAMES
from cable_env.inputs import decode_text, name_problem, read_bytes

__all__ = [
    "PROVENANCE_LIMIT",
    "RESULTS_FILE_LIMIT",
    "board_results",
    "check_board_layout",
    "check_entry_layout",
    "check_entry_name",
    "entry_git_sha",
    "entry_result",
    "read_json",
]

# bytes: a results file of every scenario on 5 seeds is about 100 kB
RESULTS_FILE_LIMIT = 16 * 2**20
PROVENANCE_LIMIT = 16 * 2**10  # bytes of a user policy's provenance, as JSON
MAX_SHORT_TEXT = 64  # characters of a git SHA or a preset name


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")


def read_json(path: str | Path, what: str, limit: int | None = None) -> tuple[dict, str]:
    """The JSON object in ``path`` and the SHA-256 of its bytes (as read, once); at most
    ``limit`` bytes (default :data:`RESULTS_FILE_LIMIT`).

    Raises:
        ValueError: an unreadable, oversized, non-UTF-8 or non-JSON file, ``NaN`` or
            ``Infinity`` in it, or a document that is not an object (naming the file).
    """
    data = read_bytes(path, what, RESULTS_FILE_LIMIT if limit is None else limit)
    try:
        doc = json.loads(decode_text(data, path), parse_constant=_refuse_constant)
    except ValueError as exc:  # JSONDecodeError too
        raise ValueError(f"{path}: the {what} is not JSON ({exc})") from None
    except RecursionError:
        raise ValueError(f"{path}: the {what} is nested too deeply") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: the {what} is not a JSON object")
    return doc, hashlib.sha256(data).hexdigest()


# ------------------------------------------------------------------ checked values
def _kind(value: Any) -> str:
    return "true/false" if isinstance(value, bool) else type(value).__name__


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, dict):
        raise ValueError(f"{where} is a {_kind(value)}, not a JSON object")
    return value


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _seeds(value: Any, where: str) -> list[int]:
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value)
    ):
        raise ValueError(f"{where} must be a list of non-negative integers, got {value!r:.80}")
    if len(set(value)) != len(value):
        raise ValueError(f"{where} lists a seed twice: {value}")
    return list(value)


def _short_text(value: Any) -> str | None:
    """A git SHA or a preset as given, if it is a short string; else None."""
    return value if isinstance(value, str) and len(value) <= MAX_SHORT_TEXT else None


def _metric_values(values: Any, seeds: list[int], where: str) -> dict[str, list[float]]:
    """``{metric: [value per seed]}``: the known metrics exactly, each value checked."""
    values = _mapping(values, where)
    unknown = [k for k in values if k not in METRICS]
    if unknown:
        raise ValueError(f"{where}: unknown metric {str(unknown[0])[:60]!r}")
    out = {}
    for key, metric in METRICS.items():
        if key not in values:
            raise ValueError(f"{where}: no per-seed values of metric {key!r}")
        row = values[key]
        if not isinstance(row, list) or len(row) != len(seeds):
            raise ValueError(
                f"{where}.{key} must be a list of {len(seeds)} numbers (one per seed "
                f"{' '.join(map(str, seeds))}), got a {_kind(row)}"
                + (f" of {len(row)}" if isinstance(row, list) else "")
            )
        for seed, x in zip(seeds, row, strict=True):
            if not _is_number(x):
                raise ValueError(
                    f"{where}.{key}: seed {seed} is a {_kind(x)} {x!r:.40}, not a number"
                )
            if not math.isfinite(x) or not metric.valid.contains(float(x)):
                raise ValueError(f"{where}.{key}: seed {seed} is {x!r}; a {key} is {metric.valid}")
        out[key] = [float(x) for x in row]
    return out


def _result(
    name: str,
    per_seed: Mapping[str, Any],
    scenarios: Mapping[str, Mapping[str, Any]],
    privileged: bool,
    provenance: Any,
    where: str,
) -> PolicyResult:
    """A policy's result recomputed from its checked per-seed values, on ``scenarios``.

    ``where`` prefixes the key paths in messages (``"r.json: "``).
    """
    per_seed = _mapping(per_seed, f"{where}per_seed")
    missing = [s for s in scenarios if s not in per_seed]
    if missing:
        raise ValueError(f"{where}per_seed has no results on scenario {missing[0]!r}")
    extra = [s for s in per_seed if s not in scenarios]
    if extra:
        raise ValueError(f"{where}per_seed: scenario {str(extra[0])[:60]!r} is not scored here")
    parts = []
    for scenario, desc in scenarios.items():
        seeds = desc["seeds"]
        values = _metric_values(per_seed[scenario], seeds, f"{where}per_seed.{scenario}")
        episodes = [{k: v[i] for k, v in values.items()} for i in range(len(seeds))]
        parts.append(
            ScenarioResult(
                name=scenario,
                seeds=tuple(seeds),
                per_seed=values,
                summary=aggregate(episodes, labels=[episode_label(scenario, s) for s in seeds]),
                track=desc["track"],
                audit=desc.get("audit"),
                scenario_hash=desc.get("scenario_hash"),
            )
        )
    return PolicyResult.combine(parts, policy=name, privileged=privileged, provenance=provenance)


def _board_scenarios(board: Mapping[str, Any], where: str) -> dict[str, dict[str, Any]]:
    scenarios = _mapping(board.get("scenarios"), f"{where}: scenarios")
    if not scenarios:
        raise ValueError(f"{where}: the leaderboard has no scenarios")
    out = {}
    for name, desc in scenarios.items():
        desc = _mapping(desc, f"{where}: scenarios.{name}")
        if desc.get("track") not in TRACK_NAMES:
            raise ValueError(f"{where}: scenarios.{name}.track is not one of {TRACK_NAMES}")
        out[name] = {**desc, "seeds": _seeds(desc.get("seeds"), f"{where}: scenarios.{name}.seeds")}
    return out


def check_board_layout(board: Mapping[str, Any], where: str) -> list[str]:
    """The parts of a ``leaderboard.json`` a merge reads, with the right types; returns
    the names of its policies."""
    _mapping(board.get("meta"), f"{where}: meta")
    _board_scenarios(board, where)
    return list(_mapping(board.get("policies"), f"{where}: policies"))


def board_results(board: Mapping[str, Any], where: str) -> dict[str, PolicyResult]:
    """The leaderboard's policies, each recomputed from its checked per-seed values."""
    check_board_layout(board, where)
    scenarios = _board_scenarios(board, where)
    policies = board["policies"]
    out = {}
    for name, entry in policies.items():
        entry = _mapping(entry, f"{where}: policies.{name}")
        if "per_seed" not in entry:
            raise ValueError(
                f"{where}: policy {name!r} has no 'per_seed' (a leaderboard written before "
                "per-seed values were kept); run it again to merge into it"
            )
        privileged = entry.get("privileged", False)
        if not isinstance(privileged, bool):
            raise ValueError(f"{where}: policies.{name}.privileged is not true or false")
        out[name] = _result(
            name, entry["per_seed"], scenarios, privileged, entry.get("provenance"),
            f"{where}: policies.{name}.",
        )  # fmt: skip
    return out


# ------------------------------------------------------------------ the entry
def check_entry_name(name: Any, taken: list[str], registered: list[str], where: str) -> str:
    """The entry's policy name: safe, and no other policy's in any letter case.

    ``MSMC`` beside ``msmc`` would read as a second run of one policy, and a name that
    differs from a registered one only in case would escape the registry's flags.
    """
    problem = name_problem(name)
    if problem is not None:
        raise ValueError(f"{where}: policy name {str(name)[:60]!r} {problem}")
    if name in taken:
        raise ValueError(f"--merge: policy {name!r} is already on the leaderboard")
    for other in [*taken, *registered]:
        if other != name and other.casefold() == name.casefold():
            raise ValueError(
                f"{where}: policy name {name!r} differs from {other!r} only in letter case; "
                f"name it {other!r} or something else"
            )
    return name


def entry_result(
    entry: Mapping[str, Any],
    board: Mapping[str, Any],
    name: str,
    privileged: bool | None,
    where: str,
) -> PolicyResult:
    """The entry's result on the leaderboard's scenarios, recomputed from its per-seed values.

    ``privileged`` is the registry's flag of a registered ``name`` (None for a user's
    policy: the file's flag, a bool, is kept).
    """
    claimed = entry.get("privileged", False)
    if not isinstance(claimed, bool):
        raise ValueError(f"{where}: 'privileged' is a {_kind(claimed)}, not true or false")
    provenance = entry.get("provenance")
    if provenance is not None:
        size = len(json.dumps(provenance))
        if not isinstance(provenance, dict) or size > PROVENANCE_LIMIT:
            raise ValueError(
                f"{where}: 'provenance' must be a JSON object of at most {PROVENANCE_LIMIT} "
                f"bytes (got a {_kind(provenance)} of {size})"
            )
    scenarios = _board_scenarios(board, where)
    return _result(
        name,
        entry["per_seed"],
        scenarios,
        claimed if privileged is None else privileged,
        provenance,
        f"{where}: ",
    )


def check_entry_layout(entry: Mapping[str, Any], where: str) -> None:
    """The parts of a results file ``--merge`` reads, with the right types."""
    for key in ("policy", "scenarios", "per_seed", "meta"):
        if key not in entry:
            raise ValueError(f"{where}: not a results file of evaluate.py --json (no {key!r})")
    meta = _mapping(entry["meta"], f"{where}: meta")
    scenarios = _mapping(entry["scenarios"], f"{where}: scenarios")
    _mapping(entry["per_seed"], f"{where}: per_seed")
    _seeds(meta.get("seeds"), f"{where}: meta.seeds")
    hashes = meta.get("scenario_hashes")
    if hashes is not None:
        hashes = _mapping(hashes, f"{where}: meta.scenario_hashes")
        for name, digest in hashes.items():
            if not isinstance(digest, str):
                raise ValueError(f"{where}: meta.scenario_hashes.{name} is not a string")
    for name, desc in scenarios.items():
        desc = _mapping(desc, f"{where}: scenarios.{name}")
        _seeds(desc.get("seeds"), f"{where}: scenarios.{name}.seeds")
        if "scenario_hash" in desc and not isinstance(desc["scenario_hash"], (str, type(None))):
            raise ValueError(f"{where}: scenarios.{name}.scenario_hash is not a string")
    if meta.get("preset") is not None and _short_text(meta["preset"]) is None:
        raise ValueError(f"{where}: meta.preset is not a preset name")


def entry_git_sha(entry: Mapping[str, Any]) -> str | None:
    """The git SHA the entry claims, if it is a short string (it is shown, not trusted)."""
    return _short_text(entry["meta"].get("git_sha"))
