"""The learned agents' side of the policy registry: the residual agent, from a model saved
by ``train.py`` or by an RL Baselines3 Zoo run, and the agents ``train.py --agent scratch``
trains on ``CableRobot-v0`` itself, one policy per algorithm (``ppo``, ``sac``, ``td3``).

Each checks that a model file is one of its own (:func:`agents.kinds.check_model_kind`),
so a residual model given to ``--policy ppo``, or the other way round, is one error line,
and ``evaluate.py --leaderboard --model A --model B`` can give each file to its policy.
The row of a policy built from a ``train.py`` model records how it was trained
(:func:`agents.kinds.model_provenance`: the file, its SHA-256, the commands).

:func:`registered_policies` is this package's entry in the ``cable_env.policies``
entry-point group (``pyproject.toml``); the registry itself, and the loader of users'
controllers, are :mod:`cable_env.bench.policies`.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.kinds import (
    ALGORITHMS,
    RESIDUAL_ROWS,
    check_model_kind,
    model_algorithm,
    model_provenance,
)
from agents.model_files import ARCHIVE_LIMIT, TRUST_HINT, first_line
from cable_env.bench.policies import PolicySpec
from cable_env.inputs import read_text
from cable_env.sim.params import PlantParams

__all__ = [
    "RESIDUAL_ENV_ID",
    "check_residual_model",
    "load_residual",
    "load_scratch",
    "load_zoo_residual",
    "registered_policies",
    "zoo_run_folder",
]

RESIDUAL_ENV_ID = "CableRobotResidual-v0"


class _ZooLoader(yaml.SafeLoader):
    """Safe YAML that also reads RL Zoo's ``!!python/object/apply:collections.OrderedDict``."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[str, Any]:
    (pairs,) = loader.construct_sequence(node, deep=True)
    return {key: value for key, value in pairs}


_ZooLoader.add_constructor(
    "tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict
)


def zoo_run_folder(model: str | Path) -> Path | None:
    """The folder of RL Zoo's saved settings beside ``model``, if it came from an RL Zoo run.

    RL Zoo writes ``logs/<algo>/<env id>_<n>/{best_model.zip, <env id>.zip}`` and the
    settings (``args.yml``, ``config.yml``, ``vecnormalize.pkl``) into ``<env id>/`` there.
    """
    folder = Path(model).parent / RESIDUAL_ENV_ID
    return folder if (folder / "config.yml").is_file() else None


def _read_zoo_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {}
    try:
        data = yaml.load(read_text(path, "RL Zoo settings file"), Loader=_ZooLoader)  # safe
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: invalid YAML ({str(exc).splitlines()[0]})") from None
    return data if isinstance(data, dict) else {}


class _NormalizedModel:
    """An SB3 model behind the VecNormalize statistics it was trained with (frozen)."""

    def __init__(self, model: Any, normalizer: Any) -> None:
        self.model, self.normalizer = model, normalizer
        self.observation_space, self.action_space = model.observation_space, model.action_space

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, Any]:
        return self.model.predict(self.normalizer.normalize_obs(obs), deterministic=deterministic)


def _load_normalizer(stats: Path, trust_pickle: bool) -> Any:
    """RL Zoo's ``vecnormalize.pkl``: a pickle, so read only when the user trusts it.

    Raises:
        ValueError: not trusted, missing, over the size cap, unreadable, or not SB3's
            VecNormalize; each names the file.
    """
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    if not stats.is_file():
        raise ValueError(f"{stats}: missing (the run was trained with normalize: true)")
    if not trust_pickle:
        raise ValueError(
            f"{stats}: the observation statistics of this RL Zoo run are a pickle, which can "
            f"run any code when read; {TRUST_HINT}"
        )
    if stats.stat().st_size > ARCHIVE_LIMIT:
        raise ValueError(f"{stats}: larger than the {ARCHIVE_LIMIT} bytes it may have")
    try:
        with open(stats, "rb") as f:
            normalizer = pickle.load(f)
    except Exception as exc:  # a torn or foreign pickle raises any type
        raise ValueError(f"{stats}: cannot read it ({first_line(exc)})") from None
    if not isinstance(normalizer, VecNormalize):
        raise ValueError(f"{stats}: holds a {type(normalizer).__name__}, not SB3's VecNormalize")
    normalizer.training = False
    return normalizer


