"""A config's ``hyperparameters`` and ``policy_kwargs``, checked against Stable-Baselines3.

SB3's own signatures are the declaration: a key must be an argument of the algorithm
(``hyperparameters``) or of its ``MlpPolicy`` (``policy_kwargs``), and its value must be
of the kind the argument's default is (a number where the default is a number, a
boolean where it is one, a mapping for ``*_kwargs``). Arguments that take Python objects
(classes such as ``activation_fn``, action-noise objects) cannot come from a YAML file
and are refused; the ranges below are the ones outside which SB3 trains nonsense or
fails mid-run (``gamma: 5`` diverges to NaN after the folder is made).
"""

from __future__ import annotations

import difflib
import inspect
import math
from collections.abc import Mapping
from typing import Any

__all__ = ["check_hyperparameters", "check_policy_kwargs", "sb3_kwargs"]

# Arguments train.py passes to the SB3 constructor itself.
RESERVED = {"seed", "device", "verbose", "tensorboard_log", "policy_kwargs", "_init_setup_model"}
# Ours, turned into SB3 objects by sb3_kwargs (with its lower bound).
EXTRA = {"td3": {"action_noise_std"}}
# Policy arguments train.py sets from the env.
POLICY_FIXED = {"self", "observation_space", "action_space", "lr_schedule"}
# value ranges: name -> (low, high, what); low < value ≤ high unless noted in ``what``.
POSITIVE = {
    "learning_rate", "clip_range", "clip_range_vf", "max_grad_norm", "target_kl",
    "n_epochs", "policy_delay", "target_update_interval", "stats_window_size", "n_steps",
    "batch_size", "buffer_size", "n_critics", "clip_mean",
}  # fmt: skip
NON_NEGATIVE = {
    "ent_coef", "vf_coef", "target_policy_noise", "target_noise_clip", "action_noise_std",
    "learning_starts",
}  # fmt: skip
UNIT_INTERVAL = {"gamma", "gae_lambda", "tau"}  # in [0, 1]


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _kind_error(name: str, default: Any, annotation: str, value: Any) -> str | None:
    """Why ``value`` cannot be the argument ``name`` (default, annotation), or None."""
    if "type[" in annotation or "ActionNoise" in annotation or inspect.isclass(default):
        hint = " (use action_noise_std)" if name == "action_noise" else ""
        return f"takes a Python object, which a config file cannot give{hint}"
    if "dict[" in annotation:
        return None if value is None or isinstance(value, dict) else "must be a mapping"
    if name == "train_freq":
        ok = (isinstance(value, int) and not isinstance(value, bool) and value >= 1) or (
            isinstance(value, list)
            and len(value) == 2
            and isinstance(value[0], int)
            and not isinstance(value[0], bool)
            and value[0] >= 1
            and value[1] in ("step", "episode")
        )
        return None if ok else 'must be an integer ≥ 1 or [n, "step" | "episode"]'
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "must be true or false"
    if isinstance(default, int) and annotation in ("int", "<class 'int'>"):
        if isinstance(value, int) and not isinstance(value, bool):
            return None
        return "must be an integer"
    if "float" in annotation or isinstance(default, float):
        if value is None and default is None:
            return None
        if isinstance(value, str) and "str" in annotation and value.startswith("auto"):
            return None  # SAC's ent_coef and target_entropy: "auto" or "auto_0.1"
        if _is_number(value) and math.isfinite(value):
            return None
        return "must be a finite number"
    return None


def _range_error(name: str, value: Any) -> str | None:
    if not _is_number(value):
        return None
    if name in POSITIVE and not value > 0:
        return "must be positive"
    if name in NON_NEGATIVE and not value >= 0:
        return "must be ≥ 0"
    if name in UNIT_INTERVAL and not 0 <= value <= 1:
        return "must be in [0, 1]"
    if name == "gradient_steps" and not (value >= 1 or value == -1):
        return "must be ≥ 1 (or -1: as many as environment steps)"
    if name == "sde_sample_freq" and value < -1:
        return "must be ≥ -1"
    return None


def _parameters(func: Any) -> dict[str, inspect.Parameter]:
    return dict(inspect.signature(func).parameters)


