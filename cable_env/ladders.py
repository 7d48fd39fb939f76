"""Stress ladders: one disturbance swept from mild to severe (``docs/design.md`` §9).

A ladder is a base scenario, one dotted field of it and an ordered list of levels. Each
level is an ordinary scenario named ``LADDER@LEVEL`` (``gust@10``), audited and hashed
like any other and resolvable by that name wherever a scenario name is::

    gym.make("CableRobot-v0", scenario="gust@10")
    python evaluate.py --policy msmc --scenario gust@10

A ladder file is a scenario file (the base) with one more table::

    [ladder]
    name = "my-gusts"                  # optional; default: the scenario's name
    field = "wind.gust[0].amplitude"   # dotted path into the scenario's own fields
    levels = [4.0, 6.0, 8.0, 10.0]     # mild → severe, strictly monotone, finite

Two optional keys serve the built-in ladders (``cable_env/ladder_files``) and anyone
else: ``base = "paper"`` takes the base scenario from the registry instead of the file
(the file then holds only ``[ladder]``), and ``follow = {"sensor.velocity_std" = 10.0}``
sets more fields to a factor times the level (the sensor-noise ladder scales the
velocity and tension noise with the position noise). ``description`` and ``split`` are
optional too (default: the base's).

A path names the scenario file's own keys: tables by name, arrays of tables by index
(``wind.gust[0]`` must exist in the base), and any key the schema allows at the end
(``plant.mass`` needs no ``[plant]`` table in the base).
"""

from __future__ import annotations

import copy
import functools
import itertools
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from cable_env import scenarios
from cable_env.identity import scenario_hash
from cable_env.inputs import name_problem
from cable_env.scenarios import (
    SPLITS,
    Scenario,
    ScenarioError,
    read_document,
    scenario_from_dict,
)

__all__ = [
    "Ladder",
    "get_ladder",
    "ladder_from_dict",
    "ladder_names",
    "load_ladder",
    "read_scenario_file",
]

LADDER_KEYS = ("name", "field", "levels", "base", "follow", "description", "split")
MAX_LEVELS = 64
_PATH = re.compile(r"^[A-Za-z_]\w*(\[\d+\])?(\.[A-Za-z_]\w*(\[\d+\])?)*$")
_PART = re.compile(r"^([A-Za-z_]\w*)(?:\[(\d+)\])?$")


def level_label(level: float) -> str:
    """How a level is written in its scenario's name: the shortest exact form."""
    if isinstance(level, int) or float(level).is_integer():
        return str(int(level))
    text = f"{level:g}"
    return text if float(text) == level else repr(float(level))


@dataclass(frozen=True, eq=False)
class Ladder:
    """A base scenario document, a dotted field and its levels, mild to severe."""

    name: str
    field: str
    levels: tuple[float, ...]
    base: Mapping[str, Any]  # the base scenario's TOML document
    split: str = "test"
    description: str = ""
    follow: Mapping[str, float] = field(default_factory=dict)
    source: str = "<python>"

    @property
    def labels(self) -> list[str]:
        return [level_label(v) for v in self.levels]

    @property
    def names(self) -> list[str]:
        """The level scenarios' names, mild to severe."""
        return [f"{self.name}@{label}" for label in self.labels]

    @functools.cached_property
    def scenarios(self) -> tuple[Scenario, ...]:
        """The level scenarios, mild to severe (built and checked once)."""
        return tuple(self._level(i) for i in range(len(self.levels)))

    def level(self, label: str) -> Scenario:
        """The level scenario whose label is ``label`` (``"10"`` or ``"10.0"``)."""
        for i, (text, value) in enumerate(zip(self.labels, self.levels, strict=True)):
            if label == text or _same_number(label, value):
                return self.scenarios[i]
        raise ScenarioError(
            f"ladder {self.name!r} has no level {label!r}; levels: {', '.join(self.labels)}"
        )

    def _level(self, i: int) -> Scenario:
        value = self.levels[i]
        doc = copy.deepcopy(dict(self.base))
        where = f"{self.source}: field 'ladder.levels[{i}]' ({self.field} = {self.labels[i]})"
        _set(doc, self.field, value, self.source, "ladder.field")
        for path, factor in self.follow.items():
            _set(doc, path, factor * value, self.source, f"ladder.follow.{path}")
        doc["name"] = self.names[i]
        doc["split"] = self.split
        text = f"{self.description} " if self.description else ""
        doc["description"] = f"{text}Ladder {self.name}, level {self.field} = {self.labels[i]}."
        try:
            return scenario_from_dict(doc, source=self.source, ladder=self.name)
        except ScenarioError as exc:
            message = str(exc).removeprefix(f"{self.source}: ")
            for path, key in [(self.field, "ladder.field")] + [
                (p, f"ladder.follow.{p}") for p in self.follow
            ]:
                # An unknown key on the path (the leaf or a table above it) is the path's fault.
                prefixes = [".".join(path.split(".")[: i + 1]) for i in range(path.count(".") + 1)]
                if any(f"field '{pre}': unknown field" in message for pre in prefixes):
                    raise ScenarioError(
                        f"{self.source}: field '{key}': {path!r} is not a field of the "
                        f"scenario ({message})"
                    ) from None
            raise ScenarioError(f"{where}: {message}") from None