def load_zoo_residual(
    model: str | Path, params: PlantParams, dt: float, trust_pickle: bool = False
) -> Any:
    """A residual agent trained by RL Zoo on ``CableRobotResidual-v0``, as a policy.

    The residual settings are the env's ``config`` keyword from the run's ``env_kwargs``
    (the env's defaults when none was given); with ``normalize`` on, observations pass
    through the run's saved ``vecnormalize.pkl`` statistics first, which is a pickle and
    is read only with ``trust_pickle``. The model zip itself is read without unpickling
    (:func:`agents.model_files.load_model`) unless ``trust_pickle``.
    """
    from agents.residual import ResidualPolicy, load_sb3_model
    from agents.residual_env import ResidualConfig, residual_action_space

    path = Path(model)
    folder = zoo_run_folder(path)
    if not path.is_file() or folder is None:
        raise ValueError(f"model file not found: {path}")
    hyper = _read_zoo_yaml(folder / "config.yml")
    args = _read_zoo_yaml(folder / "args.yml")
    env_id = args.get("env", RESIDUAL_ENV_ID)
    if env_id != RESIDUAL_ENV_ID:
        raise ValueError(f"{path}: trained by RL Zoo on {env_id}, not on {RESIDUAL_ENV_ID}")
    # RL Zoo's own order: --env-kwargs first, the hyperparameter file's env_kwargs on top.
    env_kwargs = {**(args.get("env_kwargs") or {}), **(hyper.get("env_kwargs") or {})}
    config = ResidualConfig.from_mapping(env_kwargs.get("config"))
    algo = model_algorithm(path)
    obs_space, act_space = config.observation_space(), residual_action_space()
    # Refuse an untrusted statistics pickle before the model is loaded.
    normalizer = (
        _load_normalizer(folder / "vecnormalize.pkl", trust_pickle)
        if hyper.get("normalize")
        else None
    )
    sb3_model = load_sb3_model(path, algo, obs_space, act_space, trust_pickle)
    if normalizer is not None:
        sb3_model = _NormalizedModel(sb3_model, normalizer)
    return ResidualPolicy(sb3_model, params, dt, config=config)


def load_residual(
    params: PlantParams,
    dt: float,
    *,
    model: str | Path,
    trust_pickle: bool = False,
    policy: str = "residual",
    **_: Any,
) -> Any:
    """The residual agent in ``model`` (a ``train.py`` model or an RL Zoo run's) for a plant.

    The registry's builder: the gain preset and the true plant are not used. Nothing in
    the files is unpickled unless ``trust_pickle`` (``evaluate.py --trust-pickle``).
    """
    if zoo_run_folder(model) is not None:
        return load_zoo_residual(model, params, dt, trust_pickle)
    from agents.residual import load_residual_policy

    info = check_model_kind(model, policy)
    agent = load_residual_policy(model, params, dt, trust_pickle=trust_pickle)
    agent.name = policy
    agent.provenance = {**model_provenance(model, info), "base": agent.config.base}
    return agent


def check_residual_model(model: str | Path, policy: str = "residual") -> None:
    """Refuse a file that is not a model of the residual ``policy`` (``residual``, on any
    base but those with a row of their own; ``residual-mpc``). An RL Zoo run's model is a
    ``residual`` one."""
    if zoo_run_folder(model) is None:
        check_model_kind(model, policy)
    elif policy != "residual":
        raise ValueError(f"{model}: an RL Zoo run's residual is scored as --policy residual")


def load_scratch(
    params: PlantParams,
    dt: float,
    *,
    algo: str,
    model: str | Path,
    trust_pickle: bool = False,
    **_: Any,
) -> Any:
    """The from-scratch ``algo`` agent in ``model`` (``train.py --agent scratch``).

    The registry's builder: the plant, gain preset and true plant are not used.
    """
    from agents.scratch import load_scratch_policy

    return load_scratch_policy(model, algo, trust_pickle=trust_pickle)


def registered_policies() -> dict[str, PolicySpec]:
    """The learned policies for the registry (entry point ``agents`` of ``cable_env.policies``)."""
    specs = {
        "residual": PolicySpec(
            build=load_residual,
            description="residual RL agent on top of msmc (SB3 SAC, TD3 or PPO; needs --model)",
            needs_model=True,
            check_model=check_residual_model,
        )
    }
    for base, name in RESIDUAL_ROWS.items():
        specs[name] = PolicySpec(
            build=functools.partial(load_residual, policy=name),
            description=f"residual RL agent on top of {base} (SB3 PPO, SAC or TD3; needs --model)",
            needs_model=True,
            check_model=functools.partial(check_residual_model, policy=name),
        )
    for algo in sorted(ALGORITHMS):
        specs[algo] = PolicySpec(
            build=functools.partial(load_scratch, algo=algo),
            description=f"SB3 {algo.upper()} trained from scratch on CableRobot-v0 (needs --model)",
            needs_model=True,
            check_model=functools.partial(check_model_kind, policy=algo),
        )
    return specs