def _check(
    values: Mapping[str, Any],
    params: dict[str, inspect.Parameter],
    extra: set[str],
    where: str,
    owner: str,
) -> None:
    """Each of ``values`` is an argument of ``owner`` (``params``, or ours: ``extra``) of
    the right kind and range."""
    for key, value in values.items():
        if key not in params and key not in extra:
            close = difflib.get_close_matches(str(key), sorted({*params, *extra}), n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise ValueError(f"{where}: {key!r} is not an argument of {owner}{hint}")
        if key in params:
            p = params[key]
            reason = _kind_error(key, p.default, str(p.annotation), value)
        else:
            reason = None if _is_number(value) and math.isfinite(value) else "must be a number"
        reason = reason or _range_error(key, value)
        if reason:
            raise ValueError(f"{where}: {key} {reason}, got {value!r}")


def check_hyperparameters(hyper: Mapping[str, Any], algo: str, cls: type, where: str) -> None:
    """Refuse a ``hyperparameters`` mapping that ``cls`` (SAC, TD3 or PPO) cannot train with.

    Raises:
        ValueError: a key train.py sets itself, one that is no argument of ``cls``, a value
            of the wrong kind or out of range; the message names ``where``.
    """
    for key in hyper:
        if key in RESERVED:
            raise ValueError(
                f"{where}: hyperparameters: {key} is set by train.py"
                + (" (use the top-level policy_kwargs)" if key == "policy_kwargs" else "")
            )
    params = {
        k: p for k, p in _parameters(cls.__init__).items() if k not in {"self", "policy", "env"}
    }
    owner = f"stable_baselines3.{cls.__name__}"
    _check(hyper, params, EXTRA.get(algo, set()), f"{where}: hyperparameters", owner)


def check_policy_kwargs(kwargs: Any, cls: type, where: str) -> None:
    """Refuse ``policy_kwargs`` that the algorithm's ``MlpPolicy`` cannot be built with.

    ``net_arch`` is a list of layer widths (positive integers) or a mapping of such lists
    (``pi``/``vf`` for PPO, ``pi``/``qf`` for SAC and TD3).
    """
    if kwargs is None:
        return
    if not isinstance(kwargs, dict):
        raise ValueError(f"{where}: policy_kwargs must be a mapping, got {kwargs!r}")
    policy = cls.policy_aliases["MlpPolicy"]
    params = {k: p for k, p in _parameters(policy.__init__).items() if k not in POLICY_FIXED}
    given = {k: v for k, v in kwargs.items() if k != "net_arch"}
    _check(
        given, params, set(), f"{where}: policy_kwargs", f"{policy.__module__}.{policy.__name__}"
    )
    if "net_arch" in kwargs:
        _check_net_arch(kwargs["net_arch"], cls, where)


def _check_net_arch(arch: Any, cls: type, where: str) -> None:
    heads = ("pi", "vf") if cls.__name__ == "PPO" else ("pi", "qf")

    def widths(layers: Any) -> bool:
        return isinstance(layers, list) and all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in layers
        )

    ok = widths(arch) or (
        isinstance(arch, dict) and set(arch) <= set(heads) and all(map(widths, arch.values()))
    )
    if not ok:
        raise ValueError(
            f"{where}: policy_kwargs: net_arch must be a list of layer widths (integers ≥ 1) "
            f"or a mapping of such lists by {' and '.join(heads)}, got {arch!r}"
        )


def sb3_kwargs(cfg: Mapping[str, Any], algo: str) -> dict[str, Any]:
    """The SB3 constructor arguments of a checked config (without the env and seed).

    ``action_noise_std`` (TD3) becomes a Gaussian ``NormalActionNoise`` on the three
    residual axes; a ``train_freq`` list becomes SB3's tuple.
    """
    import numpy as np
    from stable_baselines3.common.noise import NormalActionNoise

    hyper = dict(cfg.get("hyperparameters") or {})
    if algo == "td3" and "action_noise_std" in hyper:
        std = float(hyper.pop("action_noise_std"))
        hyper["action_noise"] = NormalActionNoise(np.zeros(3), std * np.ones(3))
    if isinstance(hyper.get("train_freq"), list):
        hyper["train_freq"] = tuple(hyper["train_freq"])
    return {**hyper, "policy_kwargs": cfg.get("policy_kwargs")}
