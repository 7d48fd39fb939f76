"""Every policy the evaluator can build: the baselines, the residual agent, users' own.

A user's controller is named ``package.module:attribute`` (or ``path/to/file.py:attribute``)
and follows the policy protocol of :mod:`baselines.policy`:

- ``attribute`` is a class or a factory called as ``attribute(params, dt)`` with the
  *nominal* plant (:class:`cable_env.sim.params.PlantParams`, what the controller is told)
  and the control step in s. A class or factory that declares ``privileged = True`` is
  a privileged reference and is called as ``attribute(params, dt, true_params=plant)``
  with the scenario's true plant as well;
- the object it returns has ``reset(num_envs=None)`` and
  ``predict(obs, deterministic=True, episode_start=None, info=None)`` mapping
  observations (N, 22) or (22,) to tension actions (N, 4) or (4,) in [−1, 1];
  optional ``name`` and ``privileged`` attributes.

Only a privileged policy is handed the env's ``info`` (true wind and state); every other
user policy gets ``info=None``, as the built-in controllers read nothing from it.
:class:`UserPolicy` enforces that and checks every action (shape, finiteness), so a
broken controller ends the run with one error line naming it, not a traceback from deep
inside the simulator.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.util
import os
import subprocess
import sys
import traceback
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from baselines import make_policy, policy_names
from cable_env.sim.params import PlantParams

__all__ = [
    "LEARNED",
    "UserPolicy",
    "all_policy_names",
    "is_user_policy",
    "load_user_factory",
    "make_any_policy",
    "policy_provenance",
]

LEARNED = ("residual",)  # need --model
ACTION_SIZE = 4  # normalised tension commands, one per cable


def all_policy_names(user: tuple[str, ...] | list[str] = ()) -> list[str]:
    """The registered policy names, followed by the user policies in ``user`` once checked.

    Raises:
        ValueError: a name in ``user`` is not a loadable ``module:attribute``.
    """
    for spec in user:
        load_user_factory(spec)
    return [*policy_names(), *LEARNED, *dict.fromkeys(user)]


def is_user_policy(name: str) -> bool:
    """Whether ``name`` names a user's controller (``module:attribute``)."""
    return ":" in name


def _split(spec: str) -> tuple[str, str]:
    module, sep, attr = spec.rpartition(":")
    if not sep or not module or not attr:
        raise ValueError(f"user policy {spec!r}: expected 'package.module:attribute'")
    return module, attr


def _import(module: str) -> Any:
    """Import a dotted module name, or a Python file given by its path."""
    if module.endswith(".py") or os.sep in module or "/" in module:
        path = Path(module).expanduser().resolve()
        if not path.is_file():
            raise ValueError(f"user policy: no such file {module}")
        name = f"_user_policy_{hashlib.sha256(str(path).encode()).hexdigest()[:12]}"
        if name in sys.modules:
            return sys.modules[name]
        loader_spec = importlib.util.spec_from_file_location(name, path)
        if loader_spec is None or loader_spec.loader is None:
            raise ValueError(f"user policy: cannot load {module} as a Python module")
        mod = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = mod
        try:
            loader_spec.loader.exec_module(mod)
        except Exception as exc:
            del sys.modules[name]
            raise ValueError(f"user policy: importing {module} failed: {_describe(exc)}") from None
        return mod
    # As with ``python -m``, a package in the working directory is importable.
    if os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            raise ValueError(f"user policy: no module named {exc.name!r}") from None
        raise ValueError(f"user policy: importing {module} failed: {_describe(exc)}") from None
    except Exception as exc:
        raise ValueError(f"user policy: importing {module} failed: {_describe(exc)}") from None


def _describe(exc: BaseException) -> str:
    """``Type: message (file:line)`` of the innermost frame: where a user's code broke."""
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" ({Path(frames[-1].filename).name}:{frames[-1].lineno})" if frames else ""
    return f"{type(exc).__name__}: {exc}{where}"


