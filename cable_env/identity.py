"""A scenario's identity: a hash of a canonical, versioned serialisation of its physics.

Two scenarios that simulate alike hash alike, whatever they are called, described or
loaded from: the hash covers the fields that define an episode (duration, reference,
start offset, wind, true and nominal plant, sensors; for a generator, its ranges) and
leaves out ``name``, ``split``, ``description`` and ``source``. So the built-in
``crosswind`` and a copy of its file in another folder, with another description, hash
alike, and a description edit invalidates no results file.

The serialisation is JSON with sorted keys: each dataclass as its class name and its
fields, tuples and arrays as lists, floats exactly (Python's shortest repr round-trips).
An absent optional part (a field that is None or an empty tuple, such as a wind
component a scenario does not use) is left out, so adding a new optional component to
the code keeps every existing scenario's hash; any set value, defaults included, counts,
except for a field added later that marks itself ``identity_omit_default`` in its
metadata (the sensor delay): at its default it is left out too, for the same reason.
A hash carries the version of this format (``v2-`` + 16 hex digits), so a results file
scored with an earlier kind of hash is told apart (:func:`is_current_hash`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from typing import Any

import numpy as np

__all__ = ["IDENTITY_VERSION", "canonical_form", "is_current_hash", "scenario_hash"]

IDENTITY_VERSION = 2
_PREFIX = f"v{IDENTITY_VERSION}-"
# Fields that name or describe a scenario without changing its physics.
_NOT_PHYSICS = frozenset({"name", "split", "description", "source", "ladder"})


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {"type": type(value).__name__}
        for f in dataclasses.fields(value):
            part = getattr(value, f.name)
            if f.name in _NOT_PHYSICS or part is None or part == ():
                continue
            if f.metadata.get("identity_omit_default") and part == f.default:
                continue
            out[f.name] = _plain(part)
        return out
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, (bool, str, type(None))):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        if not math.isfinite(value):
            return repr(value)  # JSON has no inf; the scenario check refuses NaN anyway
        return value
    raise TypeError(f"scenario identity: cannot serialise {type(value).__name__} {value!r}")


def canonical_form(scenario: Any) -> str:
    """The versioned canonical JSON of ``scenario``'s physics (a Scenario or a generator)."""
    body = {"identity_version": IDENTITY_VERSION, "scenario": _plain(scenario)}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)


def scenario_hash(scenario: Any) -> str:
    """``v2-`` and the first 16 hex digits of the SHA-256 of :func:`canonical_form`."""
    return _PREFIX + hashlib.sha256(canonical_form(scenario).encode()).hexdigest()[:16]


def is_current_hash(value: object) -> bool:
    """Whether ``value`` is a hash of this version (not one of an earlier format)."""
    return (
        isinstance(value, str)
        and value.startswith(_PREFIX)
        and len(value) == len(_PREFIX) + 16
        and all(c in "0123456789abcdef" for c in value[len(_PREFIX) :])
    )
