"""What a model saved by ``train.py`` is: its agent kind, algorithm, env and training.

``train.py`` trains two kinds of agent (``docs/design.md`` §11):

- ``residual``: a force residual on a base law, on ``CableRobotResidual-v0``
  (:mod:`agents.residual_env`); scored as the policy ``residual``;
- ``scratch``: the plain SB3 policy on ``CableRobot-v0`` itself, its observation in and
  its tension action out (:mod:`agents.scratch`); scored as the policy named by its
  algorithm (``ppo``, ``sac``, ``td3``).

Each model carries :data:`INFO_KEY` in its ``data`` JSON: ``{"agent", "algo", "env",
"seed", "commands", "git_sha"}``, the commands being the exact ``train.py`` command
lines of the run (one per start or ``--resume``). The evaluator reads it, without
unpickling anything, to refuse a model given to a policy of another kind and to record
in the policy's row how the model was trained. A model saved before agents carried it
is a residual agent.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from agents.model_files import read_data

__all__ = [
    "AGENTS",
    "ALGORITHMS",
    "ENV_IDS",
    "INFO_KEY",
    "RESIDUAL_ROWS",
    "check_model_kind",
    "model_algorithm",
    "model_provenance",
    "policy_of",
    "saved_agent",
    "saved_base",
]

ALGORITHMS = ("sac", "td3", "ppo")  # the SB3 algorithms train.py trains
AGENTS = ("residual", "scratch")  # train.py --agent, the first the default
ENV_IDS = {"residual": "CableRobotResidual-v0", "scratch": "CableRobot-v0"}
INFO_KEY = "agent_info"  # the model attribute (and data entry) that says what it is


def model_algorithm(path: str | Path) -> str:
    """Which SB3 algorithm saved the model zip at ``path`` (read from its ``data`` entry)."""
    data = read_data(path)
    if not isinstance(data, dict) or not isinstance(data.get("policy_class", {}), dict):
        raise ValueError(f"{path}: malformed model: its 'data' entry has no policy_class table")
    module = str(data.get("policy_class", {}).get("__module__", ""))
    for algo in ALGORITHMS:
        if f".{algo}." in module or module.endswith(f".{algo}"):
            return algo
    if any(
        k in str(data.get("policy_class", {})) for k in ("ActorCriticPolicy", "AsymmetricPolicy")
    ):
        return "ppo"  # SB3's own class, or the asymmetric critic's (agents.privileged)
    raise ValueError(f"{path}: cannot tell which algorithm saved this model")


RESIDUAL_ROWS = {"mpc": "residual-mpc"}  # residual bases with a leaderboard row of their own


def policy_of(agent: str, algo: str, base: str | None = None) -> str:
    """The registered policy that scores an ``agent`` model of algorithm ``algo``.

    A residual is ``residual`` whatever its base law, except on a base of
    :data:`RESIDUAL_ROWS` (``mpc``: ``residual-mpc``), which has a row of its own.
    """
    if agent == "residual":
        return RESIDUAL_ROWS.get(base or "msmc", "residual")
    return algo


def saved_base(path: str | Path) -> str:
    """The base law a residual model was trained on (``msmc`` if it does not say)."""
    saved = read_data(path).get("residual_config")
    base = saved.get("base") if isinstance(saved, Mapping) else None
    return base if isinstance(base, str) and base else "msmc"


def saved_agent(path: str | Path) -> dict[str, Any]:
    """The :data:`INFO_KEY` record of the model zip at ``path`` (nothing is unpickled).

    A model without one (saved before the record existed) is a residual agent of the
    algorithm its policy class names.

    Raises:
        ValueError: one line naming the file: not a model, or a malformed record.
    """
    algo = model_algorithm(path)
    info = read_data(path).get(INFO_KEY)
    if info is None:
        return {"agent": "residual", "algo": algo}
    if not isinstance(info, Mapping):
        raise ValueError(f"{path}: malformed model: its {INFO_KEY!r} entry is not a table")
    agent, saved_algo = info.get("agent"), info.get("algo")
    if agent not in AGENTS or saved_algo not in ALGORITHMS:
        raise ValueError(
            f"{path}: malformed model: it says it is a {agent!r} agent of algorithm "
            f"{saved_algo!r} (agents: {', '.join(AGENTS)}; algorithms: {', '.join(ALGORITHMS)})"
        )
    if saved_algo != algo:
        raise ValueError(f"{path}: malformed model: it says {saved_algo} but holds a {algo} policy")
    return dict(info)


def check_model_kind(path: str | Path, policy: str) -> dict[str, Any]:
    """The model's record, if it is scored as ``policy``; else one line saying what it is.

    Raises:
        ValueError: the file is not a model of ``policy`` (or not a model at all).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"model file not found: {path}")
    info = saved_agent(path)
    base = saved_base(path) if info["agent"] == "residual" else None
    owner = policy_of(info["agent"], info["algo"], base)
    if owner != policy:
        what = f"a residual (on {base})" if base else "a from-scratch"
        raise ValueError(
            f"{path} holds {what} {info['algo']} agent, scored as --policy {owner}, "
            f"not --policy {policy}"
        )
    return info


def model_provenance(path: str | Path, info: Mapping[str, Any]) -> dict[str, Any]:
    """How a model was trained, for its policy's row: the file, its SHA-256, the record."""
    path = Path(path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return {"model": str(path), "sha256": digest, **dict(info)}