def _same_number(text: str, value: float) -> bool:
    try:
        return float(text) == value
    except ValueError:
        return False


def _set(doc: dict[str, Any], path: str, value: float, source: str, key: str) -> None:
    """Set the dotted ``path`` of ``doc`` to ``value``; tables are made as needed, array
    entries must exist."""
    parts = path.split(".")
    node: Any = doc
    for depth, part in enumerate(parts):
        name, index = _PART.match(part).groups()
        last = depth == len(parts) - 1
        if index is None:
            if last:
                node[name] = value
                return
            node = node.setdefault(name, {})
            if not isinstance(node, dict):
                raise ScenarioError(
                    f"{source}: field '{key}': {'.'.join(parts[: depth + 1])} is not a table"
                )
            continue
        entries = node.get(name)
        at = ".".join([*parts[:depth], name])
        if not isinstance(entries, list) or int(index) >= len(entries):
            have = len(entries) if isinstance(entries, list) else 0
            raise ScenarioError(
                f"{source}: field '{key}': {path!r} does not exist in the scenario "
                f"({at} has {have} entr{'y' if have == 1 else 'ies'})"
            )
        if last:
            raise ScenarioError(f"{source}: field '{key}': {path!r} names a table, not a number")
        node = entries[int(index)]


def _check_path(path: Any, source: str, key: str) -> str:
    if not isinstance(path, str) or not _PATH.match(path):
        raise ScenarioError(
            f"{source}: field '{key}': expected a dotted path such as "
            f"'wind.gust[0].amplitude', got {path!r}"
        )
    if path.split(".")[0].split("[")[0] in ("name", "split", "description"):
        raise ScenarioError(f"{source}: field '{key}': {path!r} is not a physical field")
    return path


