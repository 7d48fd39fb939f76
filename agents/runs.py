"""Run folders of ``train.py``: one run per folder, checked settings, safe checkpoints.

- **A folder belongs to one run, and to one process at a time.** A fresh run refuses a
  folder that holds another run's files (``config.yaml``, ``args.json``, models,
  ``best.json``, checkpoints, ...), so an old ``best_model.zip`` can never sit beside a
  new ``args.json``. ``--overwrite`` deletes those files (only those: anything else in
  the folder is left) and starts clean; ``--resume`` continues the run and must agree
  with its recorded algorithm, seed and config. ``train.py`` holds the folder's
  :class:`~cable_env.inputs.FolderLock` while it runs, so a second one into it (with
  ``--overwrite`` or ``--resume`` too) is refused, naming the first one's PID.
- **Settings are checked before the folder is touched**: frequencies and sizes are
  positive integers, ``hyperparameters`` and ``policy_kwargs`` are arguments of the SB3
  class and its policy, of the right kind and range (:mod:`agents.sb3_settings`), and
  the replay or rollout buffer fits in the memory available now. ``--resume`` checks a
  run's ``config.yaml`` and ``best.json`` the same way, since either may be hand-edited.
- **Checkpoints are written atomically** (:func:`cable_env.bench.files.save_via`), the
  replay buffer before the model, so a model checkpoint that exists is whole.
  ``--resume`` takes the newest checkpoint that reads back (zip CRCs, ``data``, every
  tensor file) and says which unreadable ones it skipped.
- **Nothing read back is unpickled**: a checkpoint loads through
  :func:`agents.model_files.load_model`, and the replay buffer is saved as its plain
  arrays (``.npz``) rather than SB3's pickle of the buffer object.
"""

from __future__ import annotations

import io
import json
import re
import shutil
import sys
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from agents.model_files import archive_sizes, first_line, load_model, read_data, read_entry
from agents.sb3_settings import check_hyperparameters, check_policy_kwargs
from cable_env.bench.commandline import error_message
from cable_env.bench.files import save_via
from cable_env.bench.memory import memory_available
from cable_env.inputs import FolderLock, read_text
from cable_env.sim.checks import is_finite_number

