"""Every policy the evaluator can build: the classical baselines and the residual agent."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from baselines import make_policy, policy_names
from cable_env.params import PlantParams

__all__ = ["LEARNED", "all_policy_names", "make_any_policy"]

LEARNED = ("residual",)  # need --model


def all_policy_names() -> list[str]:
    return [*policy_names(), *LEARNED]


def make_any_policy(
    name: str,
    params: PlantParams,
    dt: float,
    model: str | Path | None = None,
    preset: str = "tuned",
) -> Any:
    """Build policy ``name`` for a plant; learned policies load ``model``."""
    if name in LEARNED:
        if model is None:
            raise ValueError(f"policy {name!r} needs --model PATH (a trained model)")
        from agents.residual import load_residual_policy

        return load_residual_policy(model, params, dt)
    if model is not None:
        raise ValueError(f"--model is for learned policies ({', '.join(LEARNED)}), not {name!r}")
    return make_policy(name, params=params, dt=dt, preset=preset)
