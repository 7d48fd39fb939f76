"""Training of residual agents with Stable-Baselines3 (``DESIGN.md`` §10–11).

A run folder holds everything needed to trust and repeat it::

    DIR/config.yaml        resolved hyperparameters (the YAML file plus overrides)
    DIR/args.json          the command-line arguments
    DIR/command.txt        the exact command
    DIR/model.zip          the final model
    DIR/best_model.zip     the best model on held-out *train* seeds (never the test split)
    DIR/best.json          its validation score and step
    DIR/checkpoints/       periodic checkpoints (and replay buffers), for --resume
    DIR/tb/                TensorBoard logs
    DIR/profile.json       wall time split between simulation and learning

Training draws episodes from the train split (including the seeded random-gust
generator); model selection runs the deterministic policy through the shared evaluator
on the train scenarios with validation seeds disjoint from the training and test seeds.

A folder belongs to one run, settings are checked before it is touched, every file is
written atomically, and Ctrl-C leaves a checkpoint (see :mod:`agents.runs`).
"""

from __future__ import annotations

import json
import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents import runs
from agents.residual import (
    ALGORITHMS,
    RESIDUAL_SCALE,
    ResidualPolicy,
    ResidualVecEnv,
    algorithm_class,
    zero_last_layer,
)
from agents.residual_env import LEGACY_CONFIG, ResidualConfig
from agents.smoothness import CapsConfig, install_caps
from cable_env.bench.evaluation import rollout
from cable_env.bench.provenance import git_sha
from cable_env.bench.reporting import write_atomic
from cable_env.bench.running import FAILED_RMSE
from cable_env.scenarios import scenario_names
from cable_env.sim.params import PlantParams
from cable_env.task.reward import TaskParams

__all__ = ["TrainArgs", "load_config", "train"]

# Keys of a config file that are ours; everything under "hyperparameters" goes to SB3.
CONFIG_KEYS = {
    "algo",
    "n_envs",
    "residual_scale",
    "residual",
    "caps",
    "selection_tv_ratio",
    "train_scenarios",
    "task",
    "hyperparameters",
    "policy_kwargs",
    "initial_log_std",
    "eval_freq",
    "eval_seeds",
    "eval_scenarios",
    "checkpoint_freq",
    "torch_threads",
}


@dataclass
class TrainArgs:
    """What ``train.py`` passes in."""

    algo: str  # sac | td3 | ppo
    timesteps: int  # total environment steps (all robots together)
    seed: int
    out: Path  # run folder
    resume: bool = False  # continue from the last checkpoint in ``out``
    config: Path | None = None  # YAML file; default agents/configs/<algo>.yaml
    progress: bool = True
    overwrite: bool = False  # a fresh run may delete another run's files in ``out``


def load_config(algo: str, path: Path | None = None) -> dict[str, Any]:
    """Read and check a hyperparameter file (safe YAML loader, unknown keys are errors)."""
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; use one of {', '.join(ALGORITHMS)}")
    if path is None:
        text = (resources.files("agents") / "configs" / f"{algo}.yaml").read_text("utf-8")
        where = f"agents/configs/{algo}.yaml"
    else:
        try:
            text = Path(path).read_text("utf-8")
        except OSError as exc:
            raise ValueError(f"{path}: cannot read config ({exc.strerror})") from None
        where = str(path)
    try:
        cfg = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{where}: invalid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(cfg, dict):
        raise ValueError(f"{where}: expected a mapping of settings")
    unknown = set(cfg) - CONFIG_KEYS
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {sorted(unknown)}")
    if cfg.get("algo", algo) != algo:
        raise ValueError(f"{where}: written for {cfg['algo']!r}, not {algo!r}")
    cfg["algo"] = algo
    TaskParams(**cfg.get("task", {}))  # type-checks the task block
    residual_config(cfg, where)  # and the residual shaping block
    try:
        CapsConfig.from_mapping(cfg.get("caps"))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    train_scenarios(cfg, where)
    budget = cfg.get("selection_tv_ratio", 1.1)
    if isinstance(budget, bool) or not isinstance(budget, (int, float)) or not budget > 0:
        raise ValueError(f"{where}: selection_tv_ratio must be a positive number, got {budget!r}")
    return cfg


