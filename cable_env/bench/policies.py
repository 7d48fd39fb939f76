"""The policy registry and the loaders of users' controllers (``docs/design.md`` §10, §12).

The evaluator knows a policy only through the policy protocol (as documented in
:mod:`baselines.policy`):

- a class or factory called as ``factory(params, dt)`` with the *nominal* plant
  (:class:`cable_env.sim.params.PlantParams`, what the controller is told) and the
  control step in s. A class or factory that declares ``privileged = True`` is a
  privileged reference and is called as ``factory(params, dt, true_params=plant)`` with
  the scenario's true plant as well;
- the object it returns has ``reset(num_envs=None)`` and
  ``predict(obs, deterministic=True, episode_start=None, info=None)`` mapping
  observations (N, 22) or (22,) to tension actions (N, 4) or (4,) in [−1, 1];
  optional ``name`` and ``privileged`` attributes.

**Registered policies** come from the entry-point group ``cable_env.policies``. Each
entry point names a function that takes no argument and returns a mapping from policy
name to either

- a :class:`PolicySpec` (how the built-ins register: their own builder, gain presets,
  ``needs_model`` for a learned policy that loads ``--model``, ``check_model`` to tell
  its model files from other policies'), or
- a class or factory of the protocol above, wrapped as a user's controller is.

The entry point's own name is a label for messages (the project uses ``baselines`` and
``agents``). A package adds policies by declaring, in its ``pyproject.toml``::

    [project.entry-points."cable_env.policies"]
    mypkg = "mypkg.policies:registered_policies"

with ``def registered_policies(): return {"my-controller": MyController}``. Policy names
are unique across all entry points, never contain ``:`` and are safe names
(:func:`cable_env.inputs.name_problem`: letters, digits and ``-_.@``). The providers are
loaded on the first question asked of the registry, not by ``import cable_env``.

**A user's controller given on the command line** is ``package.module:attribute`` (or
``path/to/file.py:attribute``), following the same protocol. Its name in results is the
spec itself, or for a file the file's name and the attribute (``file.py:attribute``):
a policy's name never holds a path (:func:`policy_name`). A file's own folder is
importable from it, as it is for ``python file.py``.

Only a privileged policy is handed the env's ``info`` (true wind and state); every other
user policy gets ``info=None``, as the built-in controllers read nothing from it.
:class:`UserPolicy` enforces that and checks every action (shape, finiteness), so a
broken controller ends the run with one error line naming it, not a traceback from deep
inside the simulator. Whatever the user's code raises (``sys.exit()``, ``GeneratorExit``,
an exception group) is such an error line; only a Ctrl-C stays an interrupt.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.util
import os
import sys
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from cable_env.bench.provenance import git_sha
from cable_env.inputs import name_problem
from cable_env.sim.params import PlantParams
from cable_env.simulation import real_actions

__all__ = [
    "GROUP",
    "PolicySpec",
    "UserPolicy",
    "assign_models",
    "is_user_policy",
    "learned_names",
    "load_user_factory",
    "make_policy",
    "policy_name",
    "policy_names",
    "policy_provenance",
    "preset_names",
    "registered",
]

GROUP = "cable_env.policies"  # the entry-point group of the registry
_OWN_PACKAGES = ("baselines.", "agents.")  # this project's providers, listed first
ACTION_SIZE = 4  # normalised tension commands, one per cable
_FLOAT32_MAX = float(np.finfo(np.float32).max)
MAX_SHOWN_NAME = 200  # characters of a controller's own ``name`` kept in its provenance


@dataclass(frozen=True)
class PolicySpec:
    """A registered policy: how to build it and what the commands check before building.

    Attributes:
        build: called as ``build(params, dt, preset=..., true_params=..., model=...)``
            (nominal plant, control step in s, gain preset, the scenario's true plant,
            the ``--model`` path or None) and returns a policy of the protocol. A builder
            uses the keywords it needs and ignores the others.
        description: one line for listings.
        needs_model: a learned policy: it is built only from a trained model (``--model``),
            and no other policy takes one.
        presets: the gain presets it can be built with (``--preset``).
        check_model: a learned policy's test of a model file, ``check_model(path)``:
            returns if the file is a model of this policy, else raises ``ValueError``
            with one line saying what it is. ``evaluate.py --leaderboard --model A
            --model B`` gives each file to the one learned policy whose test it passes.
    """

    build: Callable[..., Any]
    description: str = ""
    needs_model: bool = False
    presets: tuple[str, ...] = ("tuned",)
    check_model: Callable[[str | Path], Any] | None = None


def is_user_policy(name: str) -> bool:
    """Whether ``name`` names a user's controller (``module:attribute``)."""
    return ":" in name


