"""Named baseline policies and their gain presets.

:func:`registered_policies` is this package's entry in the ``cable_env.policies``
entry-point group (``pyproject.toml``), through which the evaluator finds every policy.
"""

from __future__ import annotations

import json
from importlib import resources
from typing import Any

from baselines.controllers import CTC, MSMC, PD, PID, SMC
from baselines.mpc import MPC
from baselines.oracle import Oracle
from cable_env.bench.policies import PolicySpec
from cable_env.sim.params import PlantParams

__all__ = [
    "PAPER_GAINS",
    "POLICIES",
    "PRESETS",
    "make_policy",
    "policy_names",
    "registered_policies",
    "tuned_gains",
]

# name -> (control law, disturbance handling, description). Disturbance "true" marks the
# privileged references: they read the env's info and get the true plant.
POLICIES: dict[str, tuple[type, str, str]] = {
    "msmc": (MSMC, "observer", "multi-mode SMC with the disturbance observer (the paper's)"),
    "msmc-nodob": (MSMC, "none", "multi-mode SMC without observer"),
    "smc": (SMC, "none", "classical SMC, paper eq. 18 (the paper's comparison)"),
    "smc-dob": (SMC, "observer", "classical SMC with the disturbance observer"),
    "pd": (PD, "none", "PD + gravity + acceleration feedforward"),
    "pd-dob": (PD, "observer", "PD + gravity + acceleration feedforward with the observer"),
    "pid": (PID, "none", "PID + gravity + acceleration feedforward, clamped integrator"),
    "pid-dob": (PID, "observer", "PID + gravity + acceleration feedforward with the observer"),
    "ctc": (CTC, "none", "computed torque on the nominal model (gravity, still-air drag)"),
    "mpc": (MPC, "observer", "LTV MPC with winch lag and tension bounds, observer's d̂ held"),
    "oracle": (
        Oracle,
        "true",
        "PRIVILEGED: computed torque on the true plant minus the true wind, lag inverted",
    ),
    "mpc-oracle": (
        MPC,
        "true",
        "PRIVILEGED: LTV MPC on the true plant with the true wind previewed",
    ),
}

# The paper prints a1 = a2 = 0.1 and d1 = d2 = d3 = d4 = 0.01 and no SMC gains; we read
# a1 as μ = μ1, a2 as μ2, and give eq. 18 the same magnitudes (c = a1, n = p = d1).
# δ and the switching band are not printed: 0.01 m/s and 0.05/0.10 m are our choices.
_PAPER_MSMC = {
    "mu": 0.1,
    "mu1": 0.1,
    "mu2": 0.1,
    "d1": 0.01,
    "d2": 0.01,
    "d3": 0.01,
    "d4": 0.01,
    "delta": 0.01,
    "eps_in": 0.05,
    "eps_out": 0.1,
}
_PAPER_SMC = {"c": 0.1, "n": 0.01, "p": 0.01}
PAPER_GAINS: dict[str, dict[str, float]] = {
    "msmc": _PAPER_MSMC,
    "msmc-nodob": _PAPER_MSMC,
    "smc": _PAPER_SMC,
    "smc-dob": _PAPER_SMC,
}
PRESETS = ("tuned", "paper")


def tuned_gains() -> dict[str, Any]:
    """The tuned presets written by ``scripts/tune_baselines.py`` (with how they were made)."""
    text = (resources.files("baselines") / "tuned_gains.json").read_text(encoding="utf-8")
    return json.loads(text)


def policy_names() -> list[str]:
    return list(POLICIES)


def make_policy(
    name: str,
    env: Any = None,
    *,
    params: PlantParams | None = None,
    dt: float | None = None,
    preset: str = "tuned",
    observer_bandwidth: float = 15.0,
    true_params: PlantParams | None = None,
    **gains: Any,
) -> Any:
    """Build a baseline policy for an environment (or explicit nominal params and dt).

    Args:
        name: one of :func:`policy_names`.
        env: a ``CableRobot-v0`` env or vector env in tension mode; supplies the nominal
            plant and the control step.
        preset: ``"tuned"`` (default; tuned on the train split) or ``"paper"`` (the
            printed gains, for the SMC and MSMC variants).
        observer_bandwidth: c of the disturbance observer, rad/s.
        true_params: the true plant of the scenario (``spec.plant``). Only the
            privileged references (``oracle``, ``mpc-oracle``) use it; every other policy
            ignores it and keeps the nominal plant.
        **gains: overrides of individual gains (scalars or one value per robot).
    """
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; available: {', '.join(POLICIES)}")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; available: {', '.join(PRESETS)}")
    if env is not None:
        base = env.unwrapped
        if getattr(base, "action_mode", "tension") != "tension":
            raise ValueError(f"{name} outputs tensions: make the env with action_mode='tension'")
        params, dt = base.nominal_params, base.dt
        if true_params is None:
            plants = base.params  # one plant (single env) or one per robot (vector env)
            true_params = plants[0] if isinstance(plants, tuple) else plants
    if params is None or dt is None:
        raise ValueError("make_policy needs an env, or both params and dt")
    law, disturbance, _ = POLICIES[name]
    if preset == "paper":
        if name not in PAPER_GAINS:
            raise ValueError(f"the paper prints no gains for {name!r}; use preset='tuned'")
        kwargs = dict(PAPER_GAINS[name])
    else:
        kwargs = dict(tuned_gains()["gains"].get(name, {}))
    kwargs.update(gains)
    if disturbance == "true":
        kwargs["true_params"] = true_params
    policy = law(
        params, dt, disturbance=disturbance, observer_bandwidth=observer_bandwidth, **kwargs
    )
    policy.name = name
    return policy


def registered_policies() -> dict[str, PolicySpec]:
    """The baselines for the registry (entry point ``baselines`` of ``cable_env.policies``)."""

    def builder(name: str):
        def build(params, dt, *, preset="tuned", true_params=None, **_):
            return make_policy(name, params=params, dt=dt, preset=preset, true_params=true_params)

        return build

    return {
        name: PolicySpec(
            build=builder(name),
            description=description,
            presets=PRESETS if name in PAPER_GAINS else ("tuned",),
        )
        for name, (_, _, description) in POLICIES.items()
    }