def load_user_factory(spec: str) -> Any:
    """The class or factory named by ``spec`` (``module:attribute``), checked callable."""
    module_name, attr = _split(spec)
    module = _import(module_name)
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"user policy {spec!r}: module {module_name} has no {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(
            f"user policy {spec!r}: {attr} is a {type(obj).__name__}, "
            "not a class or factory called with (params, dt)"
        )
    return obj


def _git_sha(folder: Path) -> str | None:
    """HEAD of the git repository holding ``folder``, or None outside one."""
    try:
        res = subprocess.run(
            ["git", "-C", str(folder), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


@functools.cache  # one git call per policy and run, not one per scenario
def policy_provenance(spec: str) -> dict[str, Any]:
    """Where a user policy came from: module, file, the file's SHA-256, its repository's SHA."""
    module_name, attr = _split(spec)
    load_user_factory(spec)
    # The file of the module the name points into (what a reader of the entry opens).
    source = getattr(_import(module_name), "__file__", None)
    out: dict[str, Any] = {"spec": spec, "module": module_name, "attribute": attr}
    if source is None:  # a namespace package or a built-in module: nothing to hash
        return {**out, "file": None, "sha256": None, "git_sha": None}
    path = Path(source).resolve()
    return {
        **out,
        "file": str(path),
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "git_sha": _git_sha(path.parent),
    }


class UserPolicy:
    """A user's controller behind the evaluator: info only if privileged, actions checked.

    Args:
        inner: the object the user's factory returned.
        spec: its ``module:attribute`` name (the policy's name in every result).
        privileged: declared privileged (by the factory or the object).
        provenance: :func:`policy_provenance` of ``spec``.
    """

    def __init__(self, inner: Any, spec: str, privileged: bool, provenance: dict[str, Any]) -> None:
        for method in ("reset", "predict"):
            if not callable(getattr(inner, method, None)):
                raise ValueError(
                    f"user policy {spec!r}: the object it builds has no {method}() method "
                    "(see the policy protocol in the README)"
                )
        self.inner = inner
        self.name = spec
        self.privileged = privileged
        self.provenance = {**provenance, "name": str(getattr(inner, "name", spec))}

    def __getattr__(self, attr: str) -> Any:
        # Optional extras the evaluator reads when present (``last_feasible``, hooks).
        if attr == "inner":
            raise AttributeError(attr)
        return getattr(self.inner, attr)

    def reset(self, num_envs: int | None = None) -> None:
        try:
            self.inner.reset(num_envs)
        except Exception as exc:
            raise ValueError(
                f"user policy {self.name!r}: reset() raised {_describe(exc)}"
            ) from None

    def predict(
        self,
        obs: np.ndarray,
        deterministic: bool = True,
        episode_start: np.ndarray | None = None,
        info: dict[str, Any] | None = None,
    ) -> np.ndarray:
        obs = np.asarray(obs)
        try:
            action = self.inner.predict(
                obs,
                deterministic=deterministic,
                episode_start=episode_start,
                info=info if self.privileged else None,
            )
        except Exception as exc:
            raise ValueError(
                f"user policy {self.name!r}: predict() raised {_describe(exc)}"
            ) from None
        if isinstance(action, tuple) and len(action) == 2:  # SB3's (action, state)
            action = action[0]
        try:
            action = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                f"user policy {self.name!r}: predict() returned {type(action).__name__}, "
                "not an array of tension actions"
            ) from None
        expected = (*obs.shape[:-1], ACTION_SIZE)
        if action.shape != expected:
            raise ValueError(
                f"user policy {self.name!r}: predict() returned actions of shape "
                f"{action.shape} for observations {obs.shape}; expected {expected}"
            )
        if not np.isfinite(action).all():
            raise ValueError(f"user policy {self.name!r}: predict() returned non-finite actions")
        return action.astype(np.float32)


def _make_user_policy(
    spec: str, params: PlantParams, dt: float, true_params: PlantParams | None
) -> UserPolicy:
    factory = load_user_factory(spec)
    declared = bool(getattr(factory, "privileged", False))
    try:
        if declared:
            if true_params is None:
                raise ValueError(f"user policy {spec!r} is privileged: it needs the true plant")
            inner = factory(params, dt, true_params=true_params)
        else:
            inner = factory(params, dt)
    except ValueError as exc:
        if str(exc).startswith("user policy"):
            raise
        raise ValueError(f"user policy {spec!r}: building it raised {_describe(exc)}") from None
    except Exception as exc:
        raise ValueError(f"user policy {spec!r}: building it raised {_describe(exc)}") from None
    privileged = declared or bool(getattr(inner, "privileged", False))
    return UserPolicy(inner, spec, privileged, dict(policy_provenance(spec)))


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
        data = yaml.load(path.read_text("utf-8"), Loader=_ZooLoader)  # a SafeLoader subclass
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


def load_zoo_residual(model: str | Path, params: PlantParams, dt: float) -> Any:
    """A residual agent trained by RL Zoo on ``CableRobotResidual-v0``, as a policy.

    The residual settings are the env's ``config`` keyword from the run's ``env_kwargs``
    (the env's defaults when none was given); with ``normalize`` on, observations pass
    through the run's saved ``vecnormalize.pkl`` statistics first.
    """
    import pickle

    from agents.residual import ResidualPolicy, algorithm_class, model_algorithm
    from agents.residual_env import ResidualConfig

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
    try:
        sb3_model = algorithm_class(algo).load(path, device="cpu")
    except Exception as exc:  # SB3 and torch raise any type on a damaged file
        raise ValueError(f"{path}: cannot load the {algo} model ({type(exc).__name__})") from None
    if hyper.get("normalize"):
        stats = folder / "vecnormalize.pkl"
        if not stats.is_file():
            raise ValueError(f"{path}: trained with normalize but {stats} is missing")
        with open(stats, "rb") as f:
            normalizer = pickle.load(f)  # RL Zoo's own file, written by SB3's VecNormalize
        normalizer.training = False
        sb3_model = _NormalizedModel(sb3_model, normalizer)
    policy = ResidualPolicy(sb3_model, params, dt, config=config)
    expected = tuple(policy.core.observation_space.shape)
    got = tuple(sb3_model.observation_space.shape)
    if got != expected:
        raise ValueError(
            f"{path}: the model observes {got}, the residual settings of its run {expected}"
        )
    return policy


def make_any_policy(
    name: str,
    params: PlantParams,
    dt: float,
    model: str | Path | None = None,
    preset: str = "tuned",
    true_params: PlantParams | None = None,
) -> Any:
    """Build policy ``name`` for a plant; learned policies load ``model``.

    Args:
        name: a registered name, ``"residual"``, or a user's ``module:attribute``.
        params: the nominal plant the controller is told about.
        dt: control step, s.
        model: trained model file of a learned policy.
        preset: gain preset of the classical controllers.
        true_params: the scenario's true plant; only privileged policies receive it.
    """
    if is_user_policy(name):
        if model is not None:
            raise ValueError(
                f"--model is for learned policies ({', '.join(LEARNED)}), not {name!r}"
            )
        return _make_user_policy(name, params, dt, true_params)
    if name in LEARNED:
        if model is None:
            raise ValueError(f"policy {name!r} needs --model PATH (a trained model)")
        if zoo_run_folder(model) is not None:
            return load_zoo_residual(model, params, dt)
        from agents.residual import load_residual_policy

        return load_residual_policy(model, params, dt)
    if model is not None:
        raise ValueError(f"--model is for learned policies ({', '.join(LEARNED)}), not {name!r}")
    return make_policy(name, params=params, dt=dt, preset=preset, true_params=true_params)