def _is_file_module(module: str) -> bool:
    return module.endswith(".py") or os.sep in module or "/" in module


def policy_name(spec: str) -> str:
    """The name results give the policy ``spec``: a registered name, or a user's
    ``module:attribute``, with a file's folders left out (``path/to/f.py:make`` is
    ``f.py:make``; its provenance keeps the path).

    Raises:
        ValueError: the name is not a safe name (:func:`cable_env.inputs.name_problem`).
    """
    name = spec
    if is_user_policy(spec):
        module, _, attr = spec.rpartition(":")
        if _is_file_module(module):
            name = f"{Path(module).name}:{attr}"
    problem = name_problem(name)
    if problem is not None:
        raise ValueError(f"policy name {name!r} (of {spec!r}) {problem}")
    return name


@functools.cache  # the entry points are read once per process
def registered() -> dict[str, PolicySpec]:
    """Every registered policy by name, in the order the entry points list them.

    Raises:
        ValueError: no entry point is registered (the project is not installed), a
            provider fails or returns something else than a mapping of policies, or two
            providers register one name.
    """
    entries = list(metadata.entry_points(group=GROUP))
    if not entries:
        raise ValueError(
            f"no policy is registered: the entry-point group {GROUP!r} is empty; install "
            "the project (pip install -e .) so that its entry points are written"
        )
    # A fixed order, whatever order the installer wrote the entry points in: this
    # project's providers first, then other packages', each by entry name.
    entries.sort(key=lambda e: (not e.value.startswith(_OWN_PACKAGES), e.name))
    specs: dict[str, PolicySpec] = {}
    origin: dict[str, str] = {}
    for entry in entries:
        where = f"entry point {entry.name!r} ({entry.value}) of group {GROUP!r}"
        try:
            provided = entry.load()()
        except Exception as exc:
            raise ValueError(f"{where}: loading it raised {_describe(exc)}") from None
        if not isinstance(provided, Mapping):
            raise ValueError(
                f"{where}: returned a {type(provided).__name__}, not a mapping of policy names"
            )
        for name, value in provided.items():
            if not isinstance(name, str) or not name or is_user_policy(name):
                raise ValueError(f"{where}: {name!r} is not a policy name (no ':' in it)")
            if name_problem(name) is not None:
                raise ValueError(f"{where}: policy name {name!r} {name_problem(name)}")
            if name in specs:
                raise ValueError(f"{where}: policy {name!r} is registered by {origin[name]} too")
            specs[name] = _as_spec(name, value, entry.value, where)
            origin[name] = where
    # Classical policies first, learned ones (built from a model) after them.
    return dict(sorted(specs.items(), key=lambda item: item[1].needs_model))


def _as_spec(name: str, value: Any, entry_value: str, where: str) -> PolicySpec:
    if isinstance(value, PolicySpec):
        return value
    if not callable(value):
        raise ValueError(
            f"{where}: policy {name!r} is a {type(value).__name__}, not a PolicySpec, "
            "class or factory"
        )
    module = getattr(value, "__module__", None) or entry_value.partition(":")[0]
    spec = f"{module}:{getattr(value, '__qualname__', name)}"

    def build(params: PlantParams, dt: float, *, true_params=None, **_: Any) -> UserPolicy:
        return _build_user_policy(value, spec, name, params, dt, true_params)

    return PolicySpec(build=build, description=(value.__doc__ or "").strip().split("\n")[0])


def policy_names() -> list[str]:
    """The registered policy names (users' ``module:attribute`` ones are not listed)."""
    return list(registered())