__all__ = [
    "NothingToDo",
    "TrainingFailed",
    "TrainingInterrupted",
    "check_settings",
    "checkpoint_paths",
    "claim_folder",
    "discard_fresh_run",
    "load_checkpoint",
    "read_best",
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
# The arrays of SB3's ReplayBuffer a checkpoint keeps (next_observations is None with
# optimize_memory_usage), with its write position and whether it has wrapped.
BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
# Settings that must be positive integers, with what they count.
POSITIVE_INTS = {
    "n_envs": "robots stepped together",
    "eval_freq": "steps between validations",
    "checkpoint_freq": "steps between checkpoints",
    "torch_threads": "torch threads",
}
SB3_DEFAULT_BUFFER = 1_000_000  # SAC/TD3 buffer_size when the config gives none
MEMORY_SHARE = 0.8  # of the memory available now that one run may plan to use


class NothingToDo(Exception):
    """``--resume`` of a run that has already done the steps asked for (exit status 0)."""


class TrainingFailed(ValueError):
    """Training stopped with an error after it began (a diverging run, a full disk...)."""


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
    if not existed and out.is_dir():
        lock = FolderLock(out).path  # ours, held by this process until it exits
        if all(p == lock for p in out.iterdir()):
            lock.unlink(missing_ok=True)
            out.rmdir()


def recorded_args(out: Path) -> dict[str, Any]:
    """The ``args.json`` of the run in ``out`` ({} if it has none or it is unreadable)."""
    try:
        data = json.loads((out / "args.json").read_text("utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def read_best(path: Path) -> dict[str, Any]:
    """A run's ``best.json`` (``{"score": None}`` when there is none yet), checked.

    Raises:
        ValueError: naming the file, when it is not a JSON table whose ``score`` is a
            finite number (or null) and whose ``step`` is a non-negative integer.
    """
    if not path.exists():
        return {"score": None}
    hint = "restore it, or delete it to let the next validation choose the best anew"
    try:
        data = json.loads(read_text(path, "best-model record", 2**20))
    except ValueError as exc:  # InputError, JSONDecodeError
        raise ValueError(f"{path}: unreadable ({error_message(exc)}); {hint}") from None
    score = data.get("score") if isinstance(data, dict) else None
    step = data.get("step", 0) if isinstance(data, dict) else None
    if not isinstance(data, dict):
        problem = "is not a JSON table"
    elif score is not None and not is_finite_number(score):
        problem = f"has score {score!r}, not a finite number"
    elif isinstance(step, bool) or not isinstance(step, int) or step < 0:
        problem = f"has step {step!r}, not a non-negative integer"
    else:
        return data
    raise ValueError(f"{path}: {problem}; {hint}")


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
            a list of distinct non-negative integers, ``hyperparameters`` or
            ``policy_kwargs`` that SB3 cannot take (:mod:`agents.sb3_settings`), or the
            buffer would not fit in memory.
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
    check_policy_kwargs(cfg.get("policy_kwargs"), cls, where)
    hyper = cfg.get("hyperparameters") or {}
    if not isinstance(hyper, dict):
        raise ValueError(f"{where}: hyperparameters must be a mapping, got {hyper!r}")
    check_hyperparameters(hyper, algo, cls, where)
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
        sizes = archive_sizes(path)  # the size cap, before anything is read
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
        if bad is not None:
            return f"{bad} fails its checksum"
        if not isinstance(read_data(path), dict):
            return "its data entry is not a table"
        for name in sizes:
            if name.endswith(".pth"):
                raw = read_entry(path, name)
                torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as exc:  # zipfile, json and torch each raise their own types
        return first_line(exc)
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


def load_checkpoint(
    cls: type,
    candidates: list[tuple[Path, int]],
    settings: Mapping[str, Any],
    env: Any,
    **load_kwargs: Any,
):
    """Load the first candidate that loads, with its replay buffer when it has one.

    Nothing is unpickled: the model's pickled entries are rebuilt from ``env`` and the
    run's SB3 ``settings`` (:func:`agents.model_files.load_model`), the replay buffer is
    plain arrays (:func:`save_checkpoint`).

    Returns:
        (model, path, steps) of the checkpoint loaded.

    Raises:
        ValueError: none of the candidates loads.
    """
    from agents.privileged import policy_class_for

    for path, steps in candidates:
        try:
            model = load_model(
                cls, path, env.observation_space, env.action_space, settings=settings,
                env=env, policy_class=policy_class_for(read_data(path)), **load_kwargs,
            )  # fmt: skip
        except Exception as exc:  # SB3 raises assorted types on a damaged or foreign file
            _warn(f"skipping checkpoint {path} ({first_line(exc)})")
            continue
        if getattr(model, "replay_buffer", None) is not None:
            _restore_buffer(model.replay_buffer, path)
        return model, path, steps
    raise ValueError("--resume: no checkpoint could be loaded")


def _buffer_path(checkpoint: Path) -> Path:
    return checkpoint.with_name(f"{checkpoint.stem}_replay_buffer.npz")


def _restore_buffer(buffer: Any, checkpoint: Path) -> None:
    """Fill ``buffer`` from the arrays saved beside ``checkpoint``, or warn and leave it."""
    path = _buffer_path(checkpoint)
    if not path.is_file():
        pickled = checkpoint.with_name(f"{checkpoint.stem}_replay_buffer.pkl")
        why = (
            f"{pickled} is a pickle, which is never read (it could run any code)"
            if pickled.is_file()
            else f"{checkpoint} has no replay buffer beside it"
        )
        _warn(f"{why}; continuing with an empty replay buffer")
        return
    arrays = {n: getattr(buffer, n) for n in BUFFER_ARRAYS if getattr(buffer, n, None) is not None}
    try:
        # The saved arrays must be these very shapes: cap the read at their size.
        archive_sizes(path, sum(a.nbytes for a in arrays.values()) + 2**16)
        with np.load(path, allow_pickle=False) as saved:
            for name, array in arrays.items():
                got = saved[name]
                if got.shape != array.shape or got.dtype != array.dtype:
                    raise ValueError(f"{name} is {got.dtype}{list(got.shape)}, not "
                                     f"{array.dtype}{list(array.shape)}")  # fmt: skip
                array[...] = got
            pos, full = int(saved["pos"]), bool(saved["full"])
    except Exception as exc:  # a torn file, a foreign one, another buffer size
        _warn(f"{path} is unreadable ({first_line(exc)}); continuing with an empty replay buffer")
        for array in arrays.values():
            array[...] = 0
        return
    buffer.pos, buffer.full = pos, full


def _save_buffer(buffer: Any, path: Path) -> None:
    arrays = {n: getattr(buffer, n) for n in BUFFER_ARRAYS if getattr(buffer, n, None) is not None}
    np.savez(path, pos=np.int64(buffer.pos), full=np.bool_(buffer.full), **arrays)


def save_model(model: Any, path: Path) -> Path:
    """``model.save(path)``, atomically (a kill during the save leaves the old file)."""
    return save_via(path, model.save)


def save_checkpoint(model: Any, folder: Path, steps: int) -> Path:
    """Write ``ckpt_<steps>_steps.zip`` (and its replay buffer first) into ``folder``.

    The replay buffer (SAC, TD3) is its arrays in an ``.npz`` (read back without
    pickles), not SB3's pickle of the buffer object.
    """
    folder.mkdir(parents=True, exist_ok=True)
    if getattr(model, "replay_buffer", None) is not None:
        name = _buffer_path(folder / f"ckpt_{steps}_steps.zip")
        save_via(name, lambda tmp: _save_buffer(model.replay_buffer, tmp))
    return save_model(model, folder / f"ckpt_{steps}_steps.zip")
