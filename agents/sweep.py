"""Hyperparameter and seed sweeps of the residual agent as Ray Tune trials.

A sweep file (YAML, safe loader, unknown keys are errors)::

    algo: ppo                       # sac | td3 | ppo
    timesteps: 300000               # per training run
    seeds: [0, 1, 2]                # training seeds
    base_config: agents/configs/ppo.yaml   # optional; default: the shipped one
    overrides:                      # fixed changes to it, dotted keys
      n_envs: 16
      eval_freq: 100000
    search:                         # optional: Optuna TPE through Ray Tune's OptunaSearch
      num_samples: 16
      seed: 0                       # of the sampler
      space:
        hyperparameters.learning_rate: {loguniform: [1.0e-5, 1.0e-3]}
        residual_scale: {uniform: [5.0, 40.0]}
        hyperparameters.n_epochs: {randint: [3, 11]}
        hyperparameters.gamma: {choice: [0.95, 0.98, 0.99]}
    eval_seeds: [20000, 20001, 20002]   # held-out train seeds of the final score
    eval_scenarios: []              # train scenarios scored (default: the whole train split)
    cpus_per_trial: 1
    out: runs/sweep

Without ``search`` every training seed is one trial (a grid over ``seeds``). With it,
each trial is one sampled configuration trained once per seed, so TPE optimises the mean
over seeds rather than a lucky seed. Every training run is an ordinary ``train.py`` run
folder (``OUT/trial_<id>/seed_<s>``, written by :func:`agents.training.train`), scored by
the shared evaluator on ``eval_seeds``: train-split seeds disjoint from the training
seeds, from the validation seeds that pick ``best_model.zip`` (10000, 10001 by default)
and from the test split. The objective is the mean RMSE over those episodes (lower is
better); the tension total variation is reported beside it. ``OUT/results.csv`` and
``OUT/results.md`` list every trial, best first.

Ray and Optuna are imported only here, inside :func:`run_sweep`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from cable_env.inputs import read_text

__all__ = [
    "SearchSpec",
    "SweepConfig",
    "check_trials",
    "load_sweep",
    "require_ray",
    "run_sweep",
    "run_trial",
    "score_run",
]

DISTRIBUTIONS = ("uniform", "loguniform", "randint", "choice")
SWEEP_KEYS = {
    "algo",
    "timesteps",
    "seeds",
    "base_config",
    "overrides",
    "search",
    "eval_seeds",
    "eval_scenarios",
    "cpus_per_trial",
    "out",
}
SEARCH_KEYS = {"num_samples", "seed", "space"}
SWEEP_LIMIT = 2**20  # bytes of a sweep file
OBJECTIVE = "rmse_m"  # mean position RMSE over the scoring episodes, m; minimised


@dataclass(frozen=True)
class SearchSpec:
    """Optuna TPE search: ``space`` maps a dotted config key to ``(distribution, args)``."""

    num_samples: int
    space: dict[str, tuple[str, list[Any]]]
    seed: int = 0  # of the TPE sampler, so the same file proposes the same trials


@dataclass(frozen=True)
class SweepConfig:
    """A sweep file, checked."""

    algo: str
    timesteps: int  # environment steps per training run
    seeds: tuple[int, ...]  # training seeds
    out: Path  # sweep folder (absolute)
    base_config: Path | None = None  # train.py config; None: agents/configs/<algo>.yaml
    overrides: dict[str, Any] = field(default_factory=dict)  # dotted key -> value
    search: SearchSpec | None = None
    eval_seeds: tuple[int, ...] = (20000, 20001, 20002)
    eval_scenarios: tuple[str, ...] = ()  # empty: the whole train split
    cpus_per_trial: float = 1.0


def _fail(where: str, message: str) -> ValueError:
    return ValueError(f"{where}: {message}")


def _int_list(value: Any, where: str, name: str) -> tuple[int, ...]:
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)
    ):
        raise _fail(where, f"{name} must be a non-empty list of non-negative integers")
    if len(set(value)) != len(value):
        raise _fail(where, f"{name} has duplicates: {value}")
    return tuple(value)


def _space(raw: Any, where: str) -> dict[str, tuple[str, list[Any]]]:
    if not isinstance(raw, dict) or not raw:
        raise _fail(where, "search.space must map config keys to distributions")
    out = {}
    for key, dist in raw.items():
        if not isinstance(dist, dict) or len(dist) != 1:
            raise _fail(where, f"search.space.{key}: give one of {', '.join(DISTRIBUTIONS)}")
        ((kind, args),) = dist.items()
        if kind not in DISTRIBUTIONS:
            raise _fail(where, f"search.space.{key}: unknown distribution {kind!r}")
        if not isinstance(args, list) or not args:
            raise _fail(where, f"search.space.{key}.{kind}: expected a list")
        if kind != "choice":
            if len(args) != 2 or not all(isinstance(a, (int, float)) for a in args):
                raise _fail(where, f"search.space.{key}.{kind}: expected [low, high]")
            if not args[0] < args[1] or (kind == "loguniform" and args[0] <= 0):
                raise _fail(where, f"search.space.{key}.{kind}: bad range {args}")
        out[str(key)] = (kind, list(args))
    return out


def _names(value: Any, where: str, name: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise _fail(where, f"{name} must be a list of scenario names, got {value!r}")
    return tuple(value)


def _path_field(raw: dict[str, Any], key: str, where: str) -> str | None:
    value = raw.get(key)
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise _fail(where, f"{key} must be a non-empty path, got {value!r}")
    return value


def _search(raw: Any, where: str) -> SearchSpec:
    if not isinstance(raw, dict) or set(raw) - SEARCH_KEYS:
        raise _fail(where, f"search takes {sorted(SEARCH_KEYS)}")
    n = raw.get("num_samples")
    if not isinstance(n, int) or isinstance(n, bool) or n <= 0:
        raise _fail(where, f"search.num_samples must be a positive integer, got {n!r}")
    seed = raw.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise _fail(where, f"search.seed must be a non-negative integer, got {seed!r}")
    return SearchSpec(n, _space(raw.get("space"), where), seed)


def load_sweep(path: str | Path) -> SweepConfig:
    """Read and check a sweep file; relative paths in it are relative to the file.

    Every trial's training config is checked now, as ``train.py`` would check it (with
    each end of every searched range, and every choice), so a setting that no trial
    could train with fails here, naming the sweep file, rather than in every trial.
    """
    path = Path(path)
    where = str(path)
    try:
        raw = yaml.safe_load(read_text(path, "sweep file", SWEEP_LIMIT))
    except yaml.YAMLError as exc:
        raise _fail(where, f"invalid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(raw, dict):
        raise _fail(where, "expected a mapping of settings")
    unknown = set(raw) - SWEEP_KEYS
    if unknown:
        raise _fail(where, f"unknown field(s) {sorted(unknown, key=str)}")
    for key in ("algo", "timesteps", "seeds", "out"):
        if key not in raw:
            raise _fail(where, f"missing field {key!r}")
    from agents.kinds import ALGORITHMS

    if raw["algo"] not in ALGORITHMS:
        raise _fail(where, f"algo must be one of {', '.join(ALGORITHMS)}, got {raw['algo']!r}")
    steps = raw["timesteps"]
    if not isinstance(steps, int) or isinstance(steps, bool) or steps <= 0:
        raise _fail(where, f"timesteps must be a positive integer, got {steps!r}")
    search = _search(raw["search"], where) if raw.get("search") is not None else None
    overrides = raw.get("overrides") or {}
    if not isinstance(overrides, dict) or not all(isinstance(k, str) for k in overrides):
        raise _fail(where, "overrides must be a mapping of config keys to values")
    scenarios = _names(raw.get("eval_scenarios"), where, "eval_scenarios")
    from cable_env.scenarios import scenario_names

    train = scenario_names("train")
    bad = [s for s in scenarios if s not in train]
    if bad:
        raise _fail(where, f"eval_scenarios: {bad[0]!r} is not a train-split scenario")
    cpus = raw.get("cpus_per_trial", 1.0)
    if isinstance(cpus, bool) or not isinstance(cpus, (int, float)) or not 0 < cpus < math.inf:
        raise _fail(where, f"cpus_per_trial must be a positive finite number, got {cpus!r}")
    base = _path_field(raw, "base_config", where)
    base_path = (path.parent / base).resolve() if base else None
    if base_path is not None and not base_path.is_file():
        raise _fail(where, f"base_config not found: {base_path}")
    cfg = SweepConfig(
        algo=raw["algo"],
        timesteps=steps,
        seeds=_int_list(raw["seeds"], where, "seeds"),
        out=(path.parent / _path_field(raw, "out", where)).resolve(),
        base_config=base_path,
        overrides=dict(overrides),
        search=search,
        eval_seeds=_int_list(raw.get("eval_seeds", [20000, 20001, 20002]), where, "eval_seeds"),
        eval_scenarios=scenarios,
        cpus_per_trial=float(cpus),
    )
    check_trials(cfg, where)
    return cfg


def _corners(dist: tuple[str, list[Any]]) -> list[Any]:
    """Values a distribution can take that bound what a trial may get: both ends of a
    range (as floats for the continuous ones, which never sample integers), every choice."""
    kind, args = dist
    if kind == "choice":
        return list(args)
    if kind == "randint":  # high exclusive, as in numpy
        return [int(args[0]), int(args[1]) - 1]
    return [float(args[0]), float(args[1])]


def check_trials(sweep: SweepConfig, where: str) -> None:
    """Check the training config of the trials as ``train.py`` will (:func:`trial_config`).

    The overrides alone first; then each searched key with each of its :func:`_corners`
    in turn, on top of them (a key at a time, so an error names the value that causes it).

    Raises:
        ValueError: naming ``where`` (and the searched value), for a config no trial
            could train with.
    """
    from agents.training import checked_run_config

    space = sweep.search.space if sweep.search else {}
    cases: list[tuple[str, dict[str, Any]]] = [("", {})]
    cases += [
        (f"search.space.{key} = {value!r}: ", {key: value})
        for key, dist in space.items()
        for value in _corners(dist)
    ]
    for label, params in cases:
        try:
            cfg = trial_config(sweep, params)
            checked_run_config(cfg, sweep.algo, f"{where}: {label}trial config")
        except ValueError as exc:
            message = str(exc)
            if not message.startswith(where):
                message = f"{where}: {label}{message}"
            raise ValueError(message) from None


def require_ray(search: bool) -> None:
    """Refuse now, in one line, a sweep that the installed packages cannot run.

    Raises:
        ValueError: Ray Tune (or, for a search, Optuna) is not installed.
    """
    import importlib.util

    needed = ["ray", "ray.tune"] + (["optuna"] if search else [])
    for name in needed:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):  # a parent package missing or half-installed
            found = False
        if not found:
            raise ValueError(
                f"sweeps run on Ray Tune{' with Optuna' if search else ''}, and {name} is not "
                "installed; install them with: pip install -e '.[sweep]'"
            )


def _set(cfg: dict[str, Any], dotted: str, value: Any) -> None:
    keys = dotted.split(".")
    node = cfg
    for key in keys[:-1]:
        node = node.setdefault(key, {})
        if not isinstance(node, dict):
            raise ValueError(f"config key {dotted!r}: {key!r} is not a mapping")
    node[keys[-1]] = value


def trial_config(sweep: SweepConfig, params: dict[str, Any]) -> dict[str, Any]:
    """The train.py config of a trial: the base file, the overrides, the sampled values."""
    from agents.training import CONFIG_KEYS, load_config

    cfg = load_config(sweep.algo, sweep.base_config)
    for key, value in {**sweep.overrides, **params}.items():
        if key.split(".")[0] not in CONFIG_KEYS:
            raise ValueError(f"config key {key!r}: unknown field {key.split('.')[0]!r}")
        _set(cfg, key, value)
    return cfg


def score_run(run: Path, seeds: tuple[int, ...], scenarios: tuple[str, ...]) -> dict[str, float]:
    """Score a run folder's ``best_model.zip`` with the shared evaluator on train seeds."""
    import numpy as np

    from agents.residual import load_residual_policy
    from cable_env.bench.evaluation import evaluate
    from cable_env.scenarios import resolve_scenario, scenario_names

    rmse, tv, failed = [], [], []
    for name in scenarios or tuple(scenario_names("train")):
        spec = resolve_scenario(name)
        policy = load_residual_policy(run / "best_model.zip", spec.nominal, spec.plant.dt)
        result = evaluate(policy, [spec], list(seeds))
        rmse.extend(m["rmse_m"] for m in result.per_episode)
        tv.extend(m["tension_tv_n_per_s"] for m in result.per_episode)
        failed.extend(m["failure_rate"] for m in result.per_episode)
    return {
        OBJECTIVE: float(np.mean(rmse)),
        "tension_tv_n_per_s": float(np.mean(tv)),
        "failure_rate": float(np.mean(failed)),
    }