def learned_names() -> list[str]:
    """The registered policies built from a trained model (``--model``)."""
    return [name for name, spec in registered().items() if spec.needs_model]


def assign_models(models: list[str] | None) -> dict[str, str]:
    """Each model file given to ``--leaderboard`` by the learned policy it is a model of.

    Raises:
        ValueError: one line: a file no learned policy takes (with what the first
            learned policy's ``check_model`` says it is), or two files of one policy.
    """
    owners: dict[str, str] = {}
    learned = {n: s for n, s in registered().items() if s.needs_model}
    for path in models or []:
        takers, reasons = [], []
        for name, spec in learned.items():
            if spec.check_model is None:
                continue
            try:
                spec.check_model(path)
            except ValueError as exc:
                reasons.append(str(exc))
            else:
                takers.append(name)
        if len(takers) != 1:
            why = reasons[0] if not takers and reasons else f"taken by {', '.join(takers)}"
            raise ValueError(f"--model {path}: no one learned policy takes it ({why})")
        name = takers[0]
        if name in owners:
            raise ValueError(
                f"--model {owners[name]} and --model {path} are both models of policy "
                f"{name!r}; give one model per learned policy"
            )
        owners[name] = path
    return owners


def preset_names(preset: str) -> list[str]:
    """The registered policies that can be built with gain preset ``preset``."""
    return [name for name, spec in registered().items() if preset in spec.presets]


def make_policy(
    name: str,
    params: PlantParams,
    dt: float,
    model: str | Path | None = None,
    preset: str = "tuned",
    true_params: PlantParams | None = None,
    trust_pickle: bool = False,
) -> Any:
    """Build policy ``name`` for a plant; learned policies load ``model``.

    Args:
        name: a registered name or a user's ``module:attribute``.
        params: the nominal plant the controller is told about.
        dt: control step, s.
        model: trained model file of a learned policy.
        preset: gain preset of the classical controllers.
        true_params: the scenario's true plant; only privileged policies receive it.
        trust_pickle: a learned policy may unpickle what its model files hold (pickles
            run code when read: ``docs/security.md``); without it they are refused.

    Raises:
        ValueError: an unknown name, a model missing or given to a policy that takes
            none, or a user's controller that cannot be loaded or built.
    """
    if is_user_policy(name):
        if model is not None:
            raise ValueError(
                f"--model is for learned policies ({', '.join(learned_names())}), not {name!r}"
            )
        shown = policy_name(name)
        factory = load_user_factory(name)
        return _build_user_policy(factory, name, shown, params, dt, true_params)
    specs = registered()
    if name not in specs:
        raise ValueError(f"unknown policy {name!r}; available: {', '.join(specs)}")
    spec = specs[name]
    if spec.needs_model and model is None:
        raise ValueError(f"policy {name!r} needs --model PATH (a trained model)")
    if not spec.needs_model and model is not None:
        raise ValueError(
            f"--model is for learned policies ({', '.join(learned_names())}), not {name!r}"
        )
    # Only a learned policy's builder is told (a classical one reads no file).
    kwargs = {"trust_pickle": True} if trust_pickle and spec.needs_model else {}
    return spec.build(params, dt, preset=preset, true_params=true_params, model=model, **kwargs)


# ------------------------------------------------------------------ users' controllers
def _split(spec: str) -> tuple[str, str]:
    module, sep, attr = spec.rpartition(":")
    if not sep or not module or not attr:
        raise ValueError(f"user policy {spec!r}: expected 'package.module:attribute'")
    return module, attr


def _import(module: str) -> Any:
    """Import a dotted module name, or a Python file given by its path."""
    if _is_file_module(module):
        path = Path(module).expanduser().resolve()
        if not path.is_file():
            raise ValueError(f"user policy: no such file {module}")
        name = f"_user_policy_{hashlib.sha256(str(path).encode()).hexdigest()[:12]}"
        if name in sys.modules:
            return sys.modules[name]
        loader_spec = importlib.util.spec_from_file_location(name, path)
        if loader_spec is None or loader_spec.loader is None:
            raise ValueError(f"user policy: cannot load {module} as a Python module")
        # As for ``python file.py``: the modules beside the file are importable from it.
        if str(path.parent) not in sys.path:
            sys.path.insert(0, str(path.parent))
        mod = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = mod
        try:
            _guarded(f"user policy: importing {module}", loader_spec.loader.exec_module, mod)
        except BaseException:
            del sys.modules[name]
            raise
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
    except KeyboardInterrupt:
        raise
    except BaseException as exc:
        raise ValueError(f"user policy: importing {module} failed: {_describe(exc)}") from None


