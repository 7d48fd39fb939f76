"""Run folders of ``train.py``: one run per folder, checked settings, safe checkpoints.

- **A folder belongs to one run.** A fresh run refuses a folder that holds another
  run's files (``config.yaml``, ``args.json``, models, ``best.json``, checkpoints, ...),
  so an old ``best_model.zip`` can never sit beside a new ``args.json``. ``--overwrite``
  deletes those files (only those: anything else in the folder is left) and starts
  clean; ``--resume`` continues the run and must agree with its recorded algorithm,
  seed and config.
- **Settings are checked before the folder is touched**: frequencies and sizes are
  positive integers, every ``hyperparameters`` key is an argument of the SB3 class,
  and the replay or rollout buffer fits in the memory available now.
- **Checkpoints are written atomically** (:func:`cable_env.bench.files.save_via`), the
  replay buffer before the model, so a model checkpoint that exists is whole.
  ``--resume`` takes the newest checkpoint that reads back (zip CRCs, ``data``, every
  tensor file) and says which unreadable ones it skipped.
"""

from __future__ import annotations

import difflib
import inspect
import io
import json
import re
import shutil
import sys
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cable_env.bench.files import save_via
from cable_env.bench.memory import memory_available

__all__ = [
    "NothingToDo",
    "TrainingInterrupted",
    "check_settings",
    "checkpoint_paths",
    "claim_folder",
    "discard_fresh_run",
    "load_checkpoint",
    "readable_checkpoints",
    "recorded_args",
    "save_checkpoint",
    "save_model",
]

# What a run writes into its folder (and what --overwrite removes).
RUN_FILES = (
    "config.yaml",
    "args.json",
    "command.txt",
    "model.zip",
    "best_model.zip",
    "best.json",
    "profile.json",
)
RUN_FOLDERS = ("checkpoints", "tb")
RESUME_ARGS = re.compile(r"args_resume_\d+\.json")
CHECKPOINT = re.compile(r"ckpt_(\d+)_steps\.zip")
# Settings that must be positive integers, with what they count.
POSITIVE_INTS = {
    "n_envs": "robots stepped together",
    "eval_freq": "steps between validations",
    "checkpoint_freq": "steps between checkpoints",
    "torch_threads": "torch threads",
}
# Arguments train.py passes to the SB3 constructor itself.
RESERVED_HYPERPARAMETERS = {"seed", "device", "verbose", "tensorboard_log", "policy_kwargs"}
EXTRA_HYPERPARAMETERS = {"td3": {"action_noise_std"}}  # ours, turned into SB3 objects
SB3_DEFAULT_BUFFER = 1_000_000  # SAC/TD3 buffer_size when the config gives none
MEMORY_SHARE = 0.8  # of the memory available now that one run may plan to use