def run_trial(config: dict[str, Any], sweep: dict[str, Any]) -> None:
    """One Ray Tune trial: train once per seed into ordinary run folders, score, report."""
    from ray import tune

    from agents.training import TrainArgs, train

    spec = _from_dict(sweep)
    params = {key.replace("__", "."): value for key, value in config.get("params", {}).items()}
    seeds = [int(config["seed"])] if "seed" in config else list(spec.seeds)
    trial_dir = spec.out / f"trial_{tune.get_context().get_trial_id()}"
    trial_dir.mkdir(parents=True, exist_ok=True)
    scores, runs = [], []
    t0 = time.perf_counter()
    for seed in seeds:
        cfg = trial_config(spec, params)
        cfg_file = trial_dir / f"config_seed_{seed}.yaml"
        cfg_file.write_text(yaml.safe_dump(cfg, sort_keys=False), encoding="utf-8")
        run = trial_dir / f"seed_{seed}"
        if not (run / "best_model.zip").is_file():  # a restored trial keeps its runs
            train(TrainArgs(spec.algo, spec.timesteps, seed, run, config=cfg_file, progress=False))
        scores.append(score_run(run, spec.eval_seeds, spec.eval_scenarios))
        runs.append(str(run))
    metrics = {key: sum(s[key] for s in scores) / len(scores) for key in scores[0]}
    metrics.update(seeds=seeds, runs=runs, wall_s=round(time.perf_counter() - t0, 1))
    tune.report(metrics)  # the trial's one and final result