def _guarded(what: str, call: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``call(*args, **kwargs)`` of a user's code; whatever it raises is one ValueError
    ``what failed: ...``, except a Ctrl-C (alone or inside an exception group), which
    stays a :class:`KeyboardInterrupt`."""
    try:
        return call(*args, **kwargs)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:
        if isinstance(exc, BaseExceptionGroup) and exc.subgroup(KeyboardInterrupt):
            raise KeyboardInterrupt from None
        raise ValueError(f"{what} failed: {_describe(exc)}") from None


# Where the interpreter, installed packages and this project's packages live: a frame
# there is not the user's code (a frame in the project's registry or in importlib).
def _library_folders() -> tuple[str, ...]:
    import sysconfig

    folders = {sysconfig.get_paths()[k] for k in ("stdlib", "platstdlib", "purelib", "platlib")}
    for package in ("cable_env", "baselines", "agents"):
        found = importlib.util.find_spec(package)
        if found is not None:
            folders.update(found.submodule_search_locations or ())
    return tuple(str(Path(f).resolve()) + os.sep for f in folders)


def _user_frame(frames: traceback.StackSummary) -> traceback.FrameSummary | None:
    """The innermost frame in a user's file, else the innermost frame of a real file."""
    files = [f for f in frames if not f.filename.startswith("<")]  # <frozen importlib...>
    library = _library_folders()
    for frame in reversed(files):
        if not str(Path(frame.filename).resolve()).startswith(library):
            return frame
    return (files or list(frames) or [None])[-1]


def _describe(exc: BaseException) -> str:
    """``Type: message (file:line)`` where a user's code broke.

    The place is the innermost frame in a user's file (not the project's registry, nor
    importlib's frames); a syntax error names its own file and line. An exception without
    a message is named by its type (``MemoryError``, ``GeneratorExit``), a group by its
    first exception, ``sys.exit(n)`` as such.
    """
    if isinstance(exc, SyntaxError) and exc.filename:
        return f"{type(exc).__name__}: {exc.msg} ({Path(exc.filename).name}:{exc.lineno})"
    frame = _user_frame(traceback.extract_tb(exc.__traceback__))
    where = f" ({Path(frame.filename).name}:{frame.lineno})" if frame is not None else ""
    if isinstance(exc, SystemExit):
        return f"it called sys.exit({exc.code!r}){where}"
    if isinstance(exc, BaseExceptionGroup) and exc.exceptions:
        first = exc.exceptions[0]
        return f"{type(exc).__name__} of {len(exc.exceptions)}, first {_describe(first)}"
    message = " ".join(str(exc).split())
    if not message and isinstance(exc, MemoryError):
        message = "out of memory"
    return f"{type(exc).__name__}: {message}{where}" if message else f"{type(exc).__name__}{where}"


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
        "git_sha": git_sha(path.parent),
    }


