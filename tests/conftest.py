"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest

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