def residual_config(cfg: dict[str, Any], where: str = "config") -> ResidualConfig:
    """The residual task of a config: ``residual_scale`` plus the ``residual`` block."""
    block = cfg.get("residual") or {}
    if not isinstance(block, dict):
        raise ValueError(f"{where}: 'residual' must be a mapping of settings")
    if "scale" in block:
        raise ValueError(f"{where}: set the scale as residual_scale, not residual.scale")
    try:
        return ResidualConfig.from_mapping(
            {"scale": cfg.get("residual_scale", RESIDUAL_SCALE), **block}, LEGACY_CONFIG
        )
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def train_scenarios(cfg: dict[str, Any], where: str = "config") -> list[str]:
    """The episodes' scenario pool: ``train_scenarios`` or the whole train split.

    One entry is drawn per episode, uniformly: a name listed twice is drawn twice as often.
    """
    names = cfg.get("train_scenarios")
    if names is None:
        return scenario_names("train")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{where}: train_scenarios must be a non-empty list of names")
    outside = sorted(set(names) - set(scenario_names("train")))
    if outside:
        raise ValueError(f"{where}: train_scenarios {outside} are not in the train split")
    return list(names)


def _episode_metrics(policy: Any, cfg: dict[str, Any]) -> np.ndarray:
    """(RMSE m, TV N/s) per (train scenario, validation seed), (K, 2)."""
    rows = []
    for scenario in cfg.get("eval_scenarios") or scenario_names("train"):
        if scenario not in scenario_names("train"):
            raise ValueError(f"validation scenario {scenario!r} is not in the train split")
        result = rollout(policy, scenario, cfg["eval_seeds"])
        rows.extend(
            (FAILED_RMSE if m["failure_rate"] else m["rmse_m"], m["tension_tv_n_per_s"])
            for m in result.metrics
        )
    return np.array(rows)


def msmc_reference(cfg: dict[str, Any], params: PlantParams, dt: float) -> np.ndarray:
    """MSMC's (RMSE, TV) on the validation episodes, the denominators of the ratios."""
    from baselines import make_policy

    return _episode_metrics(make_policy("msmc", params=params, dt=dt), cfg)


def validate(
    model: Any,
    cfg: dict[str, Any],
    params: PlantParams,
    dt: float,
    reference: np.ndarray | None = None,
) -> dict[str, float]:
    """Score the deterministic policy on the train scenarios with the validation seeds.

    Returns the mean RMSE (m), the geometric means over episodes of the RMSE and TV
    ratios to MSMC, and the selection score: the RMSE ratio, multiplied by the square of
    the TV ratio's excess over ``selection_tv_ratio`` (default 1.1) when there is one, so
    a smoother checkpoint wins unless its tracking is clearly worse.
    """
    if reference is None:
        reference = msmc_reference(cfg, params, dt)
    policy = ResidualPolicy(model, params, dt, config=residual_config(cfg))
    mine = _episode_metrics(policy, cfg)
    ratios = np.exp(np.mean(np.log(np.maximum(mine, 1e-12) / np.maximum(reference, 1e-12)), 0))
    budget = float(cfg.get("selection_tv_ratio", 1.1))
    score = ratios[0] * max(1.0, ratios[1] / budget) ** 2
    return {
        "rmse_m": float(mine[:, 0].mean()),
        "rmse_ratio": float(ratios[0]),
        "tv_ratio": float(ratios[1]),
        "score": float(score),
    }


def _with_defaults(cfg: dict[str, Any]) -> dict[str, Any]:
    cfg.setdefault("n_envs", 16)
    cfg.setdefault("residual_scale", 20.0)
    cfg.setdefault("eval_freq", 50_000)
    cfg.setdefault("eval_seeds", [10_000, 10_001])
    cfg.setdefault("checkpoint_freq", 100_000)
    cfg.setdefault("torch_threads", 2)
    cfg.setdefault("initial_log_std", -1.5)
    return cfg


def _checked_config(args: TrainArgs) -> dict[str, Any]:
    """The config of a fresh run with its defaults, every setting checked (no file written)."""
    cfg = _with_defaults(load_config(args.algo, args.config))
    where = str(args.config) if args.config else f"agents/configs/{args.algo}.yaml"
    obs_size = int(residual_config(cfg, where).observation_space().shape[0])
    runs.check_settings(cfg, args.algo, algorithm_class(args.algo), obs_size, 3, where)
    return cfg