def _to_dict(cfg: SweepConfig) -> dict[str, Any]:
    out = asdict(cfg)
    out["out"] = str(cfg.out)
    out["base_config"] = str(cfg.base_config) if cfg.base_config else None
    return out


def _from_dict(raw: dict[str, Any]) -> SweepConfig:
    search = raw.get("search")
    return SweepConfig(
        **{
            **raw,
            "out": Path(raw["out"]),
            "base_config": Path(raw["base_config"]) if raw.get("base_config") else None,
            "search": SearchSpec(**search) if search else None,
            "seeds": tuple(raw["seeds"]),
            "eval_seeds": tuple(raw["eval_seeds"]),
            "eval_scenarios": tuple(raw["eval_scenarios"]),
        }
    )


def _tune_space(space: dict[str, tuple[str, list[Any]]]) -> dict[str, Any]:
    from ray import tune

    make = {
        "uniform": lambda a: tune.uniform(*a),
        "loguniform": lambda a: tune.loguniform(*a),
        "randint": lambda a: tune.randint(*a),  # high exclusive, as in numpy
        "choice": lambda a: tune.choice(a),
    }
    return {key.replace(".", "__"): make[kind](args) for key, (kind, args) in space.items()}


def results_table(rows: list[dict[str, Any]], params: list[str]) -> tuple[str, str]:
    """CSV and Markdown of the trials, best (lowest RMSE) first."""
    rows = sorted(rows, key=lambda r: (not math.isfinite(r[OBJECTIVE]), r[OBJECTIVE]))
    head = ["rank", "trial", "seeds", *params, "rmse_mm", "tv_n_per_s", "failure_rate", "wall_s"]
    table = []
    for rank, r in enumerate(rows, 1):
        table.append(
            [
                rank,
                r["trial"],
                " ".join(map(str, r["seeds"])),
                *[r["params"].get(p, "") for p in params],
                f"{1000 * r[OBJECTIVE]:.2f}",
                f"{r['tension_tv_n_per_s']:.1f}",
                f"{r['failure_rate']:.3f}",
                r["wall_s"],
            ]
        )
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(head)
    writer.writerows(table)
    md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    md += ["| " + " | ".join(str(c) for c in row) + " |" for row in table]
    return buf.getvalue(), "\n".join(md) + "\n"


