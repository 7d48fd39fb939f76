"""Shared test fixtures."""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import tomllib
from importlib import metadata
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest

ROOT = Path(__file__).resolve().parent.parent

# A training run of seconds: two robots, a tiny network, no validation, one thread.
TINY_TRAINING = {
    "n_envs": 2,
    "residual_scale": 20.0,
    "policy_kwargs": {"net_arch": [8, 8]},
    "eval_freq": 10_000_000,
    "eval_seeds": [10_000],
    "eval_scenarios": ["base-wind"],
    "checkpoint_freq": 200,
    "torch_threads": 1,
}
TINY_HYPERPARAMETERS = {
    "sac": {"learning_starts": 50, "batch_size": 32, "buffer_size": 2000},
    "td3": {"learning_starts": 50, "batch_size": 32, "buffer_size": 2000, "action_noise_std": 0.1},
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
}


@pytest.fixture
def write_toml(tmp_path: Path):
    """Write a scenario file into a temp dir and return its path."""

    def write(text: str, name: str = "scenario.toml") -> Path:
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path

    return write


@pytest.fixture
def tiny_training_config(tmp_path: Path):
    """Write a seconds-long training config for ``algo`` (keys overridden by ``changes``)."""
    import yaml

    def write(algo: str = "ppo", name: str | None = None, **changes) -> Path:
        cfg = {"algo": algo, **TINY_TRAINING, "hyperparameters": TINY_HYPERPARAMETERS[algo]}
        path = tmp_path / f"{name or algo}.yaml"
        path.write_text(yaml.safe_dump({**cfg, **changes}), encoding="utf-8")
        return path

    return write


def write_dist_info(
    folder: Path, name: str, entry_points: dict[str, dict[str, str]], version: str = "0.0.0"
) -> Path:
    """Make ``folder`` hold an installed distribution's metadata (no code), as pip would.

    With ``folder`` on ``sys.path`` (or ``PYTHONPATH``), ``importlib.metadata`` finds the
    distribution ``name`` and its entry points ``{group: {entry name: "module:attr"}}``.
    """
    info = folder / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True, exist_ok=True)
    (info / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n", encoding="utf-8"
    )
    lines = []
    for group, entries in entry_points.items():
        lines.append(f"[{group}]")
        lines += [f"{key} = {value}" for key, value in entries.items()]
        lines.append("")
    (info / "entry_points.txt").write_text("\n".join(lines), encoding="utf-8")
    return info


def _prepend_path(folder: Path) -> None:
    """``folder`` first on this process's ``sys.path`` and its subprocesses' ``PYTHONPATH``."""
    sys.path.insert(0, str(folder))
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(folder), *([old] if old else [])])


_PROJECT_METADATA: Path | None = None


def pytest_configure(config: pytest.Config) -> None:
    """Give the tests this tree's entry points when the installed ones are another tree's.

    An editable install records the entry points of the ``pyproject.toml`` it was made
    from; a checkout whose table differs (a worktree, a branch that adds a policy) is
    shadowed by metadata written from its own table, first on the path. After a fresh
    ``pip install -e .`` the two agree and nothing is written.
    """
    global _PROJECT_METADATA
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    wanted = project.get("entry-points", {})
    try:
        installed = metadata.distribution(project["name"]).entry_points
    except metadata.PackageNotFoundError:
        installed = metadata.EntryPoints(())
    have: dict[str, dict[str, str]] = {}
    for entry in installed:
        have.setdefault(entry.group, {})[entry.name] = entry.value
    if have == wanted:
        return
    _PROJECT_METADATA = Path(tempfile.mkdtemp(prefix="cable-env-metadata-"))
    write_dist_info(_PROJECT_METADATA, project["name"], wanted, project["version"])
    _prepend_path(_PROJECT_METADATA)


def pytest_unconfigure(config: pytest.Config) -> None:
    if _PROJECT_METADATA is not None:
        shutil.rmtree(_PROJECT_METADATA, ignore_errors=True)


@pytest.fixture
def dist_info():
    """:func:`write_dist_info`, for a test that installs a package's metadata in a temp dir."""
    return write_dist_info