def _number(value: Any, source: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(
            f"{source}: field '{key}': expected a number, got {type(value).__name__} {value!r}"
        )
    if not math.isfinite(value):
        raise ScenarioError(f"{source}: field '{key}': must be finite, got {value!r}")
    return value


def ladder_from_dict(data: Mapping[str, Any], source: str = "<dict>", eager: bool = True) -> Ladder:
    """A :class:`Ladder` from a parsed ladder file: the scenario tables plus ``[ladder]``.

    With ``eager`` (a user's file) every level is built and checked here, so a bad level
    is reported before any work, and a built-in ladder's name is refused for other
    levels; the built-in ladders themselves build their levels when first used.
    """
    table = data.get("ladder")
    if not isinstance(table, dict):
        raise ScenarioError(f"{source}: field 'ladder': expected a table ([ladder])")
    for key in table:
        if key not in LADDER_KEYS:
            raise ScenarioError(
                f"{source}: field 'ladder.{key}': unknown field; allowed here: "
                f"{', '.join(sorted(LADDER_KEYS))}"
            )
    rest = {k: v for k, v in data.items() if k != "ladder"}
    if "base" in table:
        if not isinstance(table["base"], str):
            raise ScenarioError(f"{source}: field 'ladder.base': expected a scenario name")
        if rest:
            raise ScenarioError(
                f"{source}: field '{next(iter(rest))}': a ladder with a registered base "
                f"({table['base']!r}) holds only the [ladder] table"
            )
        try:
            rest = scenarios.scenario_document(table["base"])
        except ScenarioError as exc:
            raise ScenarioError(f"{source}: field 'ladder.base': {exc}") from None
    # The base on its own must be a valid scenario: its errors name its own fields.
    base_scenario = scenario_from_dict(rest, source=source)
    name = table.get("name", base_scenario.name)
    problem = name_problem(name)
    if problem is None and "@" in name:
        problem = "must not hold '@' (it separates a ladder's name from a level's)"
    if problem is not None:
        raise ScenarioError(f"{source}: field 'ladder.name': {name!r} {problem}")
    if "field" not in table:
        raise ScenarioError(f"{source}: field 'ladder.field': is required")
    path = _check_path(table["field"], source, "ladder.field")
    levels = table.get("levels")
    if not isinstance(levels, list) or len(levels) < 2:
        raise ScenarioError(
            f"{source}: field 'ladder.levels': expected an array of at least two numbers, "
            f"got {levels!r}"
        )
    if len(levels) > MAX_LEVELS:
        raise ScenarioError(
            f"{source}: field 'ladder.levels': {len(levels)} levels; at most {MAX_LEVELS}"
        )
    levels = [_number(v, source, f"ladder.levels[{i}]") for i, v in enumerate(levels)]
    steps = [b - a for a, b in itertools.pairwise(levels)]
    if not (all(d > 0 for d in steps) or all(d < 0 for d in steps)):
        raise ScenarioError(
            f"{source}: field 'ladder.levels': must be strictly monotone (mild to severe), "
            f"got {levels}"
        )
    labels = [level_label(v) for v in levels]
    if len(set(labels)) != len(labels):
        raise ScenarioError(f"{source}: field 'ladder.levels': two levels share a name {labels}")
    follow = table.get("follow", {})
    if not isinstance(follow, dict):
        raise ScenarioError(f"{source}: field 'ladder.follow': expected a table of factors")
    follow = {
        _check_path(k, source, f"ladder.follow.{k}"): float(
            _number(v, source, f"ladder.follow.{k}")
        )
        for k, v in follow.items()
    }
    if path in follow:
        raise ScenarioError(f"{source}: field 'ladder.follow': {path!r} is the ladder's own field")
    split = table.get("split", base_scenario.split)
    if split not in SPLITS:
        raise ScenarioError(f"{source}: field 'ladder.split': one of {SPLITS}, got {split!r}")
    description = table.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{source}: field 'ladder.description': expected a string")
    ladder = Ladder(
        name=name,
        field=path,
        levels=tuple(levels),
        base=rest,
        split=split,
        description=description,
        follow=follow,
        source=source,
    )
    if eager:
        ladder.scenarios  # noqa: B018  (builds and checks every level now)
        _check_not_a_builtin(ladder, source)
    return ladder


def _check_not_a_builtin(ladder: Ladder, source: str) -> None:
    """A file may hold a built-in ladder itself, not another ladder under its name: its
    levels would share names with the built-in's and mean other episodes."""
    _load_builtins()
    builtin = _LADDERS.get(ladder.name)
    if builtin is None:
        return
    same = [scenario_hash(s) for s in ladder.scenarios] == [
        scenario_hash(s) for s in builtin.scenarios
    ]
    if not same:
        raise ScenarioError(
            f"{source}: field 'ladder.name': {ladder.name!r} is a built-in ladder's name "
            "(its levels would be mistaken for the built-in's); choose another name"
        )


def load_ladder(path: str | Path) -> Ladder:
    """Read a ladder file; any problem raises :class:`ScenarioError` naming file and field."""
    data = read_document(path, "ladder file")
    if "ladder" not in data:
        raise ScenarioError(f"{path}: field 'ladder': a ladder file needs a [ladder] table")
    return ladder_from_dict(data, source=str(path))


def read_scenario_file(path: str | Path) -> Scenario | Ladder:
    """A scenario file, or a ladder file (one with a ``[ladder]`` table)."""
    data = read_document(path)
    if "ladder" in data:
        return ladder_from_dict(data, source=str(path))
    return scenario_from_dict(data, source=str(path))


# --------------------------------------------------------------------------- registry
_LADDERS: dict[str, Ladder] = {}


def _load_builtins() -> None:
    if _LADDERS:
        return
    folder = resources.files("cable_env") / "ladder_files"
    for item in sorted(folder.iterdir(), key=lambda p: p.name):
        if item.name.endswith(".toml"):
            data = tomllib.loads(item.read_text(encoding="utf-8"))
            ladder = ladder_from_dict(data, f"cable_env/ladder_files/{item.name}", eager=False)
            _LADDERS[ladder.name] = ladder


def ladder_names(split: str | None = None) -> list[str]:
    """The built-in ladders' names, optionally of one split, in sorted order."""
    _load_builtins()
    if split is not None and split not in SPLITS:
        raise ScenarioError(f"unknown split {split!r}; use one of {', '.join(SPLITS)}")
    return sorted(n for n, lad in _LADDERS.items() if split is None or lad.split == split)


def get_ladder(name: str) -> Ladder:
    """The built-in ladder called ``name``."""
    _load_builtins()
    if name not in _LADDERS:
        raise ScenarioError(f"unknown ladder {name!r}; built in: {', '.join(sorted(_LADDERS))}")
    return _LADDERS[name]


def level_scenario(name: str) -> Scenario:
    """The scenario ``LADDER@LEVEL`` of a built-in ladder."""
    ladder_name, _, label = name.rpartition("@")
    return get_ladder(ladder_name).level(label)


scenarios.set_level_lookup(level_scenario)
