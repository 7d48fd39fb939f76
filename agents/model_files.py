"""Stable-Baselines3 model files read without running code from them (``docs/security.md``).

A model zip holds a ``data`` JSON entry and PyTorch weight files (``*.pth``). What JSON
cannot hold (the policy class, the spaces, schedules, the last observation, ...) SB3
stores as a ``:serialized:`` cloudpickle, and unpickling one runs whatever code it names.
:func:`load_model` hands SB3 a ``custom_objects`` replacement for every such entry,
rebuilt from the env and the run's settings, so that none is ever unpickled; SB3 reads
the weights with ``torch.load(weights_only=True)``, which only builds tensors. An entry
this module cannot rebuild is refused, naming it, unless the caller trusts the file
(``--trust-pickle``), when SB3 loads it as it always does.

Every entry's declared size is checked against a cap before anything is read: the zip
reader never produces more bytes than an entry declares, so a small zip that declares a
6 GiB entry is refused instead of being inflated into memory.
"""

from __future__ import annotations

import inspect
import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "ARCHIVE_LIMIT",
    "DATA_LIMIT",
    "archive_sizes",
    "first_line",
    "load_model",
    "pickled_keys",
    "read_data",
    "read_entry",
    "replacements",
    "saved_shape",
]

ARCHIVE_LIMIT = 512 * 2**20  # bytes, uncompressed, of all entries: our models are < 1 MB
DATA_LIMIT = 16 * 2**20  # bytes of the data JSON entry (the shipped model's is 37 kB)

# Entries SB3 rebuilds by itself once they are None: the last observation and episode
# starts at the next reset, the episode-statistics windows at the next learn(), the
# learning-rate schedule from ``learning_rate`` in ``_setup_model``.
TRANSIENT = (
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
    "lr_schedule",
)
# Constructor arguments that change how a model trains, never what its policy computes:
# a model loaded for evaluation gets SB3's defaults, a resumed run its config's values.
TRAINING_ONLY = (
    "learning_rate",
    "clip_range",
    "clip_range_vf",
    "train_freq",
    "action_noise",
    "replay_buffer_class",
    "replay_buffer_kwargs",
    "rollout_buffer_class",
    "rollout_buffer_kwargs",
)
TRUST_HINT = "give --trust-pickle to load it anyway if you trust where the file came from"