class UserPolicy:
    """A user's controller behind the evaluator: info only if privileged, actions checked.

    Args:
        inner: the object the user's factory returned.
        name: the policy's name in every result (its ``module:attribute``, or the name a
            package registered it under).
        privileged: declared privileged (by the factory or the object).
        provenance: :func:`policy_provenance` of its ``module:attribute``.
    """

    def __init__(self, inner: Any, name: str, privileged: bool, provenance: dict[str, Any]) -> None:
        for method in ("reset", "predict"):
            if not callable(getattr(inner, method, None)):
                raise ValueError(
                    f"user policy {name!r}: the object it builds has no {method}() method "
                    "(see the policy protocol in docs/bring-your-own.md)"
                )
        self.inner = inner
        self.name = name
        self.privileged = privileged
        own = _guarded(f"user policy {name!r}: reading its name", getattr, inner, "name", name)
        self.provenance = {**provenance, "name": str(own)[:MAX_SHOWN_NAME]}

    def __getattr__(self, attr: str) -> Any:
        # Optional extras the evaluator reads when present (``last_feasible``, hooks).
        if attr == "inner":
            raise AttributeError(attr)
        try:
            return getattr(self.inner, attr)
        except AttributeError:
            raise
        except KeyboardInterrupt:
            raise
        except BaseException as exc:
            raise ValueError(
                f"user policy {self.name!r}: reading .{attr} failed: {_describe(exc)}"
            ) from None

    def reset(self, num_envs: int | None = None) -> None:
        _guarded(f"user policy {self.name!r}: reset()", self.inner.reset, num_envs)

    def prepare(self, scenario: Any, seeds: Any, plants: Any = None) -> None:
        """A privileged policy's hook before the episodes (given the true plants)."""
        prepare = getattr(self.inner, "prepare", None)
        if callable(prepare):
            _guarded(
                f"user policy {self.name!r}: prepare()", prepare, scenario, seeds, plants=plants
            )

    def hold(self, ended: np.ndarray) -> None:
        """The robots whose episode has ended, for a policy that skips their work."""
        hold = getattr(self.inner, "hold", None)
        if callable(hold):
            _guarded(f"user policy {self.name!r}: hold()", hold, ended)

    def predict(
        self,
        obs: np.ndarray,
        deterministic: bool = True,
        episode_start: np.ndarray | None = None,
        info: dict[str, Any] | None = None,
    ) -> np.ndarray:
        obs = np.asarray(obs)
        action = _guarded(
            f"user policy {self.name!r}: predict()",
            self.inner.predict,
            obs,
            deterministic=deterministic,
            episode_start=episode_start,
            info=info if self.privileged else None,
        )
        if isinstance(action, tuple) and len(action) == 2:  # SB3's (action, state)
            action = action[0]
        action = self._as_numbers(action)
        expected = (*obs.shape[:-1], ACTION_SIZE)
        if action.shape != expected:
            raise ValueError(
                f"user policy {self.name!r}: predict() returned actions of shape "
                f"{action.shape} for observations {obs.shape}; expected {expected}"
            )
        if not np.isfinite(action).all():
            raise ValueError(f"user policy {self.name!r}: predict() returned non-finite actions")
        # The env clips any action beyond [-1, 1]; clipping to float32's range first keeps
        # a huge finite action (1e300) finite in the cast, so it is clipped, not refused.
        return np.clip(action, -_FLOAT32_MAX, _FLOAT32_MAX).astype(np.float32)

    def _as_numbers(self, action: Any) -> np.ndarray:
        """``action`` as float64, or one error line saying what it holds instead."""
        try:
            return real_actions(action)
        except ValueError as exc:  # complex, None entries, strings, ragged lists
            reason = str(exc) if str(exc).startswith("action holds") else "not an array"
            raise ValueError(
                f"user policy {self.name!r}: predict() returned a {type(action).__name__}: "
                f"{reason} (tension actions are real numbers)"
            ) from None


def _build_user_policy(
    factory: Any,
    spec: str,
    name: str,
    params: PlantParams,
    dt: float,
    true_params: PlantParams | None,
) -> UserPolicy:
    """Call a user's ``factory`` (its ``module:attribute`` is ``spec``) as policy ``name``."""
    where = f"user policy {name!r}"
    declared = _guarded(f"{where}: reading .privileged", _flag, factory)
    if declared and true_params is None:
        raise ValueError(f"{where} is privileged: it needs the true plant")
    keywords = {"true_params": true_params} if declared else {}
    inner = _guarded(f"{where}: building it", factory, params, dt, **keywords)
    privileged = declared or _guarded(f"{where}: reading .privileged", _flag, inner)
    return UserPolicy(inner, name, privileged, dict(policy_provenance(spec)))


def _flag(obj: Any) -> bool:
    """``obj.privileged`` as declared: only a bool counts (a property read on its class,
    a string or a number is not a declaration)."""
    value = getattr(obj, "privileged", False)
    return bool(value) if isinstance(value, (bool, np.bool_)) else False