def _resume_plan(args: TrainArgs, out: Path) -> tuple[dict[str, Any], list[tuple[Path, int]]]:
    """The saved config and the readable checkpoints (newest first) of the run to resume.

    Raises:
        ValueError: no run in ``out``, or one of another algorithm, seed or config, or no
            readable checkpoint.
        runs.NothingToDo: the run has already done ``args.timesteps`` steps.
    """
    if not (out / "config.yaml").is_file():
        raise ValueError(f"--resume: no run to continue in {out} (config.yaml missing)")
    try:
        cfg = yaml.safe_load((out / "config.yaml").read_text("utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"--resume: {out}/config.yaml is unreadable ({exc})") from None
    if not isinstance(cfg, dict) or "algo" not in cfg:
        raise ValueError(f"--resume: {out}/config.yaml is not a run config")
    if cfg["algo"] != args.algo:
        raise ValueError(f"--resume: {out} was trained with {cfg['algo']}, not {args.algo}")
    recorded = runs.recorded_args(out)
    if recorded.get("seed") is not None and recorded["seed"] != args.seed:
        raise ValueError(
            f"--resume: {out} was started with --seed {recorded['seed']}, not {args.seed}"
        )
    if args.config is not None:
        given = _with_defaults(load_config(args.algo, args.config))
        changed = sorted(k for k in set(given) | set(cfg) if given.get(k) != cfg.get(k))
        if changed:
            raise ValueError(
                f"--resume: {args.config} differs from the run's config.yaml in "
                f"{', '.join(changed)}; a resumed run keeps its config (leave out --config)"
            )
    if not runs.checkpoint_paths(out / "checkpoints"):
        raise ValueError(f"--resume: no checkpoint in {out / 'checkpoints'}")
    candidates = runs.readable_checkpoints(out / "checkpoints")
    if not candidates:
        raise ValueError(f"--resume: every checkpoint in {out / 'checkpoints'} is unreadable")
    done = candidates[0][1]
    if args.timesteps <= done:
        raise runs.NothingToDo(
            f"nothing to do: {out} has trained {done} steps, --timesteps is {args.timesteps}; "
            "give a larger --timesteps to continue it"
        )
    return cfg, candidates


def train(args: TrainArgs) -> Path:
    """Train (or resume) a residual agent; returns the run folder.

    Everything that can be checked is checked before the folder is touched (see
    :mod:`agents.runs`). A fresh run that fails before its first training step removes
    what it wrote. Ctrl-C during training writes a checkpoint and raises
    :class:`agents.runs.TrainingInterrupted` naming it.

    Raises:
        ValueError: bad arguments or settings, a folder of another run, nothing to resume.
        agents.runs.NothingToDo: ``--resume`` of a run that already has the steps asked.
    """
    if args.timesteps <= 0:
        raise ValueError(f"--timesteps must be positive, got {args.timesteps}")
    out = Path(args.out)
    if args.resume:
        return _train(args, *_resume_plan(args, out), started=[True])
    cfg = _checked_config(args)
    existed = runs.claim_folder(out, args.overwrite)
    started: list[bool] = []
    try:
        return _train(args, cfg, [], started)
    except BaseException:
        if not started:  # nothing was learnt: leave no half-made run behind
            runs.discard_fresh_run(out, existed)
        raise


def _train(
    args: TrainArgs,
    cfg: dict[str, Any],
    candidates: list[tuple[Path, int]],
    started: list[bool],
) -> Path:
    """The training itself; ``started`` gets an entry once the first step is taken."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor

    out = Path(args.out)
    ckpt_dir = out / "checkpoints"
    latest = candidates[0] if candidates else None
    if not args.resume:
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))
    command = " ".join(shlex.quote(a) for a in [os.path.basename(sys.executable), *sys.argv])
    run_args = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    log_name = "args.json" if not args.resume else f"args_resume_{int(time.time())}.json"
    write_atomic(out / log_name, json.dumps({**run_args, "git_sha": git_sha()}, indent=2) + "\n")
    previous = (out / "command.txt").read_text("utf-8") if (out / "command.txt").is_file() else ""
    write_atomic(out / "command.txt", previous + command + "\n")  # one line per (re)start

    torch.set_num_threads(int(cfg["torch_threads"]))
    # A resumed run continues with fresh episodes and noise, not a replay of its start.
    seed = args.seed + (latest[1] if args.resume else 0)
    set_random_seed(seed)
    task = TaskParams(**cfg.get("task", {}))
    shaping = residual_config(cfg)
    env = ResidualVecEnv(int(cfg["n_envs"]), train_scenarios(cfg), shaping.scale, task, shaping)
    env.seed(seed)
    venv = VecMonitor(env)
    cls = algorithm_class(args.algo)
    if args.resume:
        model, _, _ = runs.load_checkpoint(
            cls, candidates, env=venv, device="cpu", tensorboard_log=str(out / "tb")
        )
    else:
        hyper = dict(cfg.get("hyperparameters", {}))
        if args.algo == "td3" and "action_noise_std" in hyper:
            std = float(hyper.pop("action_noise_std"))
            hyper["action_noise"] = NormalActionNoise(np.zeros(3), std * np.ones(3))
        model = cls(
            "MlpPolicy",
            venv,
            seed=args.seed,
            device="cpu",
            verbose=0,
            tensorboard_log=str(out / "tb"),
            policy_kwargs=cfg.get("policy_kwargs"),
            **hyper,
        )
        zero_last_layer(model, cfg["initial_log_std"])
        model.residual_config = {
            "residual_scale": shaping.scale,
            "base": "msmc",
            "residual": asdict(shaping),
        }
    # CAPS acts through an optimiser hook, which a saved model does not carry: install it
    # on fresh and resumed models alike.
    install_caps(model, CapsConfig.from_mapping(cfg.get("caps")), seed)
    params, dt = env.venv.nominal_params, env.venv.dt
    best_file = out / "best.json"
    best = json.loads(best_file.read_text()) if best_file.exists() else {"score": None}
    reference = msmc_reference(cfg, params, dt)

    class Periodic(BaseCallback):
        """Validation on held-out train seeds, checkpoints and a progress bar."""

        def __init__(self) -> None:
            super().__init__()
            self.next_eval = model.num_timesteps + cfg["eval_freq"]
            self.next_ckpt = model.num_timesteps + cfg["checkpoint_freq"]
            self.bar = None
            self.eval_time = 0.0

        def _on_training_start(self) -> None:
            if args.progress:
                from tqdm import tqdm

                self.bar = tqdm(
                    total=args.timesteps,
                    initial=model.num_timesteps,
                    unit="step",
                    desc=f"{args.algo}",
                    file=sys.stderr,
                    disable=None,
                )

        def _on_step(self) -> bool:
            n = self.model.num_timesteps
            if self.bar is not None:
                self.bar.update(n - self.bar.n)
            if n >= self.next_eval:
                self.next_eval += cfg["eval_freq"]
                t0 = time.perf_counter()
                result = validate(self.model, cfg, params, dt, reference)
                self.eval_time += time.perf_counter() - t0
                for key, value in result.items():
                    self.logger.record(f"eval/train_seeds_{key}", value)
                if best.get("score") is None or result["score"] < best["score"]:
                    best.update(result, step=n)
                    runs.save_model(self.model, out / "best_model.zip")
                    write_atomic(best_file, json.dumps(best, indent=2) + "\n")
            if n >= self.next_ckpt:
                self.next_ckpt += cfg["checkpoint_freq"]
                self._checkpoint(n)
            return True

        def _checkpoint(self, n: int) -> None:
            runs.save_checkpoint(self.model, ckpt_dir, n)

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    callback = Periodic()
    remaining = args.timesteps - model.num_timesteps
    t0 = time.perf_counter()
    started.append(True)
    try:
        model.learn(
            total_timesteps=remaining,
            callback=callback,
            reset_num_timesteps=not args.resume,
            tb_log_name="run",
        )
    except KeyboardInterrupt:
        # Keep what was learnt: a checkpoint at the step reached, for --resume. A second
        # Ctrl-C during this save leaves the earlier checkpoints as they were.
        callback._on_training_end()
        path = runs.save_checkpoint(model, ckpt_dir, model.num_timesteps)
        raise runs.TrainingInterrupted(path, model.num_timesteps) from None
    wall = time.perf_counter() - t0
    runs.save_checkpoint(model, ckpt_dir, model.num_timesteps)
    runs.save_model(model, out / "model.zip")
    if best.get("score") is None:  # no validation happened yet: the final model is the best
        best.update(validate(model, cfg, params, dt, reference), step=model.num_timesteps)
        runs.save_model(model, out / "best_model.zip")
        write_atomic(best_file, json.dumps(best, indent=2) + "\n")
    profile = {
        "timesteps": model.num_timesteps,
        "wall_s": round(wall, 2),
        "simulation_s": round(env.env_time, 2),
        "validation_s": round(callback.eval_time, 2),
        "simulation_fraction": round(env.env_time / wall, 4) if wall > 0 else None,
    }
    write_atomic(out / "profile.json", json.dumps(profile, indent=2) + "\n")
    env.close()
    return out