def archive_sizes(path: str | Path, limit: int = ARCHIVE_LIMIT) -> dict[str, int]:
    """Each entry of the zip at ``path`` and its uncompressed size, checked against ``limit``.

    Raises:
        ValueError: not a zip, or its entries declare more than ``limit`` bytes in all.
    """
    try:
        with zipfile.ZipFile(path) as z:
            sizes = {info.filename: info.file_size for info in z.infolist()}
    except (OSError, EOFError, RuntimeError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a Stable-Baselines3 model file ({exc})") from None
    total = sum(sizes.values())
    if total > limit:
        name = max(sizes, key=sizes.__getitem__)
        raise ValueError(
            f"{path}: its entries unpack to {total} bytes ({name}: {sizes[name]}), more than "
            f"the {limit} bytes a model file may hold; refused before reading"
        )
    return sizes


def read_entry(path: str | Path, name: str, limit: int = ARCHIVE_LIMIT) -> bytes:
    """The bytes of entry ``name``, refused before reading when it declares over ``limit``."""
    size = archive_sizes(path).get(name)
    if size is None:
        raise ValueError(f"{path}: not a Stable-Baselines3 model file (no {name!r} entry)")
    if size > limit:
        raise ValueError(
            f"{path}: its {name!r} entry unpacks to {size} bytes, more than the {limit} "
            "bytes it may hold; refused before reading"
        )
    try:
        with zipfile.ZipFile(path) as z:
            return z.read(name)
    except (OSError, EOFError, RuntimeError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a Stable-Baselines3 model file ({exc})") from None


def read_data(path: str | Path) -> Any:
    """The parsed ``data`` JSON of a model zip (nothing in it is unpickled)."""
    raw = read_entry(path, "data", DATA_LIMIT)
    try:
        return json.loads(raw)
    except ValueError:  # JSONDecodeError and UnicodeDecodeError
        raise ValueError(f"{path}: malformed model: its 'data' entry is not JSON") from None


def first_line(exc: BaseException) -> str:
    """``Type: first line`` of an exception, without a leading 'Error:' of its own."""
    line = (str(exc).strip().splitlines() or [""])[0].strip()
    if line.lower().startswith("error:"):
        line = line[len("error:") :].strip()
    return f"{type(exc).__name__}: {line}" if line else type(exc).__name__


def pickled_keys(data: Mapping[str, Any]) -> list[str]:
    """The entries of ``data`` that SB3 would unpickle."""
    return [k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v]


def saved_shape(data: Mapping[str, Any], key: str) -> tuple[int, ...] | None:
    """The shape a saved space declares in its JSON description, if it declares one."""
    shape = (data.get(key) or {}).get("_shape") if isinstance(data.get(key), dict) else None
    if isinstance(shape, list) and all(isinstance(n, int) for n in shape):
        return tuple(shape)
    return None


def replacements(
    cls: type,
    path: str | Path,
    data: Mapping[str, Any],
    observation_space: Any,
    action_space: Any,
    settings: Mapping[str, Any] | None = None,
    policy_class: type | None = None,
) -> dict[str, Any]:
    """A ``custom_objects`` value for every pickled entry of ``data``, rebuilt, not unpickled.

    The policy class is ``policy_class``, by default the algorithm's ``MlpPolicy``; the
    spaces are the env's; transient state is left for SB3 to rebuild; training-only
    arguments come from ``settings`` (the run's SB3 keyword arguments) or SB3's defaults,
    as does any entry ``settings`` gives.

    Raises:
        ValueError: an entry that none of these rebuilds (a policy built with classes in
            its ``policy_kwargs``, or anything else a file may carry).
    """
    settings = dict(settings or {})
    defaults = {
        name: p.default
        for name, p in inspect.signature(cls.__init__).parameters.items()
        if name in TRAINING_ONLY and p.default is not inspect.Parameter.empty
    }
    fixed = {
        "policy_class": policy_class or cls.policy_aliases["MlpPolicy"],
        "observation_space": observation_space,
        "action_space": action_space,
        **dict.fromkeys(TRANSIENT),
    }
    out = {}
    for key in pickled_keys(data):
        if key in fixed:
            out[key] = fixed[key]
        elif key in settings:
            out[key] = settings[key]
        elif key in defaults:
            out[key] = defaults[key]
        else:
            raise ValueError(
                f"{path}: its data entry holds a pickled {key!r} that cannot be rebuilt "
                f"without unpickling it, which could run any code; {TRUST_HINT}"
            )
    return out


def load_model(
    cls: type,
    path: str | Path,
    observation_space: Any,
    action_space: Any,
    *,
    settings: Mapping[str, Any] | None = None,
    trust_pickle: bool = False,
    policy_class: type | None = None,
    **load_kwargs: Any,
) -> Any:
    """``cls.load(path, ...)`` with no pickle in the file unpickled (unless ``trust_pickle``).

    Args:
        cls: the SB3 algorithm class (SAC, TD3 or PPO).
        path: the model zip.
        observation_space, action_space: the env's spaces, which replace the saved ones.
        settings: SB3 keyword arguments of the run (a resumed run's config), for the
            training-only entries; None: SB3's defaults (evaluation never trains).
        trust_pickle: load the file as SB3 does, unpickling what it holds.
        policy_class: the policy class to build (one of ours, never the file's), by
            default the algorithm's ``MlpPolicy``.
        load_kwargs: passed to ``cls.load`` (``env``, ``device``, ...).

    Raises:
        ValueError: the file is over the size cap, its ``data`` entry is not a JSON
            table, or it holds a pickle that cannot be rebuilt. Whatever SB3 or torch
            raise on a damaged file passes through.
    """
    archive_sizes(path)
    if trust_pickle:
        return cls.load(path, **load_kwargs)
    data = read_data(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: malformed model: its 'data' entry is not a table")
    objects = replacements(cls, path, data, observation_space, action_space, settings, policy_class)
    return cls.load(path, custom_objects=objects, **load_kwargs)