class NothingToDo(Exception):
    """``--resume`` of a run that has already done the steps asked for (exit status 0)."""


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training, after the checkpoint ``path`` (``steps``) was written."""

    def __init__(self, path: Path | None, steps: int) -> None:
        super().__init__(str(path))
        self.path = path
        self.steps = steps


# ------------------------------------------------------------------------ run folder
def _present(out: Path) -> list[str]:
    names = [n for n in RUN_FILES if (out / n).exists()]
    names += [f"{n}/" for n in RUN_FOLDERS if (out / n).exists()]
    if out.is_dir():
        names += sorted(p.name for p in out.iterdir() if RESUME_ARGS.fullmatch(p.name))
    return names


def claim_folder(out: Path, overwrite: bool) -> bool:
    """Make sure a fresh run may write into ``out``; returns whether the folder existed.

    Raises:
        ValueError: ``out`` is a file, or holds another run's files and ``overwrite`` is
            off.
    """
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    found = _present(out)
    if found and not overwrite:
        listed = ", ".join(found[:4]) + (", ..." if len(found) > 4 else "")
        raise ValueError(
            f"{out} already holds a run ({listed}); continue it with --resume, start it "
            "again with --overwrite, or choose another --out"
        )
    for name in found:
        path = out / name.rstrip("/")
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    return out.is_dir()


def discard_fresh_run(out: Path, existed: bool) -> None:
    """Remove what a fresh run wrote before failing to start (and ``out`` if we made it)."""
    for name in _present(out):
        path = out / name.rstrip("/")
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    if not existed and out.is_dir() and not any(out.iterdir()):
        out.rmdir()


def recorded_args(out: Path) -> dict[str, Any]:
    """The ``args.json`` of the run in ``out`` ({} if it has none or it is unreadable)."""
    try:
        data = json.loads((out / "args.json").read_text("utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


# -------------------------------------------------------------------------- settings
def _positive_int(cfg: Mapping[str, Any], key: str, where: str) -> None:
    value = cfg.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(
            f"{where}: {key} ({POSITIVE_INTS[key]}) must be an integer ≥ 1, got {value!r}"
        )


def buffer_bytes(cfg: Mapping[str, Any], algo: str, obs_size: int, act_size: int) -> int:
    """Bytes of the SB3 buffer a config allocates (float32 storage, SB3's layout).

    SAC/TD3: ``buffer_size`` transitions of observation, next observation, action,
    reward, done and timeout. PPO: ``n_steps × n_envs`` of observation, action, reward,
    return, episode start, value, log-probability and advantage.
    """
    hyper = cfg.get("hyperparameters") or {}
    if algo == "ppo":
        per = obs_size + act_size + 6
        return 4 * per * int(hyper.get("n_steps", 2048)) * int(cfg["n_envs"])
    per = 2 * obs_size + act_size + 3
    return 4 * per * int(hyper.get("buffer_size", SB3_DEFAULT_BUFFER))


def check_settings(
    cfg: Mapping[str, Any], algo: str, cls: type, obs_size: int, act_size: int, where: str
) -> None:
    """Refuse settings no run should start with, before its folder is created.

    Raises:
        ValueError: a frequency or size is not a positive integer, ``eval_seeds`` is not
            a list of distinct non-negative integers, a ``hyperparameters`` key is no
            argument of ``cls`` (or one train.py sets itself), or the buffer would not
            fit in memory.
    """
    for key in POSITIVE_INTS:
        _positive_int(cfg, key, where)
    seeds = cfg.get("eval_seeds")
    if (
        not isinstance(seeds, list)
        or not seeds
        or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)
        or len(set(seeds)) != len(seeds)
    ):
        raise ValueError(
            f"{where}: eval_seeds must be a list of distinct non-negative integers, got {seeds!r}"
        )
    kwargs = cfg.get("policy_kwargs")
    if kwargs is not None and not isinstance(kwargs, dict):
        raise ValueError(f"{where}: policy_kwargs must be a mapping, got {kwargs!r}")
    hyper = cfg.get("hyperparameters") or {}
    if not isinstance(hyper, dict):
        raise ValueError(f"{where}: hyperparameters must be a mapping, got {hyper!r}")
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self", "policy", "env"}
    accepted |= EXTRA_HYPERPARAMETERS.get(algo, set())
    for key in hyper:
        if key in RESERVED_HYPERPARAMETERS:
            raise ValueError(
                f"{where}: hyperparameters: {key} is set by train.py"
                + (" (use the top-level policy_kwargs)" if key == "policy_kwargs" else "")
            )
        if key not in accepted:
            close = difflib.get_close_matches(key, sorted(accepted), n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise ValueError(
                f"{where}: hyperparameters: {key!r} is not an argument of "
                f"stable_baselines3.{cls.__name__}{hint}"
            )
    for key in ("buffer_size", "n_steps", "batch_size", "learning_starts"):
        if key in hyper and (
            isinstance(hyper[key], bool)
            or not isinstance(hyper[key], int)
            or hyper[key] < (0 if key == "learning_starts" else 1)
        ):
            raise ValueError(
                f"{where}: hyperparameters: {key} must be a positive integer, got {hyper[key]!r}"
            )
    need = buffer_bytes(cfg, algo, obs_size, act_size)
    available = memory_available()
    if available is not None and need > MEMORY_SHARE * available:
        raise ValueError(
            f"{where}: the {algo} buffer needs about {need / 2**30:.1f} GiB, more than the "
            f"{available / 2**30:.1f} GiB available; lower buffer_size (or n_steps × n_envs)"
        )


# ------------------------------------------------------------------------ checkpoints
def checkpoint_paths(folder: Path) -> list[tuple[Path, int]]:
    """Checkpoints in ``folder`` as (path, steps), newest first."""
    found = []
    if folder.is_dir():
        for p in folder.iterdir():
            m = CHECKPOINT.fullmatch(p.name)
            if m:
                found.append((p, int(m.group(1))))
    return sorted(found, key=lambda item: item[1], reverse=True)


def _unreadable(path: Path) -> str | None:
    """Why the model zip at ``path`` cannot be loaded, or None if it reads back whole."""
    import torch

    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
            if bad is not None:
                return f"{bad} fails its checksum"
            data = json.loads(z.read("data"))
            if not isinstance(data, dict):
                return "its data entry is not a table"
            for name in z.namelist():
                if name.endswith(".pth"):
                    torch.load(io.BytesIO(z.read(name)), map_location="cpu", weights_only=True)
    except Exception as exc:  # zipfile, json and torch each raise their own types
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}".rstrip(": ")
    return None


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


def readable_checkpoints(folder: Path) -> list[tuple[Path, int]]:
    """The newest checkpoint that reads back, then the older ones, as fallbacks.

    Newer ones that do not read back are skipped, each with a warning line; the older
    ones are not opened here (:func:`load_checkpoint` skips any that fails to load).
    """
    found = checkpoint_paths(folder)
    for i, (path, _) in enumerate(found):
        reason = _unreadable(path)
        if reason is None:
            return found[i:]
        _warn(f"skipping unreadable checkpoint {path} ({reason})")
    return []


def load_checkpoint(cls: type, candidates: list[tuple[Path, int]], **load_kwargs: Any):
    """Load the first candidate that loads, with its replay buffer when it has one.

    Returns:
        (model, path, steps) of the checkpoint loaded.

    Raises:
        ValueError: none of the candidates loads.
    """
    for path, steps in candidates:
        try:
            model = cls.load(path, **load_kwargs)
        except Exception as exc:  # SB3 raises assorted types on a damaged or foreign file
            _warn(f"skipping checkpoint {path} ({type(exc).__name__}: {exc})")
            continue
        buffer = path.with_name(path.stem + "_replay_buffer.pkl")
        if hasattr(model, "load_replay_buffer"):
            if buffer.is_file():
                try:
                    model.load_replay_buffer(buffer)
                except Exception as exc:  # a pickle of the wrong shape or a torn file
                    _warn(f"{buffer} is unreadable ({type(exc).__name__}); empty replay buffer")
            else:
                _warn(f"{path} has no replay buffer beside it; continuing with an empty one")
        return model, path, steps
    raise ValueError("--resume: no checkpoint could be loaded")


def save_model(model: Any, path: Path) -> Path:
    """``model.save(path)``, atomically (a kill during the save leaves the old file)."""
    return save_via(path, model.save)


def save_checkpoint(model: Any, folder: Path, steps: int) -> Path:
    """Write ``ckpt_<steps>_steps.zip`` (and its replay buffer first) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    if hasattr(model, "save_replay_buffer"):
        save_via(folder / f"ckpt_{steps}_steps_replay_buffer.pkl", model.save_replay_buffer)
    return save_model(model, folder / f"ckpt_{steps}_steps.zip")