def run_sweep(
    sweep: SweepConfig, address: str | None = None, num_cpus: int | None = None
) -> list[dict[str, Any]]:
    """Run the sweep on Ray (local, or the cluster at ``address``); returns the trials.

    Writes ``results.csv``, ``results.md`` and ``results.json`` into ``sweep.out``.
    """
    import ray
    from ray import tune

    from cable_env.bench.reporting import write_atomic

    if address:
        ray.init(address=address)
    else:
        ray.init(num_cpus=num_cpus, include_dashboard=False)
    try:
        sweep.out.mkdir(parents=True, exist_ok=True)
        trainable = tune.with_resources(
            tune.with_parameters(run_trial, sweep=_to_dict(sweep)), {"cpu": sweep.cpus_per_trial}
        )
        if sweep.search is not None:
            import optuna
            from ray.tune.search.optuna import OptunaSearch

            space = {"params": _tune_space(sweep.search.space)}
            tune_config = tune.TuneConfig(
                search_alg=OptunaSearch(
                    metric=OBJECTIVE,
                    mode="min",
                    sampler=optuna.samplers.TPESampler(seed=sweep.search.seed),
                ),
                num_samples=sweep.search.num_samples,
            )
        else:
            space = {"seed": tune.grid_search(list(sweep.seeds))}
            tune_config = tune.TuneConfig(num_samples=1)
        tuner = tune.Tuner(
            trainable,
            param_space=space,
            tune_config=tune_config,
            run_config=tune.RunConfig(name="tune", storage_path=str(sweep.out / "ray"), verbose=1),
        )
        grid = tuner.fit()
    finally:
        ray.shutdown()
    rows, errors = [], []
    for result in grid:
        if result.error is not None:
            # Ray's error text ends with the trial's own exception line.
            lines = [ln for ln in str(result.error).splitlines() if ln.strip()]
            errors.append(lines[-1].strip() if lines else type(result.error).__name__)
            continue
        m = result.metrics
        params = {
            k.replace("__", "."): v for k, v in (result.config or {}).get("params", {}).items()
        }
        rows.append(
            {
                "trial": m.get("trial_id", ""),
                "params": params,
                **{k: m[k] for k in (OBJECTIVE, "tension_tv_n_per_s", "failure_rate")},
                "seeds": m["seeds"],
                "runs": m["runs"],
                "wall_s": m["wall_s"],
            }
        )
    if not rows:
        raise ValueError(f"every trial failed; first error: {errors[0] if errors else 'none'}")
    names = list(sweep.search.space) if sweep.search else []
    text_csv, text_md = results_table(rows, names)
    write_atomic(sweep.out / "results.csv", text_csv)
    write_atomic(sweep.out / "results.md", text_md)
    write_atomic(
        sweep.out / "results.json",
        json.dumps({"sweep": _to_dict(sweep), "trials": rows, "errors": errors}, indent=2) + "\n",
    )
    return rows
